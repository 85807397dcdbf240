"""States at given times and the rows of history.csv from a located trajectory: one integrator
call per run of equal intervals, the contacts resolved where a force pulse needs it."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import casadi as ca
import numpy as np

from designopt.engine import interrupts
from designopt.engine.records import (_OUTPUT_NOISE, ROW_AFTER, ROW_BEFORE, ROW_EXTREMUM, ROW_SAMPLE, OutputEvent,
                                      OutputRows, PeakHit, Trajectory)
from designopt.engine.replay import Replay

#: how many integration tolerances (rtol |x| + atol scale) an interval's Hermite-Simpson defect may
#: reach for ``states_at`` to interpolate in it. Measured at the start of configs/burst3_optimize.yaml
#: (599 grid times): 10, 100 and 1000 integrate again at 158, 100 and 58 of them and all leave the
#: states 3e-5 of their scale from the graph's (the two integrations' own disagreement), against
#: 2.3e-3 interpolating everywhere; on burst3_optimize_rigid.yaml at 172, 121 and 82, leaving 1.4e-3
#: (the in-bore phase's integrations' own disagreement, the same unchecked) against 0.025
_HERMITE_DEFECT = 100


def _hermite(s, h, x0, f0, x1, f1):
    """The cubic Hermite interpolant at fractions ``s`` of intervals of lengths ``h`` (s) with
    states x0, x1 and rates f0, f1 at their ends (columns)."""
    h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
    h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
    return h00 * x0 + h10 * h * f0 + h01 * x1 + h11 * h * f1


class Sampling:
    """HybridSystem's sampling of a trajectory (a mixin)."""

    def sample_segments(self, traj: Trajectory, times) -> np.ndarray:
        """Index of the segment holding each time: segment k holds (t_start, t_end], the first one
        also its start. ValueError for a time outside [t_0, t_final] (t_final located to the event
        tolerance: up to 1e-9 s past it counts as in)."""
        times = np.asarray(times, dtype=float).ravel()
        ends = traj.event_times()
        t0 = traj.segments[0].t_start
        if times.size and (times.min() < t0 or times.max() > ends[-1] + 1e-9):
            bad = times[(times < t0) | (times > ends[-1] + 1e-9)][0]
            raise ValueError(f"time {bad:.9g} s is outside the simulated interval [{t0:g}, {ends[-1]:.9g}] s")
        return np.minimum(np.searchsorted(ends, times, side="left"), len(ends) - 1)

    def sample_plan(self, traj: Trajectory, times) -> tuple:
        """How ``graph`` reaches the sample ``times`` (ascending): per segment, (pieces, bin, reps)
        triples covering the stretch from its start to its first sample, those between consecutive
        samples and the one from the last sample to its end, in order: ``reps`` consecutive
        stretches of one length, each in ``pieces`` equal pieces (each at most a search chunk
        long), each integrated by the piece integrator of step-bound bin ``bin`` (``_bin``: the
        bound sized by the piece it bounds); () for a segment without samples.

        Inner stretches of one length (a uniform grid, e.g. the design's peak grid) are one triple
        with reps > 1, integrated by one call per run (``_advance_run``), not one per stretch: the
        first and last stretches, whose lengths move with the event times, are always their own.
        """
        times = np.asarray(times, dtype=float).ravel()
        if np.any(np.diff(times) < 0):
            raise ValueError("sample times must be ascending")
        seg_of = self.sample_segments(traj, times)
        plan = []
        for k, seg in enumerate(traj.segments):
            mine = times[seg_of == k]
            if not mine.size:
                plan.append(())
                continue
            marks = np.concatenate([[seg.t_start], mine, [seg.t_start + seg.duration]])
            chunk = self._chunk[seg.phase]
            lengths = np.diff(marks)
            stretch = []
            for i, length in enumerate(lengths):
                n = max(1, math.ceil(length / chunk * (1 - 1e-9)))
                item = [n, self._bin(seg.phase, length / n), 1]
                joins = (1 < i < lengths.size - 1 and n == 1 and stretch[-1][:2] == item[:2]
                         and abs(length - lengths[i - 1]) <= 1e-9 * length and self.method != "collocation"
                         and self.grid_runs)
                if joins:
                    stretch[-1][2] += 1
                else:
                    stretch.append(item)
            plan.append(tuple(map(tuple, stretch)))
        return tuple(plan)

    @staticmethod
    def unrolled(plan) -> tuple:
        """``plan`` with every run of equal stretches as one triple per stretch: the graph then
        chains one piece per sample (the path before runs, kept as the tests' oracle)."""
        return tuple(tuple((n, b, 1) for n, b, r in pieces for _ in range(r)) for pieces in plan)

    @staticmethod
    def plan_samples(plan) -> int:
        """The number of sample times a ``sample_plan`` reaches."""
        return sum(sum(r for _, _, r in pieces) - 1 for pieces in plan if pieces)

    def states_at(self, traj: Trajectory, p, times) -> np.ndarray:
        """States (n_x, m) at the given times: the numeric values of ``graph``'s x_samples.

        Cubic Hermite interpolation between the dense samples that bracket each time within its
        segment (states and their rates f(x, p) at both ends), instead of one restarted
        integration per time (the flagship's 600 grid times cost 44 % of a design evaluation
        that way), where the interpolant is as accurate as the integration: where the interval's
        Hermite-Simpson defect, x_j+1 - x_j - h (f_j + 4 f(x_mid) + f_j+1) / 6 with x_mid the
        interpolant's midpoint (the local error of the cubic, zero for a cubic flow), is within
        ``_HERMITE_DEFECT`` (rtol |x| + atol scale) in every state. Elsewhere (a carrier impact of
        ~0.1 ms between 0.125 ms samples: the interpolated velocities were 0.4 of their scale off
        on a Pareto point, and the design Jacobian, linearized there by ``replay``, 25 % off in a
        wheel-load row) the time is integrated to from the sample before it.
        """
        times = np.asarray(times, dtype=float).ravel()
        p = np.asarray(p, dtype=float).ravel()
        out = np.zeros((self.n_x, times.size))
        seg_of = self.sample_segments(traj, times)
        scale = self.x_scale[:, None]
        for k in np.unique(seg_of):
            seg = traj.segments[k]
            cols = np.nonzero(traj.phase_index == k)[0]
            cols = cols[traj.t[cols] > seg.t_start]
            t_nodes = np.concatenate([[seg.t_start], traj.t[cols]])
            x_nodes = np.hstack([seg.x_start[:, None], traj.x[:, cols]])
            keep = np.concatenate([[True], np.diff(t_nodes) > 0])
            t_nodes, x_nodes = t_nodes[keep], x_nodes[:, keep]
            mine = np.nonzero(seg_of == k)[0]
            if t_nodes.size == 1:
                out[:, mine] = x_nodes[:, :1]
                continue
            rhs = self._rhs_fn(seg.phase)
            f_nodes = np.asarray(rhs.map(t_nodes.size)(x_nodes, p))
            j = np.clip(np.searchsorted(t_nodes, times[mine], side="right") - 1, 0, t_nodes.size - 2)
            h = t_nodes[j + 1] - t_nodes[j]
            s = np.clip((times[mine] - t_nodes[j]) / h, 0.0, 1.0)
            out[:, mine] = _hermite(s, h, x_nodes[:, j], f_nodes[:, j], x_nodes[:, j + 1], f_nodes[:, j + 1])
            # the Hermite-Simpson defect of each interval holding a time
            used = np.unique(j)
            hu = t_nodes[used + 1] - t_nodes[used]
            x0, x1, f0, f1 = x_nodes[:, used], x_nodes[:, used + 1], f_nodes[:, used], f_nodes[:, used + 1]
            f_mid = np.asarray(rhs.map(used.size)(_hermite(0.5, hu, x0, f0, x1, f1), p))
            defect = np.abs(x1 - x0 - hu * (f0 + 4 * f_mid + f1) / 6)
            noise = _HERMITE_DEFECT * (self.rtol * np.maximum(np.abs(x0), np.abs(x1)) + self.atol * scale)
            rough = np.isin(j, used[np.any(defect > noise, axis=0)]) & (s > 0) & (s < 1)
            if rough.any():
                jr, ir = j[rough], mine[rough]
                out[:, ir] = self._integrate_short(seg.phase, x_nodes[:, jr], p, times[ir] - t_nodes[jr])
        return out

    def _integrate_short(self, name: str, x0s, p, durations) -> np.ndarray:
        """States (n_x, J) of phase ``name`` after durations[j] (s, each within one search sample)
        from x0s[:, j]: one mapped call of its short integrator, column by column (with its finer
        fallbacks, ``_integrate``) if that fails."""
        n = durations.size
        interrupts.check()
        try:
            return self._mapped(self._short[name][0], x0s, p, durations)
        except RuntimeError:
            interrupts.check()
            return np.column_stack([self._integrate(name, x0s[:, i], p, durations[i], short=True)[:, -1]
                                    for i in range(n)])

    # -- output rows ---------------------------------------------------------------------------
    def output_rows(self, traj: Trajectory, p, resolve: Sequence[int] = (), *, rtol: float = 3e-5,
                    max_levels: int = 8) -> OutputRows:
        """The rows of an output table of ``traj`` (history.csv; the graph never reads them).

        * Each segment runs from its start, the state after the previous event's transition
          (ROW_AFTER), to the state at its event before the transition (ROW_BEFORE): every event is
          two rows at the same time, and signals evaluated row by row with their segment's phase
          show the jump that a transition or a change of equations makes there.
        * Each located extremum (``traj.peaks``) is a row of its segment (ROW_EXTREMUM).
        * Samples are added where the numeric pass's grid does not resolve the flow. For each state
          i in ``resolve`` (impulse quadratures, whose rates are forces; velocities, whose rates are
          accelerations) the trapezoid over the rows must reproduce its increment over every
          segment: sum_j |dx_ij - h_j (f_ij + f_ij+1) / 2| <= rtol x (its total variation over the
          segment), counting per interval only what exceeds the integration's own noise,
          ``_OUTPUT_NOISE`` (rtol_int |x_i| + atol_int scale_i). The fewest intervals with the
          largest defects that leave at most half of that are integrated again from their left
          state, each run of them in one integration on the phase's sample grid (``Phase.samples``
          equal parts), until it holds (at most ``max_levels`` rounds). A contact pulse (the
          carrier's front-stop impact lasts ~0.1 ms against 0.125 ms samples in the lock phase)
          gets hundreds of rows, smooth stretches none; the trapezoid error of a sampled pulse falls
          as h^2, and so does the error of its sampled peak. Not with collocation: a fixed mesh
          integrated again on a finer one disagrees with itself by its discretization error (on the
          single shot the rows' F_sum impulse stayed 4.5e-3 off its quadrature after 230 s of
          refinement), so its rows are its samples, events and extrema.
        """
        p = np.asarray(p, dtype=float).ravel()
        resolve = np.asarray(list(resolve), dtype=int)
        peaks_of: dict[int, list[PeakHit]] = {}
        for pk in traj.peaks:
            peaks_of.setdefault(pk.segment, []).append(pk)
        ts, xs, segs, kinds, events = [], [], [], [], []
        rows, added, last = 0, 0, len(traj.segments) - 1
        for k, seg in enumerate(traj.segments):
            cols = np.nonzero(traj.phase_index == k)[0]
            if k == 0:
                cols = cols[1:]   # column 0 is the initial state, the first segment's start
            t_k = np.concatenate([[seg.t_start], traj.t[cols]])
            x_k = np.hstack([seg.x_start[:, None], traj.x[:, cols]])
            # an event's two rows carry its time as ``Trajectory.event_times`` gives it (what summaries
            # report), not the time states, which differ from it by round-off
            t_k[-1] = seg.t_start + seg.duration
            if k > 0:
                t_k[0] = traj.segments[k - 1].t_start + traj.segments[k - 1].duration
            n_0 = t_k.size
            if resolve.size and self.method != "collocation":
                t_k, x_k = self._resolve_segment(seg.phase, t_k, x_k, p, resolve, rtol, max_levels)
            added += t_k.size - n_0
            kind_k = np.full(t_k.size, ROW_SAMPLE)
            kind_k[0] = ROW_AFTER if k > 0 else ROW_SAMPLE
            kind_k[-1] = ROW_BEFORE
            hits = sorted(peaks_of.get(k, []), key=lambda pk: pk.t)
            if hits:
                t_hit = np.clip([pk.t for pk in hits], t_k[0], t_k[-1])
                at = np.clip(np.searchsorted(t_k, t_hit, side="right"), 1, t_k.size - 1)
                t_k = np.insert(t_k, at, t_hit)
                x_k = np.insert(x_k, at, np.column_stack([pk.x for pk in hits]), axis=1)
                kind_k = np.insert(kind_k, at, ROW_EXTREMUM)
                for j, pk in enumerate(hits):
                    row = rows + int(at[j]) + j
                    events.append(OutputEvent("extremum", pk.name, float(t_hit[j]), k, row, row, float(pk.value)))
            x_k[0] = t_k   # the time state (state 0, as in ``simulate``) is the row's time
            end = rows + t_k.size - 1
            events.append(OutputEvent("event" if seg.ended_by == -1 else "split", seg.phase, float(t_k[-1]), k,
                                      end, end + 1 if k < last else end))
            ts.append(t_k); xs.append(x_k); segs.append(np.full(t_k.size, k)); kinds.append(kind_k)
            rows += t_k.size
        return OutputRows(np.concatenate(ts), np.hstack(xs), np.concatenate(segs), np.concatenate(kinds),
                          traj.segments, events, added)

    def _resolve_segment(self, phase: str, t, x, p, resolve, rtol: float, max_levels: int):
        """(t, x) of one segment with samples added until the trapezoid over them reproduces the
        increments of the ``resolve`` states (``output_rows``)."""
        ph = self.phases[phase]
        f = np.asarray(self._rhs_fn(phase).map(t.size)(x, p))[resolve]
        scale = self.x_scale[resolve][:, None]
        span = t[-1] - t[0]
        # a run of cut intervals is integrated again in one call on the phase's sample grid
        # (``_integrate_runs``): one integration per run, not per interval; a run is at most a
        # quarter of the samples long, so each round cuts at least 4x finer
        longest = max(1, ph.samples // 4)
        for _ in range(max_levels):
            h = np.diff(t)
            if not h.size:
                break
            xr = x[resolve]
            dx = np.diff(xr, axis=1)
            noise = _OUTPUT_NOISE * (self.rtol * np.maximum(np.abs(xr[:, :-1]), np.abs(xr[:, 1:])) + self.atol * scale)
            excess = np.maximum(np.abs(dx - 0.5 * h * (f[:, :-1] + f[:, 1:])) - noise, 0.0)
            excess[:, h <= 1e-12 * span] = 0.0   # nothing left to cut
            target = rtol * np.abs(dx).sum(axis=1)
            cut = np.zeros(h.size, dtype=bool)
            for i in np.nonzero(excess.sum(axis=1) > target)[0]:
                # the fewest worst intervals whose cutting leaves at most half the budget
                order = np.argsort(excess[i])[::-1]
                left = excess[i].sum() - np.cumsum(excess[i, order])
                cut[order[:int(np.argmax(left <= 0.5 * target[i])) + 1]] = True
            if not cut.any():
                break
            runs = []   # [first interval, one past the last] of each run of cut intervals
            for j in np.nonzero(cut)[0]:
                if runs and runs[-1][1] == j and j - runs[-1][0] < longest:
                    runs[-1][1] = j + 1
                else:
                    runs.append([j, j + 1])
            starts = np.array([r[0] for r in runs])
            ends = np.array([r[1] for r in runs])
            lengths = t[ends] - t[starts]
            pool = self._integrate_runs(phase, x[:, starts], p, lengths)   # (n_x, runs, samples)
            # parts per interval of each run: a trapezoid defect falls as h^2 summed over a stretch, so
            # m parts leave E / m^2 of a run's excess E; m_r shares a quarter of the budget out evenly
            # (more where the next round finds it needed, never more than the new samples)
            run_excess = np.zeros((len(resolve), len(runs)))
            np.add.at(run_excess, (slice(None), np.repeat(np.arange(len(runs)), ends - starts)),
                      excess[:, np.concatenate([np.arange(a, b) for a, b in runs])])
            need = np.sqrt(4 * len(runs) * run_excess / np.maximum(target, 1e-300)[:, None]).max(axis=0)
            t_parts, x_parts, f_parts, prev = [], [], [], 0
            for r, (a, b) in enumerate(zip(starts, ends)):
                # the run's inner nodes are replaced by some of its new samples; its ends are kept
                m = int(min(max(2, math.ceil(min(need[r], ph.samples))) * (b - a), ph.samples))
                keep = np.unique(np.round(np.linspace(0, ph.samples, m + 1)).astype(int))[1:-1]
                t_parts += [t[prev:a + 1], t[a] + lengths[r] * keep / ph.samples]
                x_parts += [x[:, prev:a + 1], pool[:, r, keep - 1]]
                f_parts += [f[:, prev:a + 1], np.full((len(resolve), keep.size), np.nan)]
                prev = b
            t = np.concatenate(t_parts + [t[prev:]])
            x = np.hstack(x_parts + [x[:, prev:]])
            f = np.hstack(f_parts + [f[:, prev:]])
            new = np.nonzero(np.isnan(f[0]))[0]
            f[:, new] = np.asarray(self._rhs_fn(phase).map(new.size)(x[:, new], p))[resolve]
        return t, x

    def _integrate_runs(self, name: str, x0s, p, durations) -> np.ndarray:
        """States (n_x, J, samples) of phase ``name`` at the fractions 1/samples .. 1 of J stretches,
        each from its start state x0s[:, j] over durations[j] (s), by the phase's ``dense``
        integrator: the search's grid, the step bounded by a sixteenth of the stretch only (the
        stretch is a few samples inside the phase; its pulses began at the phase's start)."""
        n = durations.size
        interrupts.check()
        try:
            xf = self._mapped(self._dense[name], x0s, p, durations)
        except RuntimeError:
            interrupts.check()
            # e.g. a stretch that needs more steps than the integrator allows: sample by sample, by
            # the short integrator (SimulationError, naming the phase, if that fails too)
            samples = self.phases[name].samples
            out = np.zeros((self.n_x, n, samples))
            for j in range(n):
                xj = x0s[:, j]
                for i in range(samples):
                    xj = out[:, j, i] = self._integrate(name, xj, p, durations[j] / samples, short=True)[:, -1]
            return out
        return xf.reshape(self.n_x, n, -1)

    def _mapped(self, F: ca.Function, x0s, p, durations) -> np.ndarray:
        """F (a phase integrator of the scaled state, its duration after p) mapped over the columns
        x0s[:, j] (physical units) and durations[j] (s): its outputs side by side, in physical units."""
        n = durations.size
        p_n = np.vstack([np.repeat(p[:, None], n, axis=1), durations[None, :]])
        return np.asarray(F.map(n)(x0=x0s / self.x_scale[:, None], p=p_n)["xf"]) * self.x_scale[:, None]

    def _advance(self, phase: str, x, p, length, pieces: int, bin_: int, nominal=None):
        """x after ``length`` seconds of ``phase`` (MX), in ``pieces`` equal integrator calls of
        step-bound bin ``bin_``. ``nominal``: a callable giving the (MX) state it ends on in the
        numeric pass, which the last call returns (``_call``)."""
        F = self._piece_integrator(phase, bin_)
        for i in range(pieces):
            x = self._call(F, x, ca.vertcat(p, length / pieces), nominal if i == pieces - 1 else None)
        return x

    def _call(self, F: ca.Function, x, p, nominal=None):
        """F's end state(s) from x (MX, physical units; F integrates the scaled state). With
        ``nominal`` (a callable of the number of output columns: their MX states in the numeric
        pass) the call is a ``Replay``: it evaluates to those states and differentiates as F."""
        scale = ca.DM(self.x_scale)
        m = F.size2_out("xf")
        if nominal is None:
            xs = F(x0=x / scale, p=p)["xf"]
        else:
            if id(F) not in self._replays:
                self._replays[id(F)] = Replay(F)
            xs = self._replays[id(F)](x / scale, p, nominal(m) / ca.repmat(scale, 1, m))
        return xs * (scale if m == 1 else ca.repmat(scale, 1, m))

    #: the longest run of equal pieces one integrator call covers; a longer run is cut into calls of
    #: power-of-two lengths (at most ~log2 calls per run, and as many integrators per phase and bin)
    _RUN_MAX = 64

    def _advance_run(self, phase: str, x, p, step, count: int, bin_: int, nominal=None) -> list:
        """The states (MX) after each of ``count`` consecutive stretches of ``step`` seconds of
        ``phase`` from x: one integrator call with an output at the end of each (a few calls for
        long runs, ``_RUN_MAX``), the steps bounded as a piece of bin ``bin_``'s. The same flow map
        as ``count`` chained pieces; CVODES restarts only between calls (measured in issue 12:
        value + 4 forward directions of the carrier's return, 75 samples, 3125 -> 785 ms).
        ``nominal``: as ``_call``'s, called once per integrator call, in order."""
        out = []
        while count > 0:
            m = min(self._RUN_MAX, 1 << (count.bit_length() - 1))
            key = (phase, bin_, m)
            if key not in self._runs:
                self._runs[key] = self._factory[phase]["run"](self.phases[phase].max_duration_s / 2 ** bin_, m)
            # one product and one split, not a slice and a product per column (the graph is rebuilt for
            # most new designs: 599 grid columns cost 0.05 s of each rebuild in MX operations)
            cols = ca.horzsplit(self._call(self._runs[key], x, ca.vertcat(p, step), nominal))
            out += cols
            x, count = cols[-1], count - m
        return out

    # -- differentiable pass -------------------------------------------------------------------
    def _bin(self, name: str, duration_s: Optional[float]) -> int:
        """The step-bound bin of a graph piece of phase ``name`` about ``duration_s`` long: its
        integrator's step bound (in the time-scaled tau) is set for a span of max_duration / 2^i,
        the shortest at least 1.5x the piece (None: the phase's maximum duration, i = 0). The
        step in time then stays <= max_step_s for durations up to 1.5x the numeric pass's and
        >= max_step_s / 3 for the piece itself, so a short piece takes no more steps than its
        length needs. (With the phase's own bound every piece, however short, took max_duration /
        max_step steps: 1500 for the carrier's return, with sensitivities; with a search chunk's
        bound, a 0.5 ms peak-grid piece of the return was held to 3.3 us steps, not 100 us.)"""
        ph = self.phases[name]
        i = 0
        if duration_s is not None:
            while i < 16 and ph.max_duration_s / 2 ** (i + 1) >= 1.5 * duration_s:
                i += 1
        return i

    def _piece_integrator(self, name: str, i: int) -> ca.Function:
        if i == 0:
            return self._end[name]
        if (name, i) not in self._pieces:
            self._pieces[(name, i)] = self._factory[name]["piece"](self.phases[name].max_duration_s / 2 ** i)
        return self._pieces[(name, i)]

    def _piece(self, name: str, duration_s: Optional[float]):
        """(integrator, bin) of one graph piece of phase ``name`` about ``duration_s`` long (``_bin``)."""
        i = self._bin(name, duration_s)
        return self._piece_integrator(name, i), i
