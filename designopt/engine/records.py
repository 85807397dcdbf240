"""What the hybrid-system engine hands back: phases and peaks (its input), segments, located peaks,
the trajectory, and the output rows with their events."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import casadi as ca
import numpy as np

#: the event search integrates a phase in this many chunks of its maximum duration, stopping at the
#: first chunk with a crossing (so it never integrates far past the event)
_CHUNKS = 10
#: ``output_rows`` counts a trapezoid defect only beyond this many times the integrator's own
#: tolerance on the state (rtol |x| + atol scale): below it, cutting chases integration noise (the
#: rigid-mount cycle, F_sum and F_barrel impulses resolved at 3e-5: 1637 rows at 10, 1963 at 1,
#: 26 984 at 0; their trapezoid errors 1.2e-5 / 1.7e-5, 6.7e-6 / 7.8e-6, 2.8e-6 / 5.4e-6 relative)
_OUTPUT_NOISE = 10


@dataclass(frozen=True)
class Phase:
    """One smooth regime of the hybrid system.

    rhs(x, p) -> dx/dt; guard(x, p) -> g, the phase ends when g falls to <= 0 where
    armed(x, p) > 0; transition(x, p) -> x+ is applied at the end (identity if None).
    A split guard falling through 0 ends a segment but not the phase.
    """

    name: str
    rhs: ca.Function
    guard: ca.Function
    max_duration_s: float
    max_step_s: float
    armed: Optional[ca.Function] = None
    transition: Optional[ca.Function] = None
    samples: int = 200
    #: guards that only split the phase where the right-hand side has a kink (e.g. burnout), so
    #: no integrator step straddles it; the phase continues after a split
    splits: tuple = ()
    #: what it means when the guard is already <= 0 at the phase's start (a time guard the run
    #: has passed): the error then says this at once instead of integrating max_duration_s
    passed: str = ""
    #: rhs_values(x, p, c) -> dx/dt, ``rhs`` with the model's numeric values as the input c
    #: (``HybridSystem``'s ``values``): what a compiled library is generated from, so that one
    #: library serves every value of them
    rhs_values: Optional[ca.Function] = None
    #: this phase's values after the system's (c = [values, values_tail]): phases with one
    #: ``rhs_values`` told apart by a value share one library
    values_tail: tuple = ()
    #: (rhs_implicit(x, p, c, a) -> (dx/dt, r), accelerations(x, p, c) -> a) where ``rhs_values``
    #: solves r(a) = M a - F = 0 for accelerations a: the integrators' Jacobian is then taken with a
    #: held and da = -M^-1 dr (implicit-function theorem), instead of through the solve's operations
    implicit_values: Optional[tuple] = None


@dataclass(frozen=True)
class Peak:
    """The maximum of expr(x, p) over each contiguous run of ``phases`` in a schedule."""

    name: str
    expr: ca.Function
    phases: tuple[str, ...]


@dataclass
class Segment:
    phase: str
    t_start: float
    x_start: np.ndarray
    duration: float
    ended_by: int = -1  # -1: the phase's guard (the phase ends); i >= 0: split guard i

@dataclass
class PeakHit:
    name: str
    segment: int
    fraction: float  # tau of the argmax within the segment
    t: float
    value: float
    x: np.ndarray   # state at the peak


@dataclass
class Trajectory:
    """Result of the numeric pass: dense samples plus the event structure."""

    t: np.ndarray                # (n,)
    x: np.ndarray                # (n_x, n), physical units
    phase_index: np.ndarray      # (n,) index into ``segments`` of each sample
    segments: list[Segment]
    peaks: list[PeakHit]
    x_final: np.ndarray
    stats: dict = field(default_factory=dict)

    def event_times(self) -> np.ndarray:
        return np.array([s.t_start + s.duration for s in self.segments])

    def structure(self) -> tuple:
        """(phase, ended_by) of every segment: what the differentiable graph is built from."""
        return tuple((s.phase, s.ended_by) for s in self.segments)

    def phase_ends(self, phase: str) -> list[int]:
        """Indices of the segments that ended ``phase`` (by its guard), in order (one per visit)."""
        return [k for k, s in enumerate(self.segments) if s.phase == phase and s.ended_by == -1]

    def x_ends(self) -> np.ndarray:
        """State after each segment's transition (column k), as the graph's ``x_ends``."""
        starts = [s.x_start for s in self.segments[1:]] + [self.x_final]
        return np.column_stack(starts)

    def x_peaks(self) -> np.ndarray:
        return np.column_stack([pk.x for pk in self.peaks]) if self.peaks else np.zeros((self.x.shape[0], 0))


#: what a row of ``OutputRows`` is (history.csv's ``row_kind`` column): a sample of the flow, the
#: state at an event before its transition (the end of a segment, evaluated with the ending phase's
#: equations), the state after it (the start of the next segment, with the next phase's), a
#: located extremum
ROW_SAMPLE, ROW_BEFORE, ROW_AFTER, ROW_EXTREMUM = 0, 1, 2, 3


@dataclass
class OutputEvent:
    """An event (a segment's end) or a located extremum, with its rows in ``OutputRows``."""

    kind: str          # "event" (a phase's guard), "split" (a split guard, the phase goes on), "extremum"
    name: str          # the phase it ends, or the extremum's name
    t: float
    segment: int       # the segment it ends, or the extremum's segment
    row_before: int
    row_after: int     # the row after the transition (row_before for extrema and the run's end)
    value: float = math.nan   # an extremum's located value


@dataclass
class OutputRows:
    """A trajectory as the rows of an output table (``HybridSystem.output_rows``): ascending times,
    every event as two rows at the same time (before and after its transition), every located
    extremum as a row, and samples dense enough that the trapezoid over the rows reproduces the
    increments of the chosen states (the impulses). ``t``, ``x``, ``phase_index`` and ``segments``
    mean what they mean in ``Trajectory``, so what evaluates signals along one takes the other."""

    t: np.ndarray           # (n,)
    x: np.ndarray           # (n_x, n)
    phase_index: np.ndarray  # (n,) index into ``segments``: whose phase's equations hold at the row
    kind: np.ndarray        # (n,) ROW_SAMPLE, ROW_BEFORE, ROW_AFTER or ROW_EXTREMUM
    segments: list          # the trajectory's
    events: list            # OutputEvent, in time order
    refined: int = 0        # samples added to the numeric pass's

    def event_table(self, event_names: Optional[dict] = None, split_names: Sequence[str] = ()) -> str:
        """events.csv: one line per event and per located extremum, with the rows of history.csv
        (data rows counted from 0 after the header) that hold it: ``row_before`` the state at the
        event before its transition, ``row_after`` the state after it (the same row for an
        extremum and for the run's end). ``event_names``: phase -> the name of the event that ends
        it; ``split_names``: the split guards' names, by index."""
        names = event_names or {}
        lines = ["t [s],kind,event,phase,next_phase,row_before,row_after,value [SI]"]
        for ev in self.events:
            seg = self.segments[ev.segment]
            after = (self.segments[ev.segment + 1].phase
                     if ev.kind != "extremum" and ev.segment + 1 < len(self.segments) else "")
            if ev.kind == "extremum":
                label = ev.name
            elif ev.kind == "split":
                label = split_names[seg.ended_by] if seg.ended_by < len(split_names) else f"split {seg.ended_by}"
            else:
                label = names.get(ev.name, f"end of {ev.name}")
            value = repr(ev.value) if ev.kind == "extremum" else ""
            lines.append(f"{ev.t!r},{ev.kind},{label},{seg.phase},{after},{ev.row_before},{ev.row_after},{value}")
        return "\n".join(lines) + "\n"
