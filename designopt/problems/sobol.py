"""Global (Sobol') sensitivity indices by `simulate` over stated parameter ranges: Saltelli sampling
and estimators (SALib), the model runs in worker processes, and the linearized first-order index
the exact local gradient predicts (to compare the local and the global rankings)."""
from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.engine.executors import ProcessExecutor
from designopt.engine.hybrid import SimulationError
from designopt.errors import CommandFailed
from designopt.io import progress
from designopt.problems.terms import SIMULATED_METRIC
from designopt.simulation.parameters import with_value
from designopt.simulation.robot_run import simulate

_SOBOL_EXTRA = "pip install 'designopt[sobol]' (SALib)"


@dataclass
class SobolResult:
    """First-order and total indices of each output over the stated ranges."""
    names: list                  # parameters (key paths)
    bounds: np.ndarray           # (D, 2)
    outputs: list                # output names
    N: int                       # base sample size
    runs: int                    # model evaluations, N (D + 2)
    confidence_level: float
    resamples: int
    indices: dict                # output -> {S1, S1_conf, ST, ST_conf} (arrays over names)
    mean: dict                   # output -> sample mean
    std: dict                    # output -> sample standard deviation
    wall_time_s: float = 0.0
    failed: int = 0              # model runs that failed (NaN rows; the indices are then NaN)


def _salib():
    try:
        from SALib.analyze import sobol as analyze
        from SALib.sample import sobol as sample
    except ImportError:
        raise CommandFailed(f"Sobol' indices need SALib: {_SOBOL_EXTRA}", status=2) from None
    return sample, analyze


def sobol_indices(names: Sequence[str], bounds, evaluate: Callable[[np.ndarray], np.ndarray], outputs: Sequence[str],
                  *, samples: int, seed: int = 0, resamples: int = 1000, confidence_level: float = 0.95) -> SobolResult:
    """S1, ST (and their bootstrap half-widths) of each column of ``evaluate(X)`` (rows of X: points).

    Saltelli's sampling (SALib.sample.sobol, scrambled Sobol' sequence, no second order: N (D + 2)
    rows) and SALib.analyze.sobol (Saltelli 2010 first order, Jansen total order, bootstrap).
    """
    sample, analyze = _salib()
    problem = {"num_vars": len(names), "names": list(names), "bounds": np.asarray(bounds, float).tolist()}
    X = sample.sample(problem, samples, calc_second_order=False, seed=seed)
    t0 = time.perf_counter()
    Y = np.asarray(evaluate(X), dtype=float).reshape(X.shape[0], len(outputs))
    wall = time.perf_counter() - t0
    indices, mean, std = {}, {}, {}
    for j, out in enumerate(outputs):
        si = analyze.analyze(problem, Y[:, j], calc_second_order=False, num_resamples=resamples,
                             conf_level=confidence_level, seed=seed)
        indices[out] = {k: np.asarray(si[k], float) for k in ("S1", "S1_conf", "ST", "ST_conf")}
        mean[out], std[out] = float(Y[:, j].mean()), float(Y[:, j].std(ddof=1))
    failed = int(np.isnan(Y).any(axis=1).sum())
    return SobolResult(list(names), np.asarray(bounds, float), list(outputs), samples, X.shape[0], confidence_level,
                       resamples, indices, mean, std, wall, failed)


def simulated_metrics(cfg: Config, paths: Sequence[str], row, outputs: Sequence[str]) -> list[float]:
    """``simulate`` at the parameter values ``row`` (key paths ``paths``): the named summary metrics."""
    for p, v in zip(paths, row):
        cfg = with_value(cfg, p, float(v))
    m = simulate(cfg).metrics
    return [float(max(m[SIMULATED_METRIC[o]]) if isinstance(m[SIMULATED_METRIC[o]], list) else m[SIMULATED_METRIC[o]])
            for o in outputs]


def _simulate_rows(cfg: Config, paths, rows, outputs) -> np.ndarray:
    """A worker's share of the sample (spawned process: its own CasADi objects); a failed run is NaN."""
    out = np.full((len(rows), len(outputs)), np.nan)
    for i, row in enumerate(rows):
        interrupts.check()   # a signal that aborted the previous run ends the share, not just that run
        try:
            out[i] = simulated_metrics(cfg, paths, row, outputs)
        except (SimulationError, ValueError):
            pass
    return out


def model_evaluator(cfg: Config, paths: Sequence[str], outputs: Sequence[str], workers: Optional[int] = None,
                    say=lambda *_: None) -> Callable[[np.ndarray], np.ndarray]:
    """X (rows of parameter values) -> simulate's summary metrics, in ``workers`` spawned processes."""
    def evaluate(X):
        n_workers = min(workers or 1, len(X))
        Y = np.full((len(X), len(outputs)), np.nan)
        t0 = time.perf_counter()

        def report(done: int) -> None:
            say(progress.count_line("sensitivity: Sobol' model runs", done, len(X), time.perf_counter() - t0))
        if len(X) == 0:
            return Y
        if n_workers <= 1:   # in this process, a line about every 5 % of the sample
            for c in np.array_split(np.arange(len(X)), min(20, len(X))):
                Y[c] = _simulate_rows(cfg, paths, X[c], outputs)
                report(int(c[-1]) + 1)
            return Y
        chunks = [c for c in np.array_split(np.arange(len(X)), 4 * n_workers) if c.size]
        executor = ProcessExecutor(n_workers)
        try:
            futures = {executor.submit(_simulate_rows, cfg, list(paths), X[c], list(outputs)): c for c in chunks}
            pending, done = set(futures), 0
            while pending:
                for fut in executor.wait_first(pending):
                    pending.discard(fut)
                    Y[futures[fut]] = fut.result()
                    done += futures[fut].size
                    report(done)
        except KeyboardInterrupt as err:   # the workers stop too (a SIGTERM reached this process alone)
            executor.interrupt(getattr(err, "signum", signal.SIGINT))
            raise
        finally:
            executor.close()
        return Y
    return evaluate


def spearman(a, b) -> float:
    """Spearman's rank correlation (average ranks for ties); NaN if either is constant."""
    ra, rb = _ranks(np.asarray(a, float)), _ranks(np.asarray(b, float))
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def _ranks(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="mergesort")
    ranks = np.empty(v.size)
    ranks[order] = np.arange(v.size, dtype=float)
    for value in np.unique(v):
        tie = v == value
        ranks[tie] = ranks[tie].mean()
    return ranks


def linear_first_order(gradient, bounds) -> np.ndarray:
    """S_lin,i = (g_i sigma_i)^2 / sum_j (g_j sigma_j)^2, sigma of a uniform range = width / sqrt(12):
    the first-order indices of the model linearized at the design point."""
    bounds = np.asarray(bounds, float)
    v = (np.asarray(gradient, float) * (bounds[:, 1] - bounds[:, 0]) / math.sqrt(12)) ** 2
    return v / v.sum() if v.sum() > 0 else np.full(v.size, np.nan)
