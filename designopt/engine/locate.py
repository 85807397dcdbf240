"""Where a numeric pass's events and extrema are (HybridSystem's, a mixin): each guard's crossing
by safeguarded Newton on the flow, each extremum by Newton on its slope from a cubic Hermite guess,
both between the samples that bracket them (designopt.engine.hybrid's ``simulate``)."""
from __future__ import annotations

from typing import Optional

import casadi as ca
import numpy as np

from designopt.engine.records import Peak, PeakHit, Phase, Segment, Trajectory
from designopt.errors import SimulationError

#: an extremum's time is converged when the next Newton step is below this fraction of its segment:
#: its value is then off by |e''| dt^2 / 2 (1e-13 of it for a 0.1 ms oscillation in a 10 ms segment)
_PEAK_TIME_TOL = 1e-9
#: an extremum is located when the next Newton step is below this fraction of its bracket (a sample
#: interval), and that step is taken along the flow, as an event's (``_EVENT_STEP_TOL``)
_PEAK_STEP_TOL = 1e-5
#: an event is located when the next Newton step is below this fraction of the sample interval h,
#: and that step is taken along the flow: x(t - s) = x(t) - f s + O(s^2), the time's error O(s^2)
_EVENT_STEP_TOL = 1e-6
#: a split (a kink) is located when Newton's step is below this fraction of h (1e-13 s at 0.1 ms)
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


class Locating:
    """HybridSystem's location of events and extrema (a mixin: the state lives on the HybridSystem)."""

    def _refine_event(self, ph: Phase, x_left, p, h, g_left, g_right, which: int = -1):
        """Safeguarded Newton on g(x(delta)) = 0 over one sample interval (d g / d delta = grad g . f).

        Keeps a bracket [lo, hi] with g(lo) > 0 >= g(hi) and bisects when a Newton step leaves it
        or the integration fails (a collocation element across a kink). Returns (delta, state):
        for a split, a point just before the kink, so its state carries the left-hand rates: when
        Newton's step is within ``_SPLIT_STEP_TOL`` of h, that point, or from past the kink the
        point that much before the crossing along the flow (its guard checked > 0). (The last point
        before the kink was up to the secant's error early when Newton converged from past it.) An
        event's last Newton step is taken along the flow: the paper burst's 19 events took 66 -> 46
        short integrations.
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
            # only where the guard falls (a crossing, not a graze of zero) and Newton's step is tiny
            tol = (_EVENT_STEP_TOL if which < 0 else _SPLIT_STEP_TOL) * h
            if gdot < 0 and abs(step) <= tol and 0 <= candidate <= h:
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
        first point is the root of the slope's cubic Hermite interpolant on the bracket (no
        integration); a Newton step within ``_PEAK_STEP_TOL`` of the bracket is taken along the
        flow, x(t + s) = x(t) + f s + O(s^2), and the search stops there, or when the step is within
        ``_PEAK_TIME_TOL`` of the segment. Short integrations a simulation of the flagship's design
        model (21 peaks): Illinois alone 9 a peak; Newton from the better end to a 1e-13 step 98;
        the Hermite guess and the segment's tolerance 53; the step along the flow 38 (its outputs
        within 1e-14 of the largest). Returns the bracket end when the maximum is at a boundary.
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
        step_tol = _PEAK_STEP_TOL * (hi - lo)
        for _ in range(60):
            newton = t_n - s_n / c_n if c_n < 0 else None
            if guess is not None:
                mid, guess = guess, None
            elif newton is not None and lo < newton < hi:
                mid = newton
            else:
                mid = hi - s_hi * (hi - lo) / (s_hi - s_lo)
            s_mid, c_mid = slope(mid)
            step = -s_mid / c_mid if c_mid < 0 else np.inf
            if abs(step) <= step_tol and lo <= mid + step <= hi:   # the last step, along the flow
                flow = np.asarray(self._rhs_fn(seg.phase)(states[mid], p)).ravel()
                return mid + step, states[mid] + flow * step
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
