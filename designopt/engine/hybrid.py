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

import hashlib
import io
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import casadi as ca
import numpy as np

from designopt.engine import interrupts
from designopt.errors import SimulationError

#: the event search integrates a phase in this many chunks of its maximum duration, stopping at the
#: first chunk with a crossing (so it never integrates far past the event)
_CHUNKS = 10

#: ``output_rows`` counts a trapezoid defect only beyond this many times the integrator's own
#: tolerance on the state (rtol |x| + atol scale): below it, cutting chases integration noise (the
#: rigid-mount cycle, F_sum and F_barrel impulses resolved at 3e-5: 1637 rows at 10, 1963 at 1,
#: 26 984 at 0; their trapezoid errors 1.2e-5 / 1.7e-5, 6.7e-6 / 7.8e-6, 2.8e-6 / 5.4e-6 relative)
_OUTPUT_NOISE = 10

#: C compiler and flags for ``compile=True`` (overridden by $DESIGNOPT_CC and by $DESIGNOPT_OPT, e.g.
#: -O0 for a quick build of code that runs slower). -O1: the coupled model's three libraries
#: (value-independent, 2.9 MB of C each) built in 144 s and simulated the paper burst in 2.2 s
#: warm; -O2 232 s and 2.25 s; -O0 40 s and 3.4 s (README, Performance; 2-core machine, load 5-7)
_CC = "gcc"
_CFLAGS = ("-O1", "-fPIC", "-shared")
#: what ``_dae_source`` generates (part of the cache key: change it when the generated code changes)
_RECIPE = "dae + blockwise jac + fwd1, v2 (constant trailing parameters)"
#: seconds one library of the coupled model takes to build on an idle 2-core machine (the estimate the
#: first build announces): the flagship's two took 31 s and 26 s at -O1 idle; one took 147 s at load 8
_BUILD_ESTIMATE_S = 30


def compiles(mode, many: bool):
    """How integration.compile ``mode`` (True, False or "auto") compiles: True (build what is not
    cached), False (interpreted) or "cached" (the cached libraries, else interpreted). auto:
    $DESIGNOPT_COMPILE ("1" True, "0" False) if set (the CLI sets 1 for the commands that
    integrate one model many times), else True where the caller integrates this model many times
    (``many``: a design model), "cached" for a single run (a library costs minutes to build once)."""
    if mode == "auto":
        env = os.environ.get("DESIGNOPT_COMPILE", "").strip()
        if env in ("0", "1"):
            return env == "1"
        return True if many else "cached"
    return bool(mode)


_NOTED: set = set()


def _quiet() -> bool:
    """``designopt -q``: notices off (warnings stay); inherited by worker processes."""
    return os.environ.get("DESIGNOPT_QUIET") == "1"


def _note_once(line: str) -> None:
    """``line`` on stderr, once per process (not with -q)."""
    if line not in _NOTED and not _quiet():
        _NOTED.add(line)
        print(line, file=sys.stderr)


def _cflags() -> tuple:
    opt = os.environ.get("DESIGNOPT_OPT")
    return _CFLAGS if not opt else (opt,) + _CFLAGS[1:]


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


def _blockwise_jacobian(g: ca.Function, ins, outs, n_diff: Optional[int] = None) -> ca.Function:
    """``g.jacobian()`` (same name, scheme and sparsity) with each block ``jacobian(out_i, in_j)``.

    The integrator's Newton matrix of an interpreted DAE is ``jacobian(ode, x)``; built the same
    way here, the compiled one agrees with it to the last bit, so compiled and interpreted runs take
    the same steps (``g.jacobian()`` of all inputs at once differs by round-off, which changes the
    step sequence, and event times and sensitivities then differ at tolerance level).
    ``n_diff``: only the first n_diff parameters (input 3) are differentiated; the blocks of the
    others are structurally zero, because they are constants wherever the library is used (the
    model's values, ``HybridSystem``'s ``values``): d/dc of 140 values in every Newton matrix made
    the compiled simulation slower than the interpreted one (measured, issue 12).
    """
    J = g.jacobian()
    extra = [ca.SX.sym(J.name_in(g.n_in() + k), J.sparsity_in(g.n_in() + k)) for k in range(g.n_out())]
    blocks = []
    for o in outs:
        for j, i in enumerate(ins):
            if j == 3 and n_diff is not None:
                b = ca.horzcat(ca.jacobian(o, i[:n_diff]), ca.SX(o.numel(), i.numel() - n_diff))
            else:
                b = ca.jacobian(o, i)
            blocks.append(b)
    for k, b in enumerate(blocks):
        if n_diff is None and b.sparsity() != J.sparsity_out(k):
            raise RuntimeError(f"Jacobian block {J.name_out(k)} of {g.name()} has an unexpected sparsity")
    return ca.Function(J.name(), list(ins) + extra, blocks, J.name_in(), J.name_out())


def _forward_derivative(g: ca.Function, ins, outs, n_diff: Optional[int] = None) -> ca.Function:
    """``g.forward(1)`` (same name and scheme); with ``n_diff``, the seeds of the parameters after
    the first n_diff are ignored (constants, as in ``_blockwise_jacobian``)."""
    F = g.forward(1)
    if n_diff is None:
        return F
    args = F.sx_in()
    arg_in, seeds = args[:g.n_in()], args[g.n_in() + g.n_out():]
    var = ca.vertcat(*[a if j != 3 else a[:n_diff] for j, a in enumerate(arg_in)])
    seed = ca.vertcat(*[ca.vec(s) if j != 3 else s[:n_diff] for j, s in enumerate(seeds)])
    fwd = [ca.jtimes(o, var, seed) if o.numel() else ca.SX(o.sparsity()) for o in g.call(arg_in)]
    return ca.Function(F.name(), args, fwd, F.name_in(), F.name_out())


def _with_constants(F: ca.Function, constants: np.ndarray) -> ca.Function:
    """Integrator ``F`` of a value-independent DAE with its trailing parameters fixed to
    ``constants`` (the model's values and the state scale): inputs x0 and p, output xf."""
    x0 = ca.MX.sym("x0", F.sparsity_in("x0"))
    p = ca.MX.sym("p", F.size1_in("p") - constants.size)
    return ca.Function(F.name(), [x0, p], [F(x0=x0, p=ca.vertcat(p, ca.DM(constants)))["xf"]], ["x0", "p"], ["xf"])


def _dae_function(fname: str, dae: dict) -> ca.Function:
    """An integrator DAE as a Function with the full dyn_in/dyn_out scheme (what ``ca.integrator`` takes)."""
    none = ca.SX(0, 1)
    ins = [ca.SX.sym("t"), dae["x"], ca.SX.sym("z", 0, 1), dae["p"], ca.SX.sym("u", 0, 1)]
    return ca.Function(fname, ins, [dae["ode"], none, none, none], ca.dyn_in(), ca.dyn_out())


def _dae_source(fd: ca.Function, n_diff: Optional[int] = None) -> str:
    """C source of a DAE Function with the derivatives its integrators use (``_RECIPE``).

    CasADi looks an external's derivatives up in its library by name, so they go into the same
    file: the Jacobian (the integrator's Newton matrix, and the transposed products of adjoint
    sensitivities, see ``_load_dae``) and the first forward derivative (forward sensitivities).
    That is all first-order sensitivities need (cvodes runs without second-order correction).
    Sensitivities of sensitivities (a Hessian through an integrator, or idas's forward
    sensitivities, which use its second-order correction) would need the derivatives of these too
    and fail with "Derivatives cannot be calculated for fwd1_dae_...": nothing here takes them,
    and the model's second derivatives are NaN in places (the interpreted ones fail as well).
    ``n_diff``: derivatives by the first n_diff parameters only (``_blockwise_jacobian``).
    """
    ins = fd.sx_in()
    outs = fd.call(ins)
    cg = ca.CodeGenerator(f"{fd.name()}.c")
    for g in (fd, _blockwise_jacobian(fd, ins, outs, n_diff), _forward_derivative(fd, ins, outs, n_diff)):
        cg.add(g)
    return cg.dump()


def _build_library(exe: str, source: str, lib: Path) -> Optional[str]:
    """Compile ``source`` to the shared library ``lib`` atomically; None, or why it failed."""
    try:
        with tempfile.TemporaryDirectory(prefix="designopt-cg-") as work:
            c_file = Path(work) / f"{lib.stem}.c"
            c_file.write_text(source)
            handle, tmp = tempfile.mkstemp(prefix=f".{lib.name}.", suffix=".tmp", dir=lib.parent)
            os.close(handle)
            try:
                run = subprocess.run([exe, *_cflags(), str(c_file), "-o", tmp, "-lm"], capture_output=True, text=True)
                if run.returncode != 0:
                    return f"{Path(exe).name} failed: " + (run.stderr.strip().splitlines() or
                                                          [f"exit status {run.returncode}"])[-1]
                os.replace(tmp, lib)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
    except (OSError, subprocess.SubprocessError) as err:
        return _last_line(err)
    return None


def _build_locked(exe: str, fd: ca.Function, lib: Path, n_diff: Optional[int] = None) -> Optional[str]:
    """Generate and compile ``fd``'s library unless another process has, under a lock file beside
    it (so concurrent runs build each library once); None, or why it failed."""
    try:
        import fcntl
    except ImportError:   # not POSIX: concurrent builds race harmlessly (atomic replace)
        fcntl = None
    lock_file = lib.with_suffix(".lock")
    try:
        with open(lock_file, "a") as lock:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                if lib.exists() and _load_dae(fd.name(), lib) is not None:
                    return None
                return _build_library(exe, _dae_source(fd, n_diff), lib)
            finally:
                # a waiter holding the old file then finds the library (or builds it again)
                lock_file.unlink(missing_ok=True)
    except (OSError, RuntimeError) as err:
        return _last_line(err)


def _last_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[-1] if text else type(err).__name__


def _load_dae(fname: str, lib) -> Optional[ca.Function]:
    """The compiled DAE ``fname`` of library ``lib`` (None if it cannot be loaded), wrapped so that
    CasADi differentiates it with the same arithmetic as the interpreted SX DAE, and compiled and
    interpreted runs take the very same integrator steps.

    The integrator's Newton matrix is the MX Jacobian of this wrapper: ``ad_weight`` 1 makes it
    reverse sweeps, which (the external's reverse mode disabled) are answered from the generated
    blockwise ``jac_`` function, bit-identical to the interpreted ``jacobian(ode, x)``; forward
    directions (forward sensitivities) go through the generated ``fwd1_`` (``jac_penalty`` -1:
    never through the Jacobian), bit-identical to the interpreted forward mode. Adjoint
    sensitivities use the transposed Jacobian. (By default CasADi would build the Newton matrix
    from reverse directions, which differ from ``jacobian(ode, x)`` by round-off; the step
    sequence then differs and so do the results, at tolerance level.)
    """
    try:
        fe = ca.external(fname, str(lib), {"enable_reverse": False, "jac_penalty": -1})
    except RuntimeError:
        return None
    args = fe.mx_in()
    return ca.Function(f"{fname}_compiled", args, fe.call(args), fe.name_in(), fe.name_out(), {"ad_weight": 1})


class _Lazy(dict):
    """phase name -> an integrator, created by ``make(name)`` on first use."""

    def __init__(self, make):
        super().__init__()
        self._make = make

    def __missing__(self, key):
        value = self[key] = self._make(key)
        return value


class HybridSystem:
    """A set of phases over one state vector, compiled once into integrators.

    x_scale: nominal magnitude of each state; integration runs in x / x_scale so one absolute
    tolerance serves states from 1e-6 kg to 1e8 Pa.
    compile: generate each phase's integrator DAE (with its derivatives) as C, build it with gcc
    -O1 (cached by a content hash in $DESIGNOPT_CACHE or ~/.cache/designopt) and load it with
    ``casadi.external`` for cvodes / idas; falls back to the interpreted DAE, with a warning, when
    the compiler is missing or fails; "cached": the cached libraries only (``compiles``).
    Collocation stays interpreted.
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
        #: "cached": use the cached libraries only, build none (``compiles``)
        self._build = compile != "cached"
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
        self._rate: dict[str, ca.Function] = {}
        self._peak_rate: dict[tuple[str, str], ca.Function] = {}
        self._pieces: dict[tuple[str, int], ca.Function] = {}
        self._runs: dict[tuple[str, int, int], ca.Function] = {}
        #: ``sample_plan`` joins equal inner stretches into runs (False: one piece per sample, the
        #: path before runs, for benchmarks/design_gradient.py --compare)
        self.grid_runs = True
        for ph in phases:
            self._compile(ph)
        self._graphs: dict[tuple, ca.Function] = {}

    # -- compilation ---------------------------------------------------------------------------
    def _compile(self, ph: Phase) -> None:
        p, dae = self._scaled_dae(ph)
        constants = None   # appended to every call's p: the values of a value-independent library
        if self.compile and self.method != "collocation":
            if self._compiled is None:   # first phase: build every phase's library at once
                self._compiled = self._compile_daes()
            if self._compiled.get(ph.name) is not None:
                dae = self._compiled[ph.name]
                if self.values is not None:
                    constants = np.concatenate([self.values, ph.values_tail, self.x_scale])
        elif self.values is not None and self.method != "collocation":
            # interpreted, from the same value-independent DAE a library is generated from (the
            # reference compiled runs are compared with bit for bit)
            dae = self._scaled_dae(ph, values=True)[1]
            constants = np.concatenate([self.values, ph.values_tail, self.x_scale])
        grid = list(np.linspace(0, 1, ph.samples + 1)[1:])
        chunk = ph.max_duration_s / _CHUNKS
        if self.method == "collocation":
            # Radau IIA collocation (order 5) on a fixed mesh: elements no longer than max_step_s
            # (over the phase's maximum duration, so shorter segments get finer elements); the
            # mesh is finest in the short in-bore phases, i.e. refined around each shot
            def make(name, out_grid, elements, strict=True):
                return ca.integrator(name, "collocation", dae, 0.0, out_grid, {
                    "number_of_finite_elements": max(1, int(elements)), "interpolation_order": 3,
                    "collocation_scheme": "radau", "rootfinder": "newton",
                    "rootfinder_options": {"abstol": 1e-10, "max_iter": 30, "error_on_fail": strict}})
            n_end = math.ceil(ph.max_duration_s / ph.max_step_s)
            n_search = math.ceil(chunk / ph.samples / ph.max_step_s)
            self._factory[ph.name] = {
                "end": lambda: make(f"{ph.name}_end", [1.0], n_end),
                "piece": lambda span: make(f"{ph.name}_piece", [1.0], math.ceil(span / ph.max_step_s)),
                # the search may cross a split (a kink) inside an element, where Newton can fail: its
                # samples past the first crossing are discarded and the crossing itself is refined by
                # the strict short integrator, whose last element then ends on the kink
                "search": lambda: make(f"{ph.name}_search", grid, n_search, strict=False),
                # refinements: a finer mesh is tried where Newton fails on the coarse one (contact onsets)
                "short": lambda: [make(f"{ph.name}_short{i}", [1.0], max(n_search, 2) * 4 ** i) for i in range(3)],
            }
        else:
            opts = {"reltol": self.rtol, "abstol": self.atol, "max_num_steps": 100_000,
                    "max_step_size": ph.max_step_s / ph.max_duration_s}
            if self.method == "cvodes":
                opts["second_order_correction"] = False
                opts["fsens_err_con"] = True
            # the search integrates chunks of max_duration / _CHUNKS: its step bound in tau is larger
            search_opts = dict(opts, max_step_size=ph.max_step_s / chunk)

            def make(kind, out_grid, options):
                F = ca.integrator(f"{ph.name}_{kind}", self.method, dae, 0.0, out_grid, options)
                return F if constants is None else _with_constants(F, constants)
            self._factory[ph.name] = {
                "end": lambda: make("end", [1.0], opts),
                # a graph piece of about ``span`` seconds: its step bound in tau sized for that span
                "piece": lambda span: make("piece", [1.0], dict(opts, max_step_size=ph.max_step_s / span)),
                # ``count`` consecutive graph pieces of one length, about ``span`` seconds each, in one
                # call: the state at the end of each (``_advance_run``)
                "run": lambda span, count: make(f"run{count}", [float(i) for i in range(1, count + 1)],
                                                dict(opts, max_step_size=ph.max_step_s / span)),
                "search": lambda: make("search", grid, search_opts),
                # output refinement (``output_rows``): a stretch of a few samples, on the search's grid,
                # its steps bounded by a sixteenth of the stretch only
                "dense": lambda: make("dense", grid, dict(opts, max_step_size=1 / 16)),
                "short": lambda: [make("short", [1.0], {k: v for k, v in opts.items() if k != "max_step_size"})],
            }
        self._chunk[ph.name] = chunk
        xp = ca.SX.sym("x", self.n_x)
        for i, guard in [(-1, ph.guard)] + list(enumerate(ph.splits)):
            g = guard(xp, p)
            self._rate[(ph.name, i)] = ca.Function(f"{ph.name}_grate{i + 1}", [xp, p],
                                                   [g, ca.jtimes(g, xp, ph.rhs(xp, p)), ph.rhs(xp, p)])
        for pk in self.peaks:
            if ph.name in pk.phases:
                e = pk.expr(xp, p)
                de = ca.jtimes(e, xp, ph.rhs(xp, p))
                self._peak_rate[(pk.name, ph.name)] = ca.Function(
                    f"{pk.name}_{ph.name}_rate", [xp, p], [e, de, ca.jtimes(de, xp, ph.rhs(xp, p))])

    def _scaled_dae(self, ph: Phase, values: bool = False):
        """(p, the integrator DAE of ``ph``): scaled state, time-scaled, duration as the parameter
        after p. ``values``: from ``rhs_values``, with the model's values c and the state scale
        as the parameters after the duration (a DAE that holds no number of the config)."""
        xs = ca.SX.sym("xs", self.n_x)        # scaled state
        p = ca.SX.sym("p", self.n_p)
        dur = ca.SX.sym("duration")
        if values:
            c = ca.SX.sym("c", self.values.size + len(ph.values_tail))
            scale = ca.SX.sym("x_scale", self.n_x)
            f = ph.rhs_values(xs * scale, p, c)
            return p, {"x": xs, "p": ca.vertcat(p, dur, c, scale), "ode": dur * f / scale}
        scale = ca.DM(self.x_scale)
        f = ph.rhs(xs * scale, p)
        return p, {"x": xs, "p": ca.vertcat(p, dur), "ode": dur * f / scale}

    def _compile_daes(self) -> dict[str, Optional[ca.Function]]:
        """Every phase's integrator DAE compiled to C (``_CFLAGS``) and loaded by ``casadi.external``.

        A library is named by a hash of what its C source is generated from (the serialized DAE,
        the code-generation recipe ``_RECIPE``, casadi version, machine, compiler and flags), so
        phases with the same right-hand side (the carrier's return, the lock time and the
        settling all move the robot with the carrier in battery or returning) share one, and a
        warm cache costs neither differentiation nor code generation. Libraries live in
        $DESIGNOPT_CACHE (default ~/.cache/designopt). Missing ones are generated and compiled in
        parallel, each under a temporary name then moved into place (atomic), and each under a
        lock file, so that concurrent processes (Pareto workers, test workers) build it once. A
        phase whose library cannot be built (no compiler, compiler error) stays interpreted
        (None); one line on stderr says so.
        """
        cc = os.environ.get("DESIGNOPT_CC", _CC)
        cache = Path(os.environ.get("DESIGNOPT_CACHE") or Path.home() / ".cache" / "designopt")
        out: dict[str, Optional[ca.Function]] = {}
        todo: dict[str, tuple] = {}   # fname -> (DAE Function, library, phases)
        # with values, the derivatives by p and the duration only: c and the scale are constants
        n_diff = self.n_p + 1 if self.values is not None else None
        # one hash per DAE: phases with one rhs_values share theirs, the others have their own
        named: dict = {}   # rhs_values id or phase name -> (fname, DAE, loaded library or None)
        for ph in self.phases.values():
            which = id(ph.rhs_values) if self.values is not None else ph.name
            shared = named.get(which)
            if shared is None:
                dae = self._scaled_dae(ph, values=self.values is not None)[1]
                key = hashlib.sha256("\0".join([_RECIPE, ca.__version__, platform.machine(), cc, *_cflags(),
                                                 str(n_diff), _dae_function("dae", dae).serialize()]).encode())
                fname = f"dae_{key.hexdigest()[:20]}"   # a C identifier
                lib = cache / f"{fname}.so"
                shared = named[which] = (fname, dae, _load_dae(fname, lib) if lib.exists() else None)
            fname, dae, out[ph.name] = shared
            if out[ph.name] is None:   # missing, or unreadable (e.g. truncated by a crash)
                entry = todo.setdefault(fname, (_dae_function(fname, dae), cache / f"{fname}.so", [], n_diff))
                entry[2].append(ph.name)
        if not todo:
            return out
        if not self._build:   # a single run: interpreted rather than minutes of gcc first
            _note_once("designopt: interpreted: this model's C library is not built yet (integration.compile "
                       "auto builds it in optimize, pareto, sensitivity and calibrate; true builds it here, "
                       "about 30 s once on an idle machine, then every run of this model is 2-4x faster)")
            return out
        failures = []
        exe = shutil.which(cc)
        if exe is None:
            failures.append(f"compiler {cc!r} not found")
        else:
            try:
                cache.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                failures.append(_last_line(err))
            else:
                workers = max(1, min(len(todo), os.cpu_count() or 1))
                started = time.perf_counter()
                # one line: what is built and for how long, completed by the time it took
                print(f"designopt: compiling {len(todo)} right-hand side librar{'y' if len(todo) == 1 else 'ies'} "
                      f"of this model to C ({Path(exe).name} {_cflags()[0]}, {workers} at a time, roughly "
                      f"{_BUILD_ESTIMATE_S * math.ceil(len(todo) / workers):.0f} s on an idle 2-core machine, several times "
                      f"that when it is busy; once "
                      f"{'for its structure, whatever its values' if self.values is not None else 'for its values'}: "
                      f"cached in {cache}) ...", end="", file=sys.stderr if not _quiet() else io.StringIO(),
                      flush=True)
                with ThreadPoolExecutor(max_workers=workers) as pool:
                    jobs = {fname: pool.submit(_build_locked, exe, fd, lib, n_d)
                            for fname, (fd, lib, _, n_d) in todo.items()}
                for fname, (_, lib, names, _) in todo.items():
                    error = jobs[fname].result()
                    loaded = _load_dae(fname, lib) if error is None else None
                    if error is None and loaded is None:
                        error = f"cannot load {lib}"
                    if error is not None:
                        failures.append(error)
                    for name in names:
                        out[name] = loaded
                print(f" {'failed' if failures else 'done'} in {time.perf_counter() - started:.0f} s",
                      file=sys.stderr if not _quiet() else io.StringIO(), flush=True)
        if failures:
            n = sum(v is None for v in out.values())
            print(f"designopt: warning: {n} of {len(out)} phase(s) not compiled, using the interpreted "
                  f"right-hand side ({failures[0]})", file=sys.stderr)
        return out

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
        for a split, the last point before the kink, so its state carries the left-hand rates.
        """
        rate = self._rate[(ph.name, which)]
        lo, hi, x_lo = 0.0, h, np.asarray(x_left)
        delta = h * g_left / (g_left - g_right)
        best = None
        for _ in range(80):
            try:
                xe = self._integrate(ph.name, x_left, p, delta, short=True)[:, -1]
                gv, gdot = (float(v) for v in rate(xe, p)[:2])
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
            if abs(step) <= 1e-13 * h or hi - lo <= 1e-13 * h:
                break
            delta = candidate if lo < candidate < hi else 0.5 * (lo + hi)
        if which >= 0 or best is None:
            return lo, x_lo
        return best

    def _find_peaks(self, traj: Trajectory, p) -> list[PeakHit]:
        hits = []
        for pk in self.peaks:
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
                vals = np.asarray(pk.expr.map(cols.size)(traj.x[:, cols], p)).ravel()
                j = cols[int(np.argmax(vals))]
                seg_i = int(traj.phase_index[j])
                seg = traj.segments[seg_i]
                in_seg = cols[traj.phase_index[cols] == seg_i]
                # bracket: the samples either side of the best one, or the segment's ends
                if j == in_seg[0]:
                    lo, x_lo = 0.0, seg.x_start
                else:
                    lo, x_lo = traj.t[j - 1] - seg.t_start, traj.x[:, j - 1]
                hi = seg.duration if j == in_seg[-1] else traj.t[j + 1] - seg.t_start
                t_peak = self._refine_peak(pk, seg, p, lo, x_lo, hi)
                tau = t_peak / seg.duration
                xe = (self._integrate(seg.phase, x_lo, p, t_peak - lo, short=True)[:, -1]
                      if t_peak > lo else np.asarray(x_lo))
                hits.append(PeakHit(pk.name, seg_i, tau, seg.t_start + tau * seg.duration,
                                    float(pk.expr(xe, p)), np.asarray(xe).ravel()))
        return hits

    def _refine_peak(self, pk: Peak, seg: Segment, p, lo: float, x_lo, hi: float) -> float:
        """Local time of the maximum within [lo, hi]: bisection on the sign of d expr / dt.

        The samples bracket the maximum but may straddle a fast transition (a part engaging),
        so Newton alone is not safe. Returns the bracket end when the maximum is at a boundary.
        """
        rate = self._peak_rate[(pk.name, seg.phase)]

        t0 = lo

        def slope(t_local):
            x = (self._integrate(seg.phase, x_lo, p, t_local - t0, short=True)[:, -1]
                 if t_local > t0 else x_lo)
            return float(rate(x, p)[1])

        s_lo, s_hi = slope(lo), slope(hi)
        if s_lo == 0 and s_hi < 0:
            # a contact's first touch (a force ~ d^1.5 has zero slope at d = 0; the phase may start
            # exactly there): look just inside before taking the bracket's end as the maximum
            probe = lo + 1e-6 * (hi - lo)
            s_probe = slope(probe)
            if s_probe > 0:
                lo, s_lo = probe, s_probe
        if s_lo <= 0 and s_hi <= 0:
            return lo
        if s_lo >= 0 and s_hi >= 0:
            return hi
        # Illinois (modified regula falsi): bracketing like bisection, superlinear like the secant
        side, previous = 0, None
        for _ in range(60):
            mid = hi - s_hi * (hi - lo) / (s_hi - s_lo)
            s_mid = slope(mid)
            if previous is not None and abs(mid - previous) <= 1e-13 * max(seg.duration, 1e-300):
                return mid
            previous = mid
            if s_mid > 0:
                lo, s_lo = mid, s_mid
                if side == -1:
                    s_hi *= 0.5
                side = -1
            else:
                hi, s_hi = mid, s_mid
                if side == 1:
                    s_lo *= 0.5
                side = 1
            if hi - lo <= 1e-12 * max(seg.duration, 1e-300) or s_mid == 0:
                return mid
        return 0.5 * (lo + hi)

    # -- states at given times ----------------------------------------------------------------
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
        that way). The samples are at most max_duration / (samples * 10) apart (0.15 ms on the
        carrier's return), so the interpolation error of the robot's motion (modes below 40 Hz)
        is ~(omega h)^4 / 384 < 1e-11 relative; only the weapon's fast internal states (carrier
        impacts) are interpolated less accurately, and no design output reads them at a sample.
        """
        times = np.asarray(times, dtype=float).ravel()
        out = np.zeros((self.n_x, times.size))
        seg_of = self.sample_segments(traj, times)
        for k in np.unique(seg_of):
            seg = traj.segments[k]
            cols = np.nonzero(traj.phase_index == k)[0]
            cols = cols[traj.t[cols] > seg.t_start]
            t_nodes = np.concatenate([[seg.t_start], traj.t[cols]])
            x_nodes = np.hstack([seg.x_start[:, None], traj.x[:, cols]])
            keep = np.concatenate([[True], np.diff(t_nodes) > 0])
            t_nodes, x_nodes = t_nodes[keep], x_nodes[:, keep]
            rhs = self.phases[seg.phase].rhs.map(t_nodes.size)
            f_nodes = np.asarray(rhs(x_nodes, p))
            mine = np.nonzero(seg_of == k)[0]
            for i in mine:
                t = times[i]
                j = int(np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, max(t_nodes.size - 2, 0)))
                if t_nodes.size == 1 or t <= t_nodes[j]:
                    out[:, i] = x_nodes[:, j]
                    continue
                h = t_nodes[j + 1] - t_nodes[j]
                s = (t - t_nodes[j]) / h
                h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
                h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
                out[:, i] = (h00 * x_nodes[:, j] + h10 * h * f_nodes[:, j]
                             + h01 * x_nodes[:, j + 1] + h11 * h * f_nodes[:, j + 1])
        return out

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
        f = np.asarray(ph.rhs.map(t.size)(x, p))[resolve]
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
            f[:, new] = np.asarray(ph.rhs.map(new.size)(x[:, new], p))[resolve]
        return t, x

    def _integrate_runs(self, name: str, x0s, p, durations) -> np.ndarray:
        """States (n_x, J, samples) of phase ``name`` at the fractions 1/samples .. 1 of J stretches,
        each from its start state x0s[:, j] over durations[j] (s), by the phase's ``dense``
        integrator: the search's grid, the step bounded by a sixteenth of the stretch only (the
        stretch is a few samples inside the phase; its pulses began at the phase's start)."""
        F = self._dense[name]
        n = durations.size
        interrupts.check()
        args = dict(x0=x0s / self.x_scale[:, None], p=np.vstack([np.repeat(p[:, None], n, axis=1), durations[None, :]]))
        try:
            xf = np.asarray(F.map(n)(**args)["xf"])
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
        return (xf * self.x_scale[:, None]).reshape(self.n_x, n, -1)

    def _advance(self, phase: str, x, p, length, pieces: int, bin_: int):
        """x after ``length`` seconds of ``phase`` (MX), in ``pieces`` equal integrator calls of
        step-bound bin ``bin_``."""
        scale = ca.DM(self.x_scale)
        F = self._piece_integrator(phase, bin_)
        for _ in range(pieces):
            x = F(x0=x / scale, p=ca.vertcat(p, length / pieces))["xf"] * scale
        return x

    #: the longest run of equal pieces one integrator call covers; a longer run is cut into calls of
    #: power-of-two lengths (at most ~log2 calls per run, and as many integrators per phase and bin)
    _RUN_MAX = 64

    def _advance_run(self, phase: str, x, p, step, count: int, bin_: int) -> list:
        """The states (MX) after each of ``count`` consecutive stretches of ``step`` seconds of
        ``phase`` from x: one integrator call with an output at the end of each (a few calls for
        long runs, ``_RUN_MAX``), the steps bounded as a piece of bin ``bin_``'s. The same flow map
        as ``count`` chained pieces; CVODES restarts only between calls (measured in issue 12:
        value + 4 forward directions of the carrier's return, 75 samples, 3125 -> 785 ms)."""
        scale = ca.DM(self.x_scale)
        out = []
        while count > 0:
            m = min(self._RUN_MAX, 1 << (count.bit_length() - 1))
            key = (phase, bin_, m)
            if key not in self._runs:
                self._runs[key] = self._factory[phase]["run"](self.phases[phase].max_duration_s / 2 ** bin_, m)
            xs = self._runs[key](x0=x / scale, p=ca.vertcat(p, step))["xf"]
            cols = [xs[:, j] * scale for j in range(m)]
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

    def graph(self, structure: Sequence[tuple[str, int]], peak_names: Sequence[tuple[str, int]],
              fractions: Optional[Sequence[float]] = None, durations: Optional[Sequence[float]] = None,
              sample_plan: Sequence[tuple] = ()) -> ca.Function:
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
        are still chained from its start. Equal inner intervals (the peak grid) are one
        integrator call per run with an output at each sample (``_advance_run``): on the flagship
        model at 1/3 scale this halved the exact Jacobian (benchmarks/design_gradient.py --compare).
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
        bins = tuple(tuple(piece(k, m)[1] for m in range(len(spans[k]))) for k in range(len(structure)))
        # extrema on a segment's end (e.g. a load still falling when the run ends) are boundary
        # extrema: the state at the event, whose time moves with p by the implicit-function
        # theorem (or stays put, for the run's end); not the state a fixed time after the start
        at_end = tuple(j for j in range(len(peak_names)) if fractions is not None and fractions[j] >= 1 - 1e-9)
        key = (tuple(structure), tuple(peak_names), order, bins, tuple(sample_plan), at_end)
        if key in self._graphs:
            return self._graphs[key]
        n_seg = len(structure)
        x0 = ca.MX.sym("x0", self.n_x)
        p = ca.MX.sym("p", self.n_p)
        dur0 = ca.MX.sym("durations", n_seg)
        frac = ca.MX.sym("peak_fractions", len(peak_names))
        n_samples = self.plan_samples(sample_plan)
        t_samples = ca.MX.sym("sample_times", n_samples)
        scale = ca.DM(self.x_scale)
        x = x0
        ends, t_events, peaks_x, samples_x = [], [], [None] * len(peak_names), []
        for k, (name, ended_by) in enumerate(structure):
            ph = self.phases[name]
            # states at the peaks inside this segment, in time order (envelope theorem: no
            # correction needed), each integrated on from the one before
            x_piece, reached, m = x, 0, 0     # the state at fraction ``reached`` of the segment
            for j in order:
                if peak_names[j][1] == k:
                    step = frac[j] - reached
                    xs = piece(k, m)[0](x0=x_piece / scale, p=ca.vertcat(p, step * dur0[k]))["xf"] * scale
                    peaks_x[j] = x_piece = ca.if_else(step > 0, xs, x_piece)
                    reached, m = frac[j], m + 1
            pieces = sample_plan[k] if k < len(sample_plan) else ()
            if pieces:   # the segment's end along its sample times
                x_at, t_at = x, x[0]
                for n, bin_, reps in pieces[:-1]:
                    if reps == 1:
                        t_i = t_samples[len(samples_x)]
                        x_at, t_at = self._advance(name, x_at, p, t_i - t_at, n, bin_), t_i
                        samples_x.append(x_at)
                    else:   # a run of equal stretches (inner ones: from a sample, one piece each)
                        t_i = t_samples[len(samples_x) + reps - 1]
                        samples_x += self._advance_run(name, x_at, p, (t_i - t_at) / reps, reps, bin_)
                        x_at, t_at = samples_x[-1], t_i
                xe = self._advance(name, x_at, p, x[0] + dur0[k] - t_at, *pieces[-1][:2])
            else:        # on from its last peak
                rest = 1 - reached
                xe = piece(k, m)[0](x0=x_piece / scale, p=ca.vertcat(p, rest * dur0[k]))["xf"] * scale
            g, gdot, f = self._rate[(name, ended_by)](xe, p)
            d_dur = ca.if_else(gdot != 0, -g / gdot, 0)
            x_end = xe + f * d_dur
            for j in at_end:
                if peak_names[j][1] == k:
                    peaks_x[j] = x_end
            t_events.append(x_end[0])
            x = ph.transition(x_end, p) if ph.transition is not None and ended_by == -1 else x_end
            ends.append(x)
        fn = ca.Function("hybrid_graph", [x0, p, dur0, frac, t_samples],
                         [ca.horzcat(*ends), ca.horzcat(*peaks_x) if peaks_x else ca.MX(self.n_x, 0),
                          ca.vertcat(*t_events), ca.horzcat(*samples_x) if samples_x else ca.MX(self.n_x, 0)],
                         ["x0", "p", "durations", "peak_fractions", "sample_times"],
                         ["x_ends", "x_peaks", "t_events", "x_samples"])
        self._graphs[key] = fn
        return fn

    @staticmethod
    def peak_order(peak_names, fractions=None) -> tuple:
        """Peak indices by segment, then by time within it (what ``graph`` chains)."""
        return tuple(sorted(range(len(peak_names)), key=lambda j: (
            peak_names[j][1], 0.0 if fractions is None else float(fractions[j]), j)))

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

    def __init__(self, name, system: HybridSystem, x0: ca.Function, schedule, outputs, n_out: int, opts=None,
                 sample_times=None):
        ca.Callback.__init__(self)
        self.system, self.x0_fun, self.schedule, self.outputs_fn, self.n_out = system, x0, list(schedule), outputs, n_out
        self.sample_times = None if sample_times is None else np.asarray(sample_times, dtype=float).ravel()
        self.n_p = system.n_p
        self.last_error: Optional[SimulationError] = None
        self._cache: dict[bytes, tuple] = {}
        self._fns: dict[tuple, tuple[ca.Function, ca.Function]] = {}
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
            durations, fractions, names = HybridSystem.graph_inputs(traj)
            plan, x_samples = (), np.zeros((self.system.n_x, 0))
            if self.sample_times is not None:
                try:
                    plan = self.system.sample_plan(traj, self.sample_times)
                except ValueError as err:
                    raise SimulationError(f"sample times: {err}") from None
                x_samples = self.system.states_at(traj, theta, self.sample_times)
            value_fn, jac_fn = self._functions(traj, names, plan)
            self._cache[key] = (traj, durations, fractions, value_fn, jac_fn, x_samples)
        return self._cache[key]

    def _outputs(self, x_ends, x_peaks, t_events, p, traj, x_samples):
        if self.sample_times is None:
            return self.outputs_fn(x_ends, x_peaks, t_events, p, traj)
        return self.outputs_fn(x_ends, x_peaks, t_events, p, traj, x_samples)

    def _functions(self, traj: Trajectory, names, plan=()):
        g = self.system.graph(traj.structure(), names, [pk.fraction for pk in traj.peaks],
                              [s.duration for s in traj.segments], plan)   # cached by the system
        key = id(g)
        if key not in self._fns:
            p = ca.MX.sym("p", self.system.n_p)
            dur = ca.MX.sym("d", len(traj.segments))
            frac = ca.MX.sym("f", len(names))
            times = ca.DM([] if self.sample_times is None else self.sample_times)
            res = g(x0=self.x0_fun(p), p=p, durations=dur, peak_fractions=frac, sample_times=times)
            out = self._outputs(res["x_ends"], res["x_peaks"], res["t_events"], p, traj, res["x_samples"])
            # forward mode, one direction per parameter (jtimes with the identity): for many
            # parameters and few outputs ca.jacobian picks the adjoint, which fails through the
            # weapon phases (NaN in CVODES's backward quadratures)
            jac = ca.Function("graph_jacobian", [p, dur, frac], [ca.jtimes(out, p, ca.DM.eye(self.system.n_p))])
            # the value needs no second integration: the same outputs of the numeric pass's states
            # (equal to the graph's to the integration tolerance; the graph is for derivatives)
            xe = ca.MX.sym("x_ends", *traj.x_ends().shape)
            xk = ca.MX.sym("x_peaks", *traj.x_peaks().shape)
            te = ca.MX.sym("t_events", len(traj.segments))
            xs = ca.MX.sym("x_samples", self.system.n_x, times.numel())
            value = ca.Function("outputs_value", [xe, xk, te, p, xs], [self._outputs(xe, xk, te, p, traj, xs)])
            self._fns[key] = (value, jac)
        return self._fns[key]

    def eval(self, arg):
        try:
            traj, dur, frac, value_fn, _, x_samples = self._evaluate(arg[0])
        except SimulationError as err:
            # CasADi turns exceptions in callbacks into RuntimeErrors; keep ours for the caller
            self.last_error = err
            raise
        return [value_fn(traj.x_ends(), traj.x_peaks(), traj.event_times(), np.asarray(arg[0]).ravel(), x_samples)]

    def jacobian_at(self, theta):
        _, dur, frac, _, jac_fn, _ = self._evaluate(theta)
        return np.asarray(jac_fn(np.asarray(theta).ravel(), dur, frac))
