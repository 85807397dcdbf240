"""Event-driven (hybrid) simulation on SUNDIALS integrators, with exact derivatives through the events.

A firing cycle is a chain of phases (pre-start, projectile in the bore, after-effect, carrier
return, ...), each with its own smooth right-hand side, ended by a guard g(x, p) falling through
zero (projectile at the muzzle, carrier back in battery). Time is a state, so every phase is
autonomous. Each phase is integrated time-scaled, x' = Delta f(x, p) on tau in [0, 1], by CVODES or
IDAS through ``casadi.integrator``; the phase duration Delta is an integrator parameter.

Two passes:

* ``simulate`` (numbers): integrate each phase in chunks on a sample grid until the first
  armed crossing of its guard, refine it by Newton's method on the flow
  (d g / d Delta = grad g . f), and record the segment (phase, start state, duration).
* ``graph`` (CasADi MX): rebuild the same chain symbolically in the parameters p with the
  durations found above as inputs, and correct each duration by one Newton step
  Delta = Delta_0 - g(x(Delta_0)) / (grad g . f). Its value is Delta_0 (g is ~0 there) and its
  derivative is the implicit-function-theorem sensitivity d Delta / dp = -(dg/dp) / g_dot, so AD
  of the graph (forward or adjoint, through CVODES's sensitivities) differentiates event times,
  and everything downstream of them, exactly. Peaks (maxima of an output over some phases) are
  located in the forward pass and enter the graph by splitting their segment at the argmax; their
  derivative is then the envelope-theorem one. States at given times (samples of a measured
  trace) enter the same way: their segment is split at each sample time t_i, reached from the
  segment's start over t_i - t_start(p), so their derivative carries the event-time shifts.

No step of the integrator can skip a pulse: pulses here are states started at a phase boundary,
and every phase also bounds the step (``max_step_s``), see shared/reference/casadi.md pitfall 1.
"""
from __future__ import annotations

from typing import Optional, Sequence

import casadi as ca
import numpy as np

from designopt.engine import interrupts
from designopt.engine.codegen import _Lazy, compiles
from designopt.engine.graph import DesignGraph, ExactJacobianCallback, HybridFunction
from designopt.engine.integrators import PhaseIntegrators
from designopt.engine.locate import Locating
from designopt.engine.records import _CHUNKS, OutputEvent, OutputRows, Peak, PeakHit, Phase, Segment, Trajectory
from designopt.engine.sampling import Sampling
from designopt.errors import SimulationError

#: the engine's public names, in one place (its parts: codegen, records, integrators, locate, sampling, graph)
__all__ = ["HybridSystem", "HybridFunction", "ExactJacobianCallback", "Phase", "Peak", "PeakHit", "Segment",
           "Trajectory", "OutputEvent", "OutputRows", "SimulationError", "compiles"]


class HybridSystem(PhaseIntegrators, Locating, Sampling, DesignGraph):
    """A set of phases over one state vector, compiled once into integrators.

    x_scale: nominal magnitude of each state; integration runs in x / x_scale so one absolute
    tolerance serves states from 1e-6 kg to 1e8 Pa.
    compile: generate each phase's integrator DAE (with its derivatives) as C, build it with gcc
    -Og (cached by a content hash in $DESIGNOPT_CACHE or ~/.cache/designopt) and load it with
    ``casadi.external`` for cvodes, idas or collocation; falls back to the interpreted DAE, with a
    warning, when the compiler is missing or fails.
    values: the numeric values c of the phases' ``rhs_values``: the libraries are then generated
    from those (no number of the model in them, so one serves every value) and each integrator
    call appends c (and the state scale) to its parameters.
    """

    def __init__(self, phases: Sequence[Phase], peaks: Sequence[Peak], x_scale, n_p: int, *,
                 method: str = "cvodes", rtol: float = 1e-8, atol: float = 1e-9, state_names=(),
                 compile=False, values=None):
        if method not in ("cvodes", "idas", "collocation"):
            raise ValueError(f"unknown integrator method {method!r}; expected 'cvodes', 'idas' or 'collocation'")
        self.phases = {ph.name: ph for ph in phases}
        self.peaks = list(peaks)
        self.x_scale = np.asarray(x_scale, dtype=float).ravel()
        self.n_x = self.x_scale.size
        self.n_p = n_p
        self.method = method
        self.rtol, self.atol = rtol, atol
        self.state_names = tuple(state_names)
        self.compile = bool(compile)
        #: the numeric values c of every phase's ``rhs_values`` (None: the libraries are generated
        #: from ``rhs``, values built in)
        self.values = None if values is None else np.asarray(values, dtype=float).ravel()
        if self.values is not None and any(ph.rhs_values is None for ph in phases):
            raise ValueError("values given, but a phase has no rhs_values")
        self._compiled: Optional[dict[str, Optional[ca.Function]]] = None   # phase -> compiled DAE
        # phase -> integrator, each created on first use (``simulate`` never needs the graph's)
        self._factory: dict[str, dict] = {}
        self._end = _Lazy(lambda name: self._factory[name]["end"]())
        self._search = _Lazy(lambda name: self._factory[name]["search"]())
        self._short = _Lazy(lambda name: self._factory[name]["short"]())
        self._dense = _Lazy(lambda name: self._factory[name]["dense"]())
        self._chunk: dict[str, float] = {}
        self._flows: dict[str, tuple] = {}
        self._rhs_fns: dict[str, ca.Function] = {}
        self._outputs: dict[str, Optional[ca.Function]] = {}   # compiled_outputs, by function name
        self._implicit_daes: dict[int, ca.Function] = {}   # interpreted implicit DAEs, by id(rhs_values)
        self._rate = _Lazy(self._guard_rate)          # (phase, guard) -> its rate Function
        self._peak_rate = _Lazy(self._extremum_rate)  # (peak, phase) -> its rates Function
        self._peak_values: Optional[ca.Function] = None   # every peak's expr stacked (``_find_peaks``)
        self._pieces: dict[tuple[str, int], ca.Function] = {}
        self._runs: dict[tuple[str, int, int], ca.Function] = {}
        self._replays: dict[int, ca.Function] = {}   # id(integrator) -> its Replay (``_call``)
        #: ``sample_plan`` joins equal inner stretches into runs (False: one piece per sample, the
        #: path before runs, for benchmarks/design_gradient.py --compare)
        self.grid_runs = True
        #: ``graph`` reaches a sampled segment's peaks from its samples (False: chained from its start)
        self.peaks_from_samples = True
        for ph in phases:
            self._compile(ph)
        self._graphs: dict[tuple, ca.Function] = {}

    # -- compilation ---------------------------------------------------------------------------
    def _integrate(self, name: str, x0, p, duration, search: bool = False, short: bool = False):
        """Integrate phase ``name`` over ``duration`` (s); returns the states at its output grid.

        ``search``: the chunked event search; ``short``: an interval no longer than one search
        sample (refinements), integrated without a step bound of its own.
        """
        candidates = self._short[name] if short else [self._search[name] if search else self._end[name]]
        args = dict(x0=np.asarray(x0) / self.x_scale, p=np.concatenate([np.asarray(p).ravel(), [duration]]))
        failure = None
        interrupts.check()   # a signal CasADi turned into a failed evaluation stops the simulation here
        for F in candidates:   # collocation: coarse mesh first, finer where Newton fails
            try:
                res = F(**args)
                break
            except RuntimeError as err:
                interrupts.check()   # a signal aborted the integration: not a failure of the model
                failure = err
        else:
            raise SimulationError(
                f"integrator failed in phase '{name}' starting at t = {x0[0]:.6g} s "
                f"from state {self._describe(x0)}: {str(failure).splitlines()[-1]}") from None
        return np.asarray(res["xf"]) * self.x_scale[:, None]

    def _describe(self, x) -> str:
        names = self.state_names or [f"x{i}" for i in range(len(x))]
        return ", ".join(f"{n}={v:.6g}" for n, v in zip(names, np.asarray(x).ravel()))

    # -- numeric pass --------------------------------------------------------------------------
    def simulate(self, x0, p, schedule: Sequence[str]) -> Trajectory:
        """Integrate the phases of ``schedule`` in turn from x0, each to its event.

        One pass per phase: the event search's samples are the dense output, and the state at
        the event comes from the Newton refinement, so nothing is integrated twice.
        """
        p = np.asarray(p, dtype=float).ravel()
        x = np.asarray(x0, dtype=float).ravel()
        segments: list[Segment] = []
        ts, xs, idx = [np.array([x[0]])], [x[:, None]], [np.array([0])]
        for name in schedule:
            ph = self.phases[name]
            while True:
                duration, samples, x_end, ended_by = self._run_phase(ph, x, p)
                segments.append(Segment(name, float(x[0]), x.copy(), duration, ended_by))
                ts.append(samples[0]); xs.append(samples); idx.append(np.full(samples.shape[1], len(segments) - 1))
                if ended_by >= 0:   # a split: the same phase goes on
                    x = x_end
                    continue
                x = np.asarray(ph.transition(x_end, p)).ravel() if ph.transition is not None else x_end
                break
        traj = Trajectory(np.concatenate(ts), np.hstack(xs), np.concatenate(idx), segments, [], x)
        traj.peaks = self._find_peaks(traj, p)
        return traj

    def _run_phase(self, ph: Phase, x0, p):
        """(duration, samples after the start up to and including the event, state at the event,
        which guard: -1 the phase's, i split i).

        Integrates in chunks of max_duration / _CHUNKS, stops at the first chunk in which the
        guard falls through zero where armed, and refines the crossing by Newton's method.
        """
        h = ph.max_duration_s / (ph.samples * _CHUNKS)
        x_left, elapsed, kept = np.asarray(x0, dtype=float), 0.0, []
        if ph.passed and float(ph.guard(x_left, p)) <= 0:
            raise SimulationError(f"phase '{ph.name}' starts at t = {x_left[0]:.6g} s: {ph.passed}")
        for _ in range(_CHUNKS):
            xd = self._integrate(ph.name, x_left, p, h * ph.samples, search=True)
            xd = np.hstack([x_left[:, None], xd])
            if self.method == "collocation":
                xd = self._repair_search(ph, xd, p, h)
            g = np.asarray(ph.guard.map(xd.shape[1])(xd, p)).ravel()
            armed = (np.asarray(ph.armed.map(xd.shape[1])(xd, p)).ravel() > 0 if ph.armed is not None
                     else np.ones_like(g, dtype=bool))
            hits = np.nonzero((g[:-1] > 0) & (g[1:] <= 0) & (armed[:-1] | armed[1:]))[0]
            first = (int(hits[0]), -1, g) if hits.size else None
            for i, split in enumerate(ph.splits):
                gs = np.asarray(split.map(xd.shape[1])(xd, p)).ravel()
                # a split guard sits at ~0 just after its own split: count clear crossings only
                sh = np.nonzero((gs[:-1] > 1e-9) & (gs[1:] <= 0))[0]
                if sh.size and (first is None or sh[0] < first[0]):
                    first = (int(sh[0]), i, gs)
            if first is not None:
                k, which, gv = first
                delta, x_event = self._refine_event(ph, xd[:, k], p, h, gv[k], gv[k + 1], which)
                kept.append(xd[:, 1:k + 1])
                samples = np.hstack(kept + [x_event[:, None]])
                return elapsed + k * h + delta, samples, x_event, which
            kept.append(xd[:, 1:])
            x_left, elapsed = xd[:, -1], elapsed + h * ph.samples
        raise SimulationError(
            f"phase '{ph.name}' did not end within {ph.max_duration_s:g} s "
            f"(guard {g[-1]:.4g} at t = {xd[0, -1]:.6g} s, state {self._describe(xd[:, -1])})")

    def _repair_search(self, ph: Phase, xd, p, h):
        """The collocation search's samples where its Newton iterations failed, integrated again.

        The search integrator does not stop when Newton fails (a kink inside an element must not
        abort it), so a stiff contact (the front stop at battery) can leave every later sample
        wrong. Its time state shows where: dt/dtau is constant, so it is exact wherever Newton
        converged. From the first sample off by more than 1e-6 of a sample interval, the samples
        are integrated again one interval at a time by the strict short integrators (finer meshes
        where Newton fails), until the phase's guard or a split falls through zero (what lies
        beyond is discarded) or a short integration fails too.
        """
        expected = xd[0, 0] + h * np.arange(xd.shape[1])
        bad = np.nonzero(np.abs(xd[0] - expected) > 1e-6 * h)[0]
        if not bad.size:
            return xd
        xd = xd.copy()
        def crossed(x_prev, x):
            """The phase's guard (where armed) or a split's (clearly) fell through zero."""
            g0, g1 = float(ph.guard(x_prev, p)), float(ph.guard(x, p))
            armed = ph.armed is None or float(ph.armed(x_prev, p)) > 0 or float(ph.armed(x, p)) > 0
            return (g0 > 0 >= g1 and armed) or any(float(s(x_prev, p)) > 1e-9 and float(s(x, p)) <= 0
                                                   for s in ph.splits)
        for i in range(bad[0], xd.shape[1]):
            try:
                xd[:, i] = self._integrate(ph.name, xd[:, i - 1], p, h, short=True)[:, -1]
            except SimulationError:
                break
            if crossed(xd[:, i - 1], xd[:, i]):
                break
        return xd
