"""Is an optimum an optimum? Central differences and a Latin hypercube, both through `simulate`.

Run: python benchmarks/optimum_check.py RUN_DIR [--lhs 200] [--workers 2] [--fd-step 0.01] [--seed 7]

RUN_DIR is a `designopt optimize` run directory (config.yaml: the exact config; summary.json:
the final design, the objective's weights and normalization). Issue 4's acceptance:

* for every design variable not at a bound, the derivative of the objective by central finite
  differences of `simulate` is near zero relative to its scale (printed: d objective / d ln theta,
  i.e. the objective change per relative change of the variable); at a bound-active variable it
  points outward (the objective would fall beyond the bound);
* no point of an N-point Latin hypercube over the bounds (log-uniform where the bounds span 10x
  or more), evaluated by `simulate`, beats the optimum while satisfying the constraints;
* the optimized design beats the baseline.

The objective is recomputed from `simulate`'s metrics (designopt.problems.optimize
``simulated_objective``), not from the optimizer's own functions: an independent yardstick. The
finite-difference step is relative (default 1 % of the variable): smaller steps measure the
integrator's error control, not the objective (shared/reference/casadi.md). Natural-frequency
bounds are not re-checked here (`simulate` does not compute them). Results go to
results/benchmarks/optimum_check-<UTC stamp>.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from designopt.config import load_config  # noqa: E402
from designopt.io.rundir import RunDir  # noqa: E402
from designopt.problems.solve import latin_hypercube  # noqa: E402
from designopt.problems.terms import simulated_objective, simulated_violations
from designopt.schema import replace_path  # noqa: E402
from designopt.simulation.robot_run import simulate  # noqa: E402


def evaluate(config_path: str, paths, theta, weights, norm):
    """(objective, max violation) of one design by `simulate` (in a worker process)."""
    cfg = load_config(config_path)[0]
    for path, value in zip(paths, theta):
        cfg = replace_path(cfg, path, float(value))
    metrics = simulate(cfg).metrics
    violations = simulated_violations(metrics, cfg)
    return simulated_objective(metrics, weights, norm), max(violations.values())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--lhs", type=int, default=200, help="Latin hypercube points")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fd-step", type=float, default=0.01, help="relative central-difference step")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    summary = json.loads((args.run_dir / "summary.json").read_text())
    config_path = str(args.run_dir / "config.yaml")
    paths = list(summary["design"])
    final = np.array([summary["design"][p]["final"] for p in paths])
    initial = np.array([summary["design"][p]["initial"] for p in paths])
    lower = np.array([summary["design"][p]["lower"] for p in paths])
    upper = np.array([summary["design"][p]["upper"] for p in paths])
    weights, norm = summary["objective_weights"], summary["objective_normalization"]
    margin_load = load_config(config_path)[0].design.wheel_load_margin_N
    t0 = time.perf_counter()

    points = [final, initial]
    for j in range(len(paths)):
        for sign in (+1, -1):
            pt = final.copy()
            pt[j] *= 1 + sign * args.fd_step
            points.append(pt)
    lhs = latin_hypercube(lower, upper, args.lhs, seed=args.seed)
    points += list(lhs)
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(evaluate, [config_path] * len(points), [paths] * len(points), points,
                                [weights] * len(points), [norm] * len(points)))
    f_opt, v_opt = results[0]
    f_base = results[1][0]
    rows = []
    print(f"optimum ({args.run_dir}): objective by simulate {f_opt:.6g} (optimizer said {summary['objective_final']:.6g}); "
          f"baseline {f_base:.6g}; worst constraint violation {v_opt:.3g}")
    print(f"{'variable':45s} {'value':>12s} {'where':>8s} {'dJ/dln(theta)':>14s}  verdict")
    for j, p in enumerate(paths):
        fp, fm = results[2 + 2 * j][0], results[3 + 2 * j][0]
        slope = (fp - fm) / (2 * args.fd_step)  # d objective / d ln theta
        span = upper[j] - lower[j]
        where = "lower" if final[j] - lower[j] <= 1e-3 * span else "upper" if upper[j] - final[j] <= 1e-3 * span else "interior"
        if where == "interior":
            # near zero: against the objective's own size and the FD noise (the +/- difference's asymmetry)
            verdict = "stationary" if abs(slope) <= 1e-2 * abs(f_opt) else "NOT stationary"
        else:
            outward = slope < 0 if where == "upper" else slope > 0
            verdict = "points outward" if outward else "points INWARD"
        rows.append({"path": p, "value": float(final[j]), "where": where, "dJ_dln_theta": slope, "verdict": verdict,
                     "objective_plus": fp, "objective_minus": fm})
        print(f"{p:45s} {final[j]:12.6g} {where:>8s} {slope:14.4g}  {verdict}")
    lhs_results = results[2 + 2 * len(paths):]
    feasible = [(f, pt) for (f, v), pt in zip(lhs_results, lhs) if v <= 1e-4 * max(margin_load, 1.0) and np.isfinite(f)]
    better = [(f, pt) for f, pt in feasible if f < f_opt]
    best_lhs = min(feasible, key=lambda r: r[0]) if feasible else (float("nan"), None)
    print(f"Latin hypercube: {len(lhs)} points, {len(feasible)} feasible; best {best_lhs[0]:.6g}; "
          f"{len(better)} beat the optimum ({f_opt:.6g})")
    print(f"optimized design beats the baseline: {f_opt < f_base} ({f_base:.6g} -> {f_opt:.6g}); "
          f"wall {time.perf_counter() - t0:.0f} s with {args.workers} workers")
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = RunDir(ROOT / "results" / "benchmarks")
    out.write_json(f"optimum_check-{stamp}.json", {
        "run_dir": str(args.run_dir), "objective_optimum": f_opt, "objective_baseline": f_base,
        "optimizer_objective": summary["objective_final"], "fd_step": args.fd_step, "variables": rows,
        "lhs_points": len(lhs), "lhs_feasible": len(feasible), "lhs_best": best_lhs[0], "lhs_better": len(better),
        "lhs_better_points": [pt.tolist() for _, pt in better], "seed": args.seed})


if __name__ == "__main__":
    main()
