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
from designopt.engine.records import _CHUNKS, OutputEvent, OutputRows, Peak, PeakHit, Phase, Segment, Trajectory
from designopt.engine.sampling import Sampling
from designopt.errors import SimulationError

#: the engine's public names, in one place (its parts: codegen, records, integrators, sampling, graph)
__all__ = ["HybridSystem", "HybridFunction", "ExactJacobianCallback", "Phase", "Peak", "PeakHit", "Segment",
           "Trajectory", "OutputEvent", "OutputRows", "SimulationError", "compiles"]


#: an extremum's time is converged when the next Newton step is below this fraction of its segment:
#: its value is then off by |e''| dt^2 / 2 (1e-13 of it for a 0.1 ms oscillation in a 10 ms segment)
_PEAK_TIME_TOL = 1e-9
#: an event (a phase's own guard) is located when the next Newton step is below this fraction of
#: its sample interval h: that step is then taken along the flow instead of integrated, x(t - s) =
#: x(t) - f s + O(s^2), and Newton's time error is O(s^2) too (s <= 1e-10 s for h = 0.1 ms)
_EVENT_STEP_TOL = 1e-6
#: a split (a kink) is located when Newton's step from a point before it is below this fraction of
#: h: that point is the split's, within 1e-13 s for h = 0.1 ms (bisection past the kink, where the
#: guard's rate is zero, took the paper burst's bore-open splits 10 integrations each)
_SPLIT_STEP_TOL = 1e-9


def _hermite_root(t0: float, s0: float, c0: float, t1: float, s1: float, c1: float) -> Optional[float]:
    """The root in (t0, t1) of the cubic Hermite interpolant of s with s(t0) = s0 > 0 > s(t1) = s1
    and the rates c0, c1 at the ends; None when it has none there (a kink in the bracket)."""
    h = t1 - t0
    if not (h > 0 and s0 > 0 > s1 and np.isfinite([c0, c1]).all()):
        return None
    # s(u) on u in [0, 1] in the power basis: the Hermite basis h00, h10, h01, h11 collected
    m0, m1 = h * c0, h * c1
    coeffs = [2 * s0 + m0 - 2 * s1 + m1, -3 * s0 - 2 * m0 + 3 * s1 - m1, m0, s0]
    roots = [r.real for r in np.roots(coeffs) if abs(r.imag) <= 1e-12 and 0 < r.real < 1]
    return t0 + h * min(roots) if roots else None


class HybridSystem(PhaseIntegrators, Sampling, DesignGraph):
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

    def _refine_event(self, ph: Phase, x_left, p, h, g_left, g_right, which: int = -1):
        """Safeguarded Newton on g(x(delta)) = 0 over one sample interval (d g / d delta = grad g . f).

        Keeps a bracket [lo, hi] with g(lo) > 0 >= g(hi) and bisects when a Newton step leaves it
        or the integration fails (a collocation element across a kink). Returns (delta, state):
        for a split, the last point before the kink, so its state carries the left-hand rates. For
        the phase's own guard, a last Newton step within ``_EVENT_STEP_TOL`` of h is taken along
        the flow, not integrated. A split is located when Newton's step is within ``_SPLIT_STEP_TOL``
        of h: from a point before the kink, that point; from one past it, the point that much
        before the crossing along the flow (its guard checked > 0). Before, the search went on to
        1e-13 h, bisecting past the kink, and returned the last point before it, which was up to
        the secant's error early when Newton converged from past it (then the split was found
        again, in segments of a microsecond). Short integrations on the paper burst's 19 events:
        66 -> 46.
        """
        rate = self._rate[(ph.name, which)]
        lo, hi, x_lo = 0.0, h, np.asarray(x_left)
        delta = h * g_left / (g_left - g_right)
        best = None
        for _ in range(80):
            try:
                xe = self._integrate(ph.name, x_left, p, delta, short=True)[:, -1]
                gv, gdot, f = rate(xe, p)
                gv, gdot = float(gv), float(gdot)
            except SimulationError:
                hi = delta
                delta = 0.5 * (lo + hi)
                continue
            if gv > 0:
                lo, x_lo = delta, xe
            else:
                hi = delta
            best = (delta, xe)
            step = gv / gdot if gdot != 0 else np.inf
            candidate = delta - step
            if abs(step) <= (_EVENT_STEP_TOL if which < 0 else _SPLIT_STEP_TOL) * h and 0 <= candidate <= h:
                flow = np.asarray(f).ravel()
                if which < 0:
                    return candidate, xe - flow * step
                if gv > 0:
                    return delta, xe   # the kink within |step| after this point: the last point before it
                # past the kink: back along the flow to just before it, where the guard is still > 0
                back = step + _SPLIT_STEP_TOL * h
                if 0 <= delta - back and float(ph.splits[which](xe - flow * back, p)) > 0:
                    return delta - back, xe - flow * back
            if abs(step) <= 1e-13 * h or hi - lo <= 1e-13 * h:
                break
            delta = candidate if lo < candidate < hi else 0.5 * (lo + hi)
        if which >= 0 or best is None:
            return lo, x_lo
        return best

    def _find_peaks(self, traj: Trajectory, p) -> list[PeakHit]:
        if not self.peaks:
            return []
        if self._peak_values is None:
            # every peak's expr in one Function, called once on all samples: a call per peak converted
            # the samples to a DM each time (0.21 s of a 0.72 s flagship simulation; this, 0.015 s)
            sym = ca.SX if all(pk.expr.is_a("SXFunction") for pk in self.peaks) else ca.MX
            xs, ps = sym.sym("x", self.n_x), sym.sym("p", self.n_p)
            self._peak_values = ca.Function("peak_values", [xs, ps],
                                            [ca.vertcat(*[pk.expr(xs, ps) for pk in self.peaks])])
        all_values = np.asarray(self._peak_values(traj.x, p)).reshape(len(self.peaks), -1)
        hits = []
        for row, pk in enumerate(self.peaks):
            runs, current = [], []
            for i, name in enumerate(s.phase for s in traj.segments):
                if name in pk.phases:
                    current.append(i)
                elif current:
                    runs.append(current); current = []
            if current:
                runs.append(current)
            for run in runs:
                mask = np.isin(traj.phase_index, run)
                mask[0] = mask[0] and 0 in run
                cols = np.nonzero(mask)[0]
                vals = all_values[row, cols]
                j = cols[int(np.argmax(vals))]
                seg_i = int(traj.phase_index[j])
                seg = traj.segments[seg_i]
                in_seg = cols[traj.phase_index[cols] == seg_i]
                # bracket: the samples either side of the best one, or the segment's ends
                if j == in_seg[0]:
                    lo, x_lo = 0.0, seg.x_start
                else:
                    lo, x_lo = traj.t[j - 1] - seg.t_start, traj.x[:, j - 1]
                # (the segment's last sample is its state at the event)
                hi, x_hi = ((seg.duration, traj.x[:, j]) if j == in_seg[-1]
                            else (traj.t[j + 1] - seg.t_start, traj.x[:, j + 1]))
                t_peak, xe = self._refine_peak(pk, seg, p, lo, x_lo, hi, x_hi)
                tau = t_peak / seg.duration
                hits.append(PeakHit(pk.name, seg_i, tau, seg.t_start + tau * seg.duration,
                                    float(pk.expr(xe, p)), np.asarray(xe).ravel()))
        return hits

    def _refine_peak(self, pk: Peak, seg: Segment, p, lo: float, x_lo, hi: float, x_hi) -> tuple:
        """(local time, state) of the maximum within [lo, hi] (the states there: x_lo, x_hi): the
        root of d expr / dt, bracketed.

        The samples bracket the maximum but may straddle a fast transition (a part engaging),
        so Newton alone is not safe: each step is Newton's on the slope (its derivative, the
        second derivative of expr along the flow, comes with it) where that stays inside the
        bracket and the slope falls, else Illinois (modified regula falsi) on the bracket. The
        first point is the root of the slope's cubic Hermite interpolant on the bracket (slope
        and its rate at both ends: no integration), and the search stops when the Newton step
        from the last point is within ``_PEAK_TIME_TOL`` of the segment: on the flagship's 21
        peaks 98 -> 53 short integrations a simulation (Newton from the better end, stopping on
        a step below 1e-13; Illinois alone took 9 a peak). Returns the bracket end when the
        maximum is at a boundary.
        """
        rate = self._peak_rate[(pk.name, seg.phase)]

        t0, states = lo, {lo: np.asarray(x_lo), hi: np.asarray(x_hi)}

        def slope(t_local):
            """(d expr / dt, d^2 expr / dt^2) at local time t_local (its state kept in ``states``)."""
            if t_local not in states:
                states[t_local] = self._integrate(seg.phase, x_lo, p, t_local - t0, short=True)[:, -1]
            _, ds, dds = rate(states[t_local], p)
            return float(ds), float(dds)

        def at(t_local):
            if t_local not in states:
                slope(t_local)
            return t_local, states[t_local]

        (s_lo, c_lo), (s_hi, c_hi) = slope(lo), slope(hi)
        if s_lo == 0 and s_hi < 0:
            # a contact's first touch (a force ~ d^1.5 has zero slope at d = 0; the phase may start
            # exactly there): look just inside before taking the bracket's end as the maximum
            probe = lo + 1e-6 * (hi - lo)
            s_probe, c_probe = slope(probe)
            if s_probe > 0:
                lo, s_lo, c_lo = probe, s_probe, c_probe
        if s_lo <= 0 and s_hi <= 0:
            return at(lo)
        if s_lo >= 0 and s_hi >= 0:
            return at(hi)
        side, previous = 0, None
        # the Newton step from the better end, when the slope falls there
        t_n, s_n, c_n = (lo, s_lo, c_lo) if abs(s_lo) <= abs(s_hi) else (hi, s_hi, c_hi)
        guess = _hermite_root(lo, s_lo, c_lo, hi, s_hi, c_hi)
        tol = _PEAK_TIME_TOL * max(seg.duration, 1e-300)
        for _ in range(60):
            newton = t_n - s_n / c_n if c_n < 0 else None
            if guess is not None:
                mid, guess = guess, None
            elif newton is not None and lo < newton < hi:
                mid = newton
            else:
                mid = hi - s_hi * (hi - lo) / (s_hi - s_lo)
            s_mid, c_mid = slope(mid)
            # converged: the next Newton step, or the last one, is within the tolerance
            if (c_mid < 0 and abs(s_mid / c_mid) <= tol) or (previous is not None and abs(mid - previous) <= tol):
                return at(mid)
            previous = mid
            if s_mid > 0:
                lo, s_lo = mid, s_mid
                if side == -1 and newton is None:
                    s_hi *= 0.5
                side = -1
            else:
                hi, s_hi = mid, s_mid
                if side == 1 and newton is None:
                    s_lo *= 0.5
                side = 1
            t_n, s_n, c_n = mid, s_mid, c_mid
            if hi - lo <= 1e-12 * max(seg.duration, 1e-300) or s_mid == 0:
                return at(mid)
        return at(0.5 * (lo + hi))

    # -- states at given times ----------------------------------------------------------------
