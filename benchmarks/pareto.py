"""designopt's Pareto study: its 2-worker speed-up, and against NSGA-II on the same simulate.

Run: python benchmarks/pareto.py [--config CONFIG] [--points N] [--pop 12] [--gens 8] [--skip-nsga]

Issue 5's acceptance:

* with 2 workers the study runs >= 1.7x faster than with 1 (the same study, `--workers 1` and
  `--workers 2`, process executor, each in a fresh run directory; the fronts must be equal).
  The plan bounds the speed-up: the two anchors run in parallel, then the two chains, so N
  points take 1 + ceil((N - 2) / 2) point-times on 2 workers against N on one: 2.0 for N = 6,
  but only 1.67 for N = 5 (hence the default of 6 points);
* the front's hypervolume and wall time against a population-based multi-objective optimizer
  evaluating the same `simulate`: pymoo's NSGA-II (pip install pymoo; the reference
  implementation of NSGA-II, Deb et al. 2002, kept by its authors), population ``--pop``,
  ``--gens`` generations, SBX crossover and polynomial mutation at pymoo's defaults, the design
  variables scaled to [0, 1] (log where the bounds span >= 10x, as the Latin hypercube of
  designopt.problems.optimize), the wheel-load margin as a constraint, 2 worker processes for
  the evaluations. Aim: a larger hypervolume at less than 1/20 of its wall time.

Both hypervolumes are computed by designopt.problems.pareto_front.hypervolume_2d in the objectives
normalized by the baseline design's values, against the study's reference point (1.1 x the
anchors' worst): one yardstick. NSGA-II's objectives come from `simulate` (peak |pitch|, peak
|x| etc. as designopt.problems.optimize.SIMULATED_TERM maps them). Default config: the small
problem of tests/test_pareto.py (one shot, 0.07 s, the mount damper; pitch against the muzzle
error). No assertion is made on any time; results go to results/benchmarks/pareto-<stamp>.json.
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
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
from designopt.problems.pareto_front import hypervolume_2d, nondominated  # noqa: E402
from designopt.problems.terms import SIMULATED_TERM  # noqa: E402
from designopt.schema import replace_path  # noqa: E402
from designopt.simulation.robot_run import simulate  # noqa: E402

SMALL = """extends: {base}
robot:
  mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}
simulation: {{duration_s: 0.07}}
design:
  variables:
    - {{path: robot.mount.damping_N_s_m, lower: 300.0, upper: 3000.0}}
  max_iter: 25
  tol: 1.0e-3
pareto:
  objectives: [pitch, muzzle]
  points: {points}
  chains: 2
"""


def run_study(config: Path, out: Path, workers: int):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "pareto", str(config), "--out", str(out), "--json",
                        "--workers", str(workers)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"the study failed ({r.returncode}): {r.stderr[-2000:]}")
    return json.loads(r.stdout), wall


def front_of(out: Path, objectives):
    with (out / "front.csv").open() as f:
        rows = list(csv.DictReader(f))
    return {int(r["point"]): [float(r[f"{o}_normalized"]) for o in objectives] for r in rows}


def evaluate(config: str, paths, theta, objectives, norm, margin):
    """(normalized objectives, wheel-load constraint violation) of one design by `simulate`."""
    cfg = load_config(config)[0]
    for p, v in zip(paths, theta):
        cfg = replace_path(cfg, p, float(v))
    m = simulate(cfg).metrics
    vals = []
    for o in objectives:
        v = m[SIMULATED_TERM[o]]
        vals.append((max(v) if isinstance(v, list) else v) / norm[o])
    return vals, margin - m["wheel_load_min_N"]


def nsga2(config: Path, summary: dict, pop: int, gens: int, seed: int):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.optimize import minimize
    cfg = load_config(config)[0]
    paths = [v.path for v in cfg.design.variables]
    lo = np.array([v.lower for v in cfg.design.variables])
    hi = np.array([v.upper for v in cfg.design.variables])
    log = (lo > 0) & (hi / np.where(lo > 0, lo, 1) >= 10)
    objectives, norm = summary["objectives"], summary["normalization"]
    margin = cfg.design.wheel_load_margin_N
    pool = ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn"))
    evaluations = []

    def to_theta(u):
        th = lo + u * (hi - lo)
        th[log] = np.exp(np.log(lo[log]) + u[log] * (np.log(hi[log]) - np.log(lo[log])))
        return th

    class Study(Problem):
        def __init__(self):
            super().__init__(n_var=len(paths), n_obj=len(objectives), n_ieq_constr=1, xl=0.0, xu=1.0)

        def _evaluate(self, U, out, *args, **kwargs):
            thetas = [to_theta(u) for u in U]
            res = list(pool.map(evaluate, [str(config)] * len(thetas), [paths] * len(thetas), thetas,
                                [objectives] * len(thetas), [norm] * len(thetas), [margin] * len(thetas)))
            evaluations.extend(res)
            out["F"] = np.array([r[0] for r in res])
            out["G"] = np.array([[r[1]] for r in res])

    t0 = time.perf_counter()
    result = minimize(Study(), NSGA2(pop_size=pop), ("n_gen", gens), seed=seed, verbose=False)
    wall = time.perf_counter() - t0
    pool.shutdown()
    F = np.atleast_2d(result.F) if result.F is not None else np.zeros((0, len(objectives)))
    return F, wall, len(evaluations)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=None, help="a pareto config (default: the small problem)")
    ap.add_argument("--points", type=int, default=6, help="points of the study (even: two chains of equal length)")
    ap.add_argument("--pop", type=int, default=12)
    ap.add_argument("--gens", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip-nsga", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="designopt-pareto-bench-"))
    config = args.config
    if config is None:
        config = tmp / "small.yaml"
        config.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml", points=args.points))
    s1, wall1 = run_study(config, tmp / "w1", 1)
    s2, wall2 = run_study(config, tmp / "w2", 2)
    objectives = s1["objectives"]
    f1, f2 = front_of(tmp / "w1", objectives), front_of(tmp / "w2", objectives)
    same = sorted(f1) == sorted(f2) and all(np.allclose(f1[k], f2[k], rtol=1e-6) for k in f1)
    print(f"designopt pareto, {s1['n_points']} points: 1 worker {wall1:.0f} s, 2 workers {wall2:.0f} s, "
          f"speed-up {wall1 / wall2:.2f} (aim >= 1.7); fronts equal: {same}; hypervolume {s2['hypervolume']:.4f} "
          f"against {s2['reference_point']}")
    out = {"points": s1["n_points"], "wall_1_worker_s": wall1, "wall_2_workers_s": wall2, "speedup": wall1 / wall2,
           "fronts_equal": same, "hypervolume": s2["hypervolume"], "reference_point": s2["reference_point"]}
    if not args.skip_nsga:
        try:
            F, wall_n, n_eval = nsga2(config, s2, args.pop, args.gens, args.seed)
        except ImportError:
            print("NSGA-II: pymoo is not installed (pip install pymoo); skipped")
        else:
            F = F[nondominated(F)] if len(F) else F
            hv = hypervolume_2d(F, np.asarray(s2["reference_point"])) if len(F) else 0.0
            print(f"NSGA-II (pymoo, pop {args.pop}, {args.gens} generations, {n_eval} simulations, 2 workers): "
                  f"{wall_n:.0f} s, {len(F)} non-dominated, hypervolume {hv:.4f}")
            print(f"designopt / NSGA-II: hypervolume {s2['hypervolume'] / max(hv, 1e-300):.3f} (aim > 1), wall time "
                  f"{wall2 / wall_n:.3f} (aim < 0.05)")
            out.update(nsga_wall_s=wall_n, nsga_evaluations=n_eval, nsga_hypervolume=hv, nsga_pop=args.pop,
                       nsga_gens=args.gens)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    RunDir(ROOT / "results" / "benchmarks").write_json(f"pareto-{stamp}.json", out)


if __name__ == "__main__":
    main()
