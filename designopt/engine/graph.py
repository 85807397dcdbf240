"""The design graph: the located chain of phases rebuilt in CasADi MX with the parameters as
inputs, event times corrected by one Newton step (the implicit-function theorem), peaks by the
envelope theorem, and the callbacks that give IPOPT its exact Jacobian."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import casadi as ca
import numpy as np

from designopt.engine import interrupts
from designopt.engine.records import Trajectory
from designopt.errors import SimulationError


class _Once:
    """A value made by ``make()`` on the first call, then kept."""

    def __init__(self, make):
        self._make, self._value = make, None

    def __call__(self):
        if self._value is None:
            self._value = self._make()
        return self._value


class DesignGraph:
    """HybridSystem's symbolic rebuild of a located trajectory (a mixin)."""

    def graph(self, structure: Sequence[tuple[str, int]], peak_names: Sequence[tuple[str, int]],
              fractions: Optional[Sequence[float]] = None, durations: Optional[Sequence[float]] = None,
              sample_plan: Sequence[tuple] = (), peak_starts: Optional[Sequence[tuple]] = None,
              replay: bool = False):
        """MX Function (x0, p, durations, peak_fractions, sample_times) -> (x_ends, x_peaks, t_events, x_samples).

        ``structure``: (phase, ended_by) per segment (``Trajectory.structure``); ``peak_names``
        lists (peak name, segment index) pairs in the order of the peak_fractions input;
        x_ends[:, k] is the state after segment k's transition, x_peaks[:, j] the state at peak j.
        ``fractions``: the peaks' fractions of their segments, whose order in time the graph
        follows. A segment is integrated once, as a chain from peak to peak in that order (each
        piece from the state at the previous peak), not once per peak from the segment's start:
        the same flow map; with ``_piece``'s step bounds, the graph Jacobian of a single shot (15
        peaks, one design variable) went from 8.4 s to 1.4 s on the loaded machine. The graph is
        valid for any fractions in the same order. ``durations``: the segments' durations (s), by
        which each piece's integrator is chosen (``_piece``). Built once per event structure, peak
        order, choice of piece integrators and sample plan, and cached.

        ``sample_plan`` (``sample_plan``; empty: no samples) splits segments at fixed times
        t_i (the sample_times input, ascending): x_samples[:, i] = x(t_i), reached from the
        segment's start over t_i - t_start(p), so its derivative carries the shift of the event
        times before it. A segment with samples reaches its end along the samples; its peaks
        are chained from its start, unless ``peak_starts`` (``peak_starts``) gives each the sample
        of its segment it is reached from: the same flow map, without integrating a sampled
        segment twice (the flagship's peak chains covered 89 of its 300 ms). Equal inner intervals
        (the peak grid) are one integrator call per run with an output at each sample
        (``_advance_run``): on the flagship model at 1/3 scale this halved the exact Jacobian
        (benchmarks/design_gradient.py --compare).

        ``replay``: (Function, tags), the Function with a sixth input x_nominal whose columns are
        the numeric pass's states each piece ends on (``nominal_states`` makes it from the tags),
        which its integrator calls return as ``Replay`` calls: the same derivatives, the nominal
        trajectory not integrated again for them (``HybridFunction``'s Jacobian), as long as those
        states are the flow map's to the integration tolerance (each piece is linearized at the
        state it is given: ``states_at`` checks its interpolant for that).

        Long: a third of it is this docstring; the rest is one pass over the segments, whose chained
        pieces, samples and peaks share the running state and time.
        """
        order = self.peak_order(peak_names, fractions)
        spans = []   # per segment: (start, end) fractions of each piece, in order
        for k in range(len(structure)):
            cuts = [0.0] + [0.0 if fractions is None else float(fractions[j]) for j in order
                            if peak_names[j][1] == k] + [1.0]
            spans.append(list(zip(cuts[:-1], cuts[1:])))

        def piece(k, m):
            if durations is None:
                return self._piece(structure[k][0], None)
            a, b = spans[k][m]
            return self._piece(structure[k][0], max(b - a, 0.0) * float(durations[k]))

        def from_sample(k):   # the peaks of segment k are reached from its samples
            return peak_starts is not None and k < len(sample_plan) and bool(sample_plan[k])
        bins = tuple(() if from_sample(k) else tuple(piece(k, m)[1] for m in range(len(spans[k])))
                     for k in range(len(structure)))
        # extrema on a segment's end (e.g. a load still falling when the run ends) are boundary
        # extrema: the state at the event, whose time moves with p by the implicit-function
        # theorem (or stays put, for the run's end); not the state a fixed time after the start
        at_end = tuple(j for j in range(len(peak_names)) if fractions is not None and fractions[j] >= 1 - 1e-9)
        def start(j, i, length):   # (sample, pieces, bin) of peak j's piece, as sample_plan's stretches
            if not from_sample(peak_names[j][1]):
                return None   # chained from its segment's start: its bin is in ``bins``
            phase = structure[peak_names[j][1]][0]
            n = max(1, math.ceil(length / self._chunk[phase] * (1 - 1e-9)))
            return i, n, self._bin(phase, length / n)
        starts = None if peak_starts is None else tuple(start(j, *ij) for j, ij in enumerate(peak_starts))
        key = (tuple(structure), tuple(peak_names), order, bins, tuple(sample_plan), at_end, starts, replay)
        if key in self._graphs:
            return self._graphs[key]
        n_seg = len(structure)
        x0 = ca.MX.sym("x0", self.n_x)
        p = ca.MX.sym("p", self.n_p)
        dur0 = ca.MX.sym("durations", n_seg)
        frac = ca.MX.sym("peak_fractions", len(peak_names))
        n_samples = self.plan_samples(sample_plan)
        t_samples = ca.MX.sym("sample_times", n_samples)
        replayed = []   # (MX symbol, tags): the numeric pass's states the Replay calls return

        def nominal(kind, index):   # the states of the next call(s): kind's columns from index on
            if not replay:
                return None
            at = [index]
            def take(m):
                sym = ca.MX.sym(f"nominal_{len(replayed)}", self.n_x, m)
                replayed.append((sym, [(kind, at[0] + c) for c in range(m)]))
                at[0] += m
                return sym
            return take
        x = x0
        ends, t_events, peaks_x, samples_x = [], [], [None] * len(peak_names), []
        for k, (name, ended_by) in enumerate(structure):
            ph = self.phases[name]
            # states at the peaks inside this segment, in time order (envelope theorem: no
            # correction needed), each integrated on from the one before
            x_piece, reached, m = x, 0, 0     # the state at fraction ``reached`` of the segment
            for j in order:
                if peak_names[j][1] == k and not from_sample(k):
                    step = frac[j] - reached
                    xs = self._call(piece(k, m)[0], x_piece, ca.vertcat(p, step * dur0[k]), nominal("peak", j))
                    peaks_x[j] = x_piece = ca.if_else(step > 0, xs, x_piece)
                    reached, m = frac[j], m + 1
            pieces = sample_plan[k] if k < len(sample_plan) else ()
            first = len(samples_x)
            if pieces:   # the segment's end along its sample times
                x_at, t_at = x, x[0]
                for n, bin_, reps in pieces[:-1]:
                    if reps == 1:
                        t_i = t_samples[len(samples_x)]
                        x_at = self._advance(name, x_at, p, t_i - t_at, n, bin_, nominal("sample", len(samples_x)))
                        t_at = t_i
                        samples_x.append(x_at)
                    else:   # a run of equal stretches (inner ones: from a sample, one piece each)
                        t_i = t_samples[len(samples_x) + reps - 1]
                        samples_x += self._advance_run(name, x_at, p, (t_i - t_at) / reps, reps, bin_,
                                                       nominal("sample", len(samples_x)))
                        x_at, t_at = samples_x[-1], t_i
                xe = self._advance(name, x_at, p, x[0] + dur0[k] - t_at, *pieces[-1][:2], nominal("end", k))
                for j in (j for j in order if peak_names[j][1] == k and from_sample(k) and j not in at_end):
                    i, n, bin_ = starts[j]   # from sample i (of this segment), or its start
                    x_from, t_from = (x, x[0]) if i < 0 else (samples_x[i], t_samples[i])
                    if not (i < 0 or first <= i < len(samples_x)):
                        raise RuntimeError(f"peak {peak_names[j][0]} of segment {k}: start sample {i} is not one of "
                                         f"the segment's samples {first}..{len(samples_x) - 1}")
                    step = x[0] + frac[j] * dur0[k] - t_from
                    xs = self._advance(name, x_from, p, step, n, bin_, nominal("peak", j))
                    peaks_x[j] = ca.if_else(step > 0, xs, x_from)
            else:        # on from its last peak
                rest = 1 - reached
                xe = self._call(piece(k, m)[0], x_piece, ca.vertcat(p, rest * dur0[k]), nominal("end", k))
            g, gdot, f = self._rate[(name, ended_by)](xe, p)
            d_dur = ca.if_else(gdot != 0, -g / gdot, 0)
            x_end = xe + f * d_dur
            for j in at_end:
                if peak_names[j][1] == k:
                    peaks_x[j] = x_end
            t_events.append(x_end[0])
            x = ph.transition(x_end, p) if ph.transition is not None and ended_by == -1 else x_end
            ends.append(x)
        ins, names = [x0, p, dur0, frac, t_samples], ["x0", "p", "durations", "peak_fractions", "sample_times"]
        if replay:
            ins.append(ca.horzcat(*[sym for sym, _ in replayed]) if replayed else ca.MX.sym("x_nominal", self.n_x, 0))
            names.append("x_nominal")
        fn = ca.Function("hybrid_graph", ins,
                         [ca.horzcat(*ends), ca.horzcat(*peaks_x) if peaks_x else ca.MX(self.n_x, 0),
                          ca.vertcat(*t_events), ca.horzcat(*samples_x) if samples_x else ca.MX(self.n_x, 0)],
                         names, ["x_ends", "x_peaks", "t_events", "x_samples"])
        self._graphs[key] = (fn, tuple(tag for _, tags in replayed for tag in tags)) if replay else fn
        return self._graphs[key]

    @staticmethod
    def nominal_states(tags, traj: Trajectory, x_samples) -> np.ndarray:
        """The x_nominal input of a replay ``graph`` (n_x x len(tags)): per tag the numeric pass's
        state at that sample ("sample", index in the sample times), peak ("peak", index in
        ``traj.peaks``) or segment end ("end", segment; the state at its event, before the
        transition: the segment's last sample)."""
        last = np.searchsorted(traj.phase_index, np.arange(len(traj.segments)), side="right") - 1
        cols = [x_samples[:, i] if kind == "sample" else traj.peaks[i].x if kind == "peak" else traj.x[:, last[i]]
                for kind, i in tags]
        return np.column_stack(cols) if cols else np.zeros((traj.x.shape[0], 0))

    @staticmethod
    def peak_order(peak_names, fractions=None) -> tuple:
        """Peak indices by segment, then by time within it (what ``graph`` chains)."""
        return tuple(sorted(range(len(peak_names)), key=lambda j: (
            peak_names[j][1], 0.0 if fractions is None else float(fractions[j]), j)))

    def peak_starts(self, traj: Trajectory, times) -> tuple:
        """Per located peak of ``traj``: (the index in ``times`` of the last sample time of its
        segment at or before it, -1 for none: its segment's start; the length (s) from there), by
        which ``graph`` reaches each peak from a sample."""
        times = np.asarray(times, dtype=float).ravel()
        seg_of = self.sample_segments(traj, times)
        out = []
        for pk in traj.peaks:
            before = np.nonzero((seg_of == pk.segment) & (times <= pk.t))[0]
            out.append((int(before[-1]), pk.t - times[before[-1]]) if before.size
                       else (-1, pk.t - traj.segments[pk.segment].t_start))
        return tuple(out)

    @staticmethod
    def graph_inputs(traj: Trajectory):
        """The (durations, peak_fractions, peak_names) that ``graph`` needs for a trajectory."""
        durations = np.array([s.duration for s in traj.segments])
        fractions = np.array([pk.fraction for pk in traj.peaks])
        names = [(pk.name, pk.segment) for pk in traj.peaks]
        return durations, fractions, names




class ExactJacobianCallback(ca.Callback):
    """A CasADi Function theta (n_p) -> outputs (n_out) computed in Python, whose Jacobian is
    ``jacobian_at(theta)`` (subclasses give ``n_p``, ``n_out``, ``eval`` and ``jacobian_at``).

    Second derivatives (``second_order``): "zero" by default, so a Hessian of a least-squares
    objective built on it is the Gauss-Newton one, J^T J, and an NLP on it uses a quasi-Newton
    Hessian; "finite-difference": forward differences of the exact Jacobian, d J / d theta_i ~
    (J(theta + h_i e_i) - J(theta)) / h_i with h_i = ``fd_step`` max(|theta_i|, 1e-8) (n_p more
    Jacobians; the truncation error is about fd_step relative, and the Jacobian's own error,
    about the integration tolerance, is amplified by 1 / fd_step).
    """

    n_p: int
    n_out: int
    second_order: str = "zero"
    fd_step: float = 1e-3

    def get_n_in(self): return 1
    def get_n_out(self): return 1
    def get_sparsity_in(self, i): return ca.Sparsity.dense(self.n_p, 1)
    def get_sparsity_out(self, i): return ca.Sparsity.dense(self.n_out, 1)

    def has_jacobian(self): return True

    def get_jacobian(self, name, inames, onames, opts):
        parent = self

        class _Jac(ca.Callback):
            def __init__(self):
                ca.Callback.__init__(self)
                self.construct(name, {})
            def get_n_in(self): return 2
            def get_n_out(self): return 1
            def get_sparsity_in(self, i):
                return ca.Sparsity.dense(parent.n_p, 1) if i == 0 else ca.Sparsity.dense(parent.n_out, 1)
            def get_sparsity_out(self, i): return ca.Sparsity.dense(parent.n_out, parent.n_p)
            def eval(self, arg):
                return [parent.jacobian_at(arg[0])]
            def has_jacobian(self): return True

            def get_jacobian(self, name2, inames, onames, opts):
                n_p, n_out = parent.n_p, parent.n_out
                args = [ca.MX.sym("x", n_p), ca.MX.sym("out", n_out), ca.MX.sym("jac", n_out, n_p)]
                if parent.second_order == "finite-difference":
                    self._hess = _SecondDerivative(name2 + "_fd", parent)
                    return ca.Function(name2, args, [self._hess(args[0]), ca.MX(n_out * n_p, n_out)], inames, onames)
                zeros = [ca.MX(n_out * n_p, n_p), ca.MX(n_out * n_p, n_out)]
                return ca.Function(name2, args, zeros, inames, onames)

        self._jac = _Jac()  # keep a reference: CasADi does not own Python callbacks
        return self._jac


class _SecondDerivative(ca.Callback):
    """theta -> d vec(J) / d theta (n_out n_p x n_p, vec column-major) of an ExactJacobianCallback
    by forward differences of its exact Jacobian (ExactJacobianCallback.second_order)."""

    def __init__(self, name, parent: ExactJacobianCallback):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, {})

    def get_n_in(self): return 1
    def get_n_out(self): return 1
    def get_sparsity_in(self, i): return ca.Sparsity.dense(self.parent.n_p, 1)
    def get_sparsity_out(self, i): return ca.Sparsity.dense(self.parent.n_out * self.parent.n_p, self.parent.n_p)

    def eval(self, arg):
        theta = np.asarray(arg[0], dtype=float).ravel()
        J0 = np.asarray(self.parent.jacobian_at(theta))
        cols = []
        for i in range(theta.size):
            h = self.parent.fd_step * max(abs(theta[i]), 1e-8)
            shifted = theta.copy()
            shifted[i] += h
            cols.append((np.asarray(self.parent.jacobian_at(shifted)) - J0).ravel(order="F") / h)
        return [np.column_stack(cols)]


class HybridFunction(ExactJacobianCallback):
    """theta -> outputs through a hybrid simulation, as a CasADi Function with an exact Jacobian.

    ``outputs(x_ends, x_peaks, t_events, p, traj)`` builds the MX output vector from the graph's
    symbols; ``traj`` gives the event structure (segment phases, which peak is where). With
    ``sample_times`` (s, ascending) it is called as ``outputs(..., traj, x_samples)``, the states at
    those times (``HybridSystem.graph``), as an n_x x m matrix. Each new
    theta runs the numeric pass once (cached), then evaluates the graph; the Jacobian evaluates
    the graph's AD Jacobian at the same event times. nlpsol may call f and its gradient
    separately: the cache makes that one simulation, not two.
    """

    def __init__(self, name, system: DesignGraph, x0: ca.Function, schedule, outputs, n_out: int, opts=None,
                 sample_times=None):
        ca.Callback.__init__(self)
        self.system, self.x0_fun, self.schedule, self.outputs_fn, self.n_out = system, x0, list(schedule), outputs, n_out
        self.sample_times = None if sample_times is None else np.asarray(sample_times, dtype=float).ravel()
        self.n_p = system.n_p
        self.last_error: Optional[SimulationError] = None
        self._cache: dict[bytes, tuple] = {}
        self._fns: dict[int, tuple] = {}   # id(graph) -> (value, Jacobian, the graph's nominal tags)
        self.construct(name, opts or {})

    def trajectory(self, theta) -> Trajectory:
        return self._evaluate(theta)[0]

    def _evaluate(self, theta):
        interrupts.check()   # inside IPOPT: leaves the callback as a KeyboardInterrupt, on which IPOPT stops
        theta = np.asarray(theta, dtype=float).ravel()
        key = theta.tobytes()
        if key not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            x0 = np.asarray(self.x0_fun(theta)).ravel()
            traj = self.system.simulate(x0, theta, self.schedule)
            durations, fractions, names = DesignGraph.graph_inputs(traj)
            plan, x_samples = (), np.zeros((self.system.n_x, 0))
            if self.sample_times is not None:
                try:
                    plan = self.system.sample_plan(traj, self.sample_times)
                except ValueError as err:
                    raise SimulationError(f"sample times: {err}") from None
                x_samples = self.system.states_at(traj, theta, self.sample_times)
            value_fn, jac_fn, tags = self._functions(traj, names, plan)
            self._cache[key] = (traj, durations, fractions, value_fn, jac_fn, x_samples, tags)
        return self._cache[key]

    def _outputs(self, x_ends, x_peaks, t_events, p, traj, x_samples):
        if self.sample_times is None:
            return self.outputs_fn(x_ends, x_peaks, t_events, p, traj)
        return self.outputs_fn(x_ends, x_peaks, t_events, p, traj, x_samples)

    def _functions(self, traj: Trajectory, names, plan=()):
        starts = (self.system.peak_starts(traj, self.sample_times)
                  if self.sample_times is not None and self.system.peaks_from_samples else None)
        # the graph whose pieces return the numeric pass's states (``replay``): the Jacobian
        # integrates each piece once, with its sensitivities (cached by the system)
        g, tags = self.system.graph(traj.structure(), names, [pk.fraction for pk in traj.peaks],
                                    [s.duration for s in traj.segments], plan, starts, replay=True)
        key = id(g)
        if key not in self._fns:
            p = ca.MX.sym("p", self.system.n_p)
            dur = ca.MX.sym("d", len(traj.segments))
            frac = ca.MX.sym("f", len(names))
            xn = ca.MX.sym("x_nominal", self.system.n_x, len(tags))
            times = ca.DM([] if self.sample_times is None else self.sample_times)
            res = g(x0=self.x0_fun(p), p=p, durations=dur, peak_fractions=frac, sample_times=times, x_nominal=xn)
            out = self._outputs(res["x_ends"], res["x_peaks"], res["t_events"], p, traj, res["x_samples"])
            # forward mode, one direction per parameter (jtimes with the identity): for many
            # parameters and few outputs ca.jacobian picks the adjoint, which fails through the
            # weapon phases (NaN in CVODES's backward quadratures). Formed on first use: a problem
            # that only measures designs (the parent process of a multi-start) never needs it, and
            # forming it took 1.1 s of each scenario's first evaluation on the flagship
            jac = _Once(lambda: ca.Function("graph_jacobian", [p, dur, frac, xn],
                                            [ca.jtimes(out, p, ca.DM.eye(self.system.n_p))]))
            # the value needs no second integration: the same outputs of the numeric pass's states
            # (equal to the graph's to the integration tolerance; the graph is for derivatives)
            xe = ca.MX.sym("x_ends", *traj.x_ends().shape)
            xk = ca.MX.sym("x_peaks", *traj.x_peaks().shape)
            te = ca.MX.sym("t_events", len(traj.segments))
            xs = ca.MX.sym("x_samples", self.system.n_x, times.numel())
            value = ca.Function("outputs_value", [xe, xk, te, p, xs], [self._outputs(xe, xk, te, p, traj, xs)])
            self._fns[key] = (value, jac, tags)
        return self._fns[key]

    def eval(self, arg):
        try:
            traj, dur, frac, value_fn, _, x_samples, _ = self._evaluate(arg[0])
        except SimulationError as err:
            # CasADi turns exceptions in callbacks into RuntimeErrors; keep ours for the caller
            self.last_error = err
            raise
        return [value_fn(traj.x_ends(), traj.x_peaks(), traj.event_times(), np.asarray(arg[0]).ravel(), x_samples)]

    def jacobian_at(self, theta):
        traj, dur, frac, _, jac_fn, x_samples, tags = self._evaluate(theta)
        x_nominal = DesignGraph.nominal_states(tags, traj, x_samples)
        return np.asarray(jac_fn()(np.asarray(theta).ravel(), dur, frac, x_nominal))
