"""Solve a config's design problem: its transcription (shooting, or collocation), its starts (the
configured one and a Latin hypercube, in worker processes), the best start as a DesignResult."""
from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path
from typing import Optional

import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.engine.executors import ProcessExecutor
from designopt.io.progress import WorkerProgress
from designopt.problems.collocation import solve_collocation
from designopt.problems.design_config import without_scenarios
from designopt.problems.design_result import DesignResult, report_configs
from designopt.problems.optimize import DesignProblem
from designopt.problems.results import StartResult
from designopt.problems.robust import RobustDesignProblem
from designopt.problems.terms import simulated_objective


def latin_hypercube(lower, upper, n: int, seed: int = 0) -> np.ndarray:
    """n points (rows) of a Latin hypercube over [lower, upper]: one point in each of n equal
    strata per variable, strata paired at random; log-uniform where upper / lower >= 10 (> 0)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    rng = np.random.default_rng(seed)
    u = (np.stack([rng.permutation(n) for _ in lower], axis=1) + rng.random((n, lower.size))) / n
    log = (lower > 0) & (upper / np.where(lower > 0, lower, 1) >= 10)
    out = lower + u * (upper - lower)
    out[:, log] = np.exp(np.log(lower[log]) + u[:, log] * (np.log(upper[log]) - np.log(lower[log])))
    return out


#: starts whose objective is within this of the best "reached the best value"
_SAME_OPTIMUM = 1e-3


def design_problem(cfg: Config, norm: Optional[dict] = None) -> DesignProblem:
    """The design problem of a config: robust over design.scenarios when it lists any
    (designopt.problems.robust), else the nominal one."""
    if cfg.design is not None and cfg.design.scenarios:
        return RobustDesignProblem(cfg, norm)
    return DesignProblem(cfg, norm)


def _solve_in_worker(cfg: Config, norm: dict, theta_start, log_file, report: Optional[WorkerProgress] = None,
                     k: int = 0, n: int = 1) -> StartResult:
    """A worker process's start k of n: its own model (CasADi objects do not cross processes) with
    the parent's normalization (``norm``: the problem's ``worker_norm``, so that no baseline or
    reference is simulated again here), its progress sinks built here from ``report``."""
    interrupts.check()   # a start queued to a worker the interrupt already reached is not begun
    try:
        return design_problem(cfg, norm).solve(theta_start, echo=False, log_file=log_file,
                                               progress=report.sinks(k, n) if report else ())
    except Exception as err:  # a start that fails is reported, the others go on
        return StartResult(start=np.asarray(theta_start, float), theta=np.asarray(theta_start, float),
                           objective=float("nan"), status="Error", success=False, iterations=0, wall_time_s=0.0,
                           feasible=False, error=f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")


class Companion:
    """A second design problem solved beside a design's own: a robust design's nominal problem
    (the config's own case, for comparison). Its starts queue in the same worker pool behind the
    design's, so that a worker freed by a finished start begins one of them: on the flagship a
    core idled 46 s after the first robust start ended, and the nominal problem's two starts then
    took 93 s more (measured, 2026-12-24). Its problem is built in this process while the workers
    build theirs; ``starts`` and ``wall_time_s`` are set when they ran beside the design's, else
    they stay None and the companion is solved after it (``solve``)."""

    def __init__(self, cfg: Config, log_dir: Optional[Path], label: str, what: str):
        self.cfg, self.log_dir, self.label, self.what = cfg, log_dir, label, what
        self.starts: Optional[list] = None
        self.wall_time_s: Optional[float] = None     # from its starts' queueing to the last one's end
        self.design_done_at: Optional[float] = None  # time.perf_counter() when the design's own starts had ended
        self._problem = None

    @property
    def problem(self):
        if self._problem is None:
            self._problem = design_problem(self.cfg)
        return self._problem

    def log(self, k: int) -> Optional[Path]:
        if self.log_dir is None:
            return None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return _start_log(self.log_dir, k)

    def meanwhile(self, problem, starts: list, say) -> None:
        """While the companion's last starts run (a core idle), what the report of ``problem``'s
        best start will simulate without the companion's optimum (``report_configs``), and the
        best design's metrics, each kept for the report (``problem.simulations``, the metric
        function's cache). A failure is left for the report to meet and say."""
        best = _best_start(starts)
        say(f"designopt optimize: re-simulating the start and the optimum for the report while the "
            f"{self.label.rstrip(', ')}'s starts run")
        try:
            problem.evaluate(best.theta)
            for case in report_configs(problem.cfg, problem.paths, problem.theta0, best.theta):
                problem.simulations(case)
        except Exception as err:   # noqa: BLE001 - the report simulates it again and reports the failure there
            interrupt = interrupts.as_interrupt(err)   # unless a signal aborted it: the run stops
            if interrupt is not None:
                raise interrupt from None

    def solve(self, say) -> "DesignResult":
        """The companion's DesignResult: of the starts that ran beside the design's, else solved now."""
        if self.starts is None:
            return optimize(self.cfg, log_file=self.log(0), echo=False, say=say)
        return _design_result(self.problem, self.starts, None, self.wall_time_s)


def _start_log(log_dir: Path, k: int) -> Path:
    """IPOPT's log of start k (0: the configured start) in ``log_dir``."""
    return log_dir / ("ipopt.log" if k == 0 else f"ipopt_start_{k:02d}.log")


def _start_points(problem) -> np.ndarray:
    """The configured start, then a Latin hypercube of ``design.multistart.starts - 1`` more."""
    ms = problem.cfg.design.multistart
    if ms.starts <= 1:
        return problem.theta0[None, :]
    return np.vstack([problem.theta0[None, :], latin_hypercube(problem.lower, problem.upper, ms.starts - 1, ms.seed)])


def _start_line(label: str, k: int, n: int, result: StartResult) -> str:
    return (f"{label}start {k + 1}/{n}: {result.status}, objective {result.objective:.5g}"
            + (f" ({result.error})" if result.error else ""))


def _run_starts(problem: DesignProblem, points: np.ndarray, *, echo, log_dir, say, progress=(),
                worker_progress: Optional[WorkerProgress] = None,
                companion: Optional[Companion] = None) -> list[StartResult]:
    """The multi-start runs: in this process (the first's IPOPT log on the terminal if ``echo``, its
    iterations to the ``progress`` sinks) or in worker processes (each reporting as
    ``worker_progress`` says), with a ``companion``'s starts queued behind them there. When the
    design's starts have ended and the companion's still run, this process makes the report's runs
    meanwhile (``Companion.meanwhile``).

    Long: the worker path waits on both problems' futures and, interrupted, stops them all.
    """
    ms = problem.cfg.design.multistart
    workers = ms.workers or os.cpu_count() or 1
    log = (lambda k: None) if log_dir is None else (lambda k: _start_log(log_dir, k))
    results: list = [None] * len(points)
    own_say = say if len(points) > 1 else (lambda *_: None)   # a single start's line is the run's own
    if len(points) == 1 or workers == 1:
        try:
            for k, pt in enumerate(points):
                results[k] = problem.solve(pt, echo=echo and k == 0, log_file=log(k),
                                           progress=progress if k == 0 else ())
                own_say(_start_line("", k, len(points), results[k]))
        except KeyboardInterrupt as err:
            raise _interrupted_starts(err, None, {}, results, points) from None
        return results
    n_companion = 0 if companion is None else companion.cfg.design.multistart.starts
    executor = ProcessExecutor(min(workers, len(points) + n_companion))
    futures: dict = {}
    t0 = time.perf_counter()
    try:
        futures = {executor.submit(_solve_in_worker, problem.cfg, problem.worker_norm, pt, log(k), worker_progress, k,
                                   len(points)): k
                   for k, pt in enumerate(points)}
        queued: dict = {}
        if companion is not None:
            say(f"designopt optimize: {companion.what}: its {n_companion} start(s) queued behind these in the same "
                f"{executor.workers} worker processes")
            other = companion.problem
            c_points = _start_points(other)
            companion.starts = [None] * len(c_points)
            # the last first: the configured start, a working design, converged faster than the
            # Latin-hypercube point in both of the flagship's problems (robust 233 s against 280 s,
            # nominal 65 s against 104 s), so the longest of the companion's starts goes to the
            # first worker freed, and the shortest fills the gap the design's last start leaves
            queued = {executor.submit(_solve_in_worker, other.cfg, other.worker_norm, c_points[k], companion.log(k),
                                      None, k, len(c_points)): k
                      for k in reversed(range(len(c_points)))}
        pending = set(futures) | set(queued)
        while pending:
            for fut in executor.wait_first(pending):
                pending.discard(fut)
                if fut in futures:
                    k = futures[fut]
                    results[k] = fut.result()
                    own_say(_start_line("", k, len(points), results[k]))
                    if companion is not None and all(r is not None for r in results):
                        companion.design_done_at = time.perf_counter()
                        if any(not f.done() for f in pending):
                            companion.meanwhile(problem, results, say)
                else:
                    k = queued[fut]
                    companion.starts[k] = fut.result()
                    say(_start_line(companion.label, k, len(companion.starts), companion.starts[k]))
                    if all(r is not None for r in companion.starts):
                        companion.wall_time_s = time.perf_counter() - t0
    except (Exception, KeyboardInterrupt) as err:
        interrupt = interrupts.as_interrupt(err)
        if interrupt is None:
            raise
        raise _interrupted_starts(interrupt, executor, futures, results, points) from None
    finally:
        executor.close()
    return results


#: seconds an interrupted multi-start waits for its workers' last iterates
_WORKERS_STOP_S = 10.0


def _interrupted_starts(err, executor, futures: dict, results: list, points: np.ndarray) -> interrupts.RunInterrupted:
    """An interrupted multi-start (``err``: this process's interrupt, or a start's): the workers
    stop too (each solve hands back its last iterate), and the best point known, a finished
    start's or a stopped one's (lowest objective), is the last iterate; the configured start if
    none is known."""
    if not isinstance(err, interrupts.Interrupted):   # a KeyboardInterrupt without our handlers
        err = interrupts.Interrupted(signal.SIGINT)
    if futures:
        executor.interrupt(err.signum, grace_s=_WORKERS_STOP_S)
    known = [(r.objective, r.theta, r.iterations) for r in results if r is not None and r.feasible]
    stopped_starts = [err] + [fut.exception(timeout=0) for fut in futures if fut.done() and not fut.cancelled()]
    for stopped in stopped_starts:
        if isinstance(stopped, interrupts.RunInterrupted) and stopped.iterations > 0:
            known.append((stopped.objective, stopped.last_iterate, stopped.iterations))
    known = [k for k in known if np.isfinite(k[0])]
    objective, theta, iterations = min(known, key=lambda k: k[0]) if known else (math.nan, points[0], 0)
    return interrupts.RunInterrupted(err.signum, theta, iterations, objective)


class Shooting:
    """The shooting transcription: IPOPT on the problem's own NLP (``problem.nlp``, the transient
    integrated inside every evaluation), from the configured start and a Latin hypercube of
    ``design.multistart.starts - 1`` more, solved in worker processes."""

    def solve(self, problem, *, echo, log_file, say, progress, notice, worker_progress,
              companion: Optional[Companion] = None) -> tuple[list, None]:
        """(every start's StartResult, no transcription report); a ``companion``'s starts queued
        behind them in the worker pool when there is one."""
        points = _start_points(problem)
        return _run_starts(problem, points, echo=echo, log_dir=None if log_file is None else log_file.parent,
                           say=say, progress=progress, worker_progress=worker_progress, companion=companion), None


class Collocation:
    """The direct-collocation transcription (designopt.problems.collocation): the reduced robot's
    states as NLP variables on the full model's mesh, refreshed from the full model pass by pass;
    one start."""

    def solve(self, problem, *, echo, log_file, say, progress, notice, worker_progress,
              companion: Optional[Companion] = None) -> tuple[list, dict]:
        """([the StartResult], the passes, the NLP's size and the reduction's error); no companion
        (robust design is shooting only)."""
        col = solve_collocation(problem.cfg, problem.paths, theta0=problem.theta0, scale=problem.scale,
                                lower=problem.lower, upper=problem.upper, norm=problem.norm, weights=problem.weights,
                                echo=echo, log_file=log_file, notice=notice)
        final = problem.evaluate(col.theta)
        start = StartResult(start=problem.theta0, theta=col.theta, objective=problem.objective(final),
                            status=col.status, success=col.success, iterations=col.iterations,
                            wall_time_s=col.wall_time_s, feasible=problem.feasible(final))
        return [start], {"passes": col.passes, "n_variables": col.n_variables,
                         "reduction_error": col.reduction_error, "history": col.history}


#: design.transcription -> how the design problem becomes an NLP and is solved
TRANSCRIPTIONS = {"shooting": Shooting(), "collocation": Collocation()}


def optimize(cfg: Config, *, log_file=None, echo=True, say=print, progress=(), notice=None,
             worker_progress: Optional[WorkerProgress] = None) -> DesignResult:
    """Solve the design problem of ``cfg`` (its transcription, its starts); the best start wins:
    lowest objective among converged feasible starts, else among feasible ones, else all.
    ``progress``: sinks of the first start's iterations when it runs in this process (shooting;
    designopt.io.progress); ``worker_progress``: the same for starts in worker processes;
    ``notice``: where the collocation's pass lines go (default: stdout if ``echo``)."""
    problem = design_problem(cfg)
    t0 = time.perf_counter()
    companion = None
    if cfg.design.scenarios:
        companion = Companion(without_scenarios(cfg), None if log_file is None else Path(log_file).parent / "nominal",
                              "nominal problem, ", "the nominal problem (the config's own case, for comparison)")
    starts, collocation_report = TRANSCRIPTIONS[cfg.design.transcription].solve(
        problem, echo=echo, log_file=log_file, say=say, progress=progress, notice=notice,
        worker_progress=worker_progress, companion=companion)
    # the design's own time: to its last start's end, not its companion's beside it
    wall = (companion.design_done_at if companion is not None and companion.design_done_at is not None
            else time.perf_counter()) - t0
    best = _best_start(starts)
    nominal = None if companion is None else _nominal_optimum(companion, best, say)
    return _design_result(problem, starts, collocation_report, wall, nominal)


def _best_start(starts: list) -> StartResult:
    """Lowest objective among converged feasible starts, else among feasible ones, else all."""
    ranked = ([r for r in starts if r.success and r.feasible] or [r for r in starts if r.feasible]
              or [r for r in starts if np.isfinite(r.objective)] or starts)
    return min(ranked, key=lambda r: r.objective if np.isfinite(r.objective) else np.inf)


def _design_result(problem, starts: list, collocation_report: Optional[dict], wall: float,
                   nominal: Optional[DesignResult] = None) -> DesignResult:
    """The DesignResult of ``problem``'s ``starts`` (the best one's design, re-evaluated)."""
    design, cfg = problem.cfg.design, problem.cfg
    best = _best_start(starts)
    final = problem.evaluate(best.theta)
    tol = _SAME_OPTIMUM * max(abs(best.objective), 1e-12)
    n_best = sum(1 for r in starts if r.feasible and np.isfinite(r.objective) and abs(r.objective - best.objective) <= tol)
    # a start that stopped early (an iteration or time limit) below the converged best: a better
    # design without IPOPT's certificate; the command saves it and says so
    lower = [k for k, r in enumerate(starts) if r.feasible and not r.success and r.objective < best.objective - tol]
    return DesignResult(
        paths=problem.paths, lower=problem.lower, upper=problem.upper, initial=problem.theta0, final=best.theta,
        objective_initial=problem.objective(problem.baseline), objective_final=problem.objective(final),
        metrics_initial=problem.baseline, metrics_final=final, status=best.status,
        success=best.success and best.feasible, iterations=best.iterations, wall_time_s=wall,
        transcription=design.transcription, active_bounds=problem.active_bounds(best.theta),
        active_constraints=problem.active_constraints(final), starts=[r.to_dict() for r in starts], n_best=n_best,
        lower_unconverged=lower,
        normalization={t: problem.norm[t] for t in problem.weights}, weights=dict(problem.weights),
        collocation=collocation_report,
        violated={k: v for k, v in problem.violations(final).items() if v > 0 and not problem.feasible(final)},
        reference=None if problem.reference is None else {
            "name": design.reference.name, "set": dict(design.reference.set), "metrics": problem.reference,
            "objective": simulated_objective(problem.reference, problem.weights, problem.norm)},
        scenario_normalization=({name: {t: p.norm[t] for t in problem.weights} for name, p in problem.scenarios.items()}
                                if design.scenarios else None),
        history=best.history, best_start=next(k for k, r in enumerate(starts) if r is best), cfg=cfg, nominal=nominal,
        simulations=problem.simulations)


def _nominal_optimum(companion: Companion, robust: StartResult, say) -> DesignResult:
    """A robust design's comparison: the nominal problem (the config's own case, no scenarios),
    of the starts that ran beside the robust ones, else solved now (its IPOPT logs in nominal/
    beside the robust one's). Interrupted, the run's last iterate is the robust optimum, which
    was found."""
    try:
        if companion.starts is None:
            say("designopt optimize: solving the nominal problem (the config's own case) for comparison")
        return companion.solve(say)
    except (Exception, KeyboardInterrupt) as err:
        interrupt = interrupts.as_interrupt(err)
        if interrupt is None:
            raise
        raise interrupts.RunInterrupted(interrupt.signum, robust.theta, robust.iterations, robust.objective) from None
