"""designopt's Pareto study: its 2-worker speed-up, and against NSGA-II on the same simulate.

Run: python benchmarks/pareto.py [--config CONFIG] [--points N] [--pop 12] [--gens 8] [--budget-ratio 10]
     [--skip-serial] [--skip-nsga] [--stop-when-decided]   (pymoo: pip install -e ".[bench]")

Issue 5's and issue 12's acceptance:

* with 2 workers the study runs >= 1.7x faster than with 1 (the same study, `--workers 1` and
  `--workers 2`, process executor, each in a fresh run directory; the fronts must be equal).
  The plan bounds the speed-up: the two anchors run in parallel, then the two chains, so N
  points take 1 + ceil((N - 2) / 2) point-times on 2 workers against N on one: 2.0 for N = 6,
  but only 1.67 for N = 5 (hence the default of 6 points);
* the front's hypervolume and wall time against a population-based multi-objective optimizer
  evaluating the same `simulate`: pymoo's NSGA-II (pip install -e ".[bench]"; the reference
  implementation of NSGA-II, Deb et al. 2002, kept by its authors), population ``--pop``, at
  most ``--gens`` generations or ``--budget-ratio`` times designopt's wall time, SBX crossover and
  polynomial mutation at pymoo's defaults, the design variables scaled to [0, 1] (log where the
  bounds span >= 10x, as the Latin hypercube of designopt.problems.optimize), every constraint
  `simulate` measures (designopt.problems.terms.simulated_violations) as its constraints, 2
  worker processes for the evaluations. Issue 12's aim: a hypervolume >= NSGA-II's at <= 1/10
  of its wall time (``verdict``: from the hypervolume of every feasible design NSGA-II has
  evaluated, after each generation), and the flagship's 11 points in <= 5 min.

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
import importlib.util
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
from designopt.problems.terms import SIMULATED_TERM, simulated_violations  # noqa: E402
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


def run_study(config: Path, out: Path, workers: int, points=None):
    t0 = time.perf_counter()
    extra = [] if points is None else ["--points", str(points)]
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "pareto", str(config), "--out", str(out), "--json",
                        "--workers", str(workers), *extra], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"the study failed ({r.returncode}): {r.stderr[-2000:]}")
    return json.loads(r.stdout), wall


def front_of(out: Path, objectives):
    with (out / "front.csv").open() as f:
        rows = list(csv.DictReader(f))
    return {int(r["point"]): [float(r[f"{o}_normalized"]) for o in objectives] for r in rows}


def evaluate(config: str, paths, theta, objectives, norm):
    """(normalized objectives, constraint violations) of one design by `simulate`: every constraint
    of the design problem that `simulate` measures (designopt.problems.terms.simulated_violations:
    the wheel-load margin, the droop stops, the mount's travel and return, the travel limits),
    each over a size of its kind (100 N, 1 mm), > 0 violated; a design that cannot be simulated
    is infeasible."""
    cfg = load_config(config)[0]
    for p, v in zip(paths, theta):
        cfg = replace_path(cfg, p, float(v))
    try:
        m = simulate(cfg).metrics
    except Exception:   # noqa: BLE001 - a design the model cannot run (e.g. it cannot stand)
        return [10.0] * len(objectives), [1.0] * N_CONSTRAINTS
    vals = []
    for o in objectives:
        v = m[SIMULATED_TERM[o]]
        vals.append((max(v) if isinstance(v, list) else v) / norm[o])
    viol = simulated_violations(m, cfg)
    g = [v / (100.0 if k.startswith("wheel_load") else 1e-3) for k, v in sorted(viol.items())]
    if len(g) > N_CONSTRAINTS:
        raise ValueError(f"{len(g)} constraints for {N_CONSTRAINTS} slots: raise N_CONSTRAINTS")
    return vals, g + [-1.0] * (N_CONSTRAINTS - len(g))


#: constraint slots NSGA-II sees (the violations of ``evaluate``, padded with met ones)
N_CONSTRAINTS = 8


class _Budget(Exception):
    """NSGA-II's wall-time budget is spent (raised before a generation's evaluations)."""


def nsga2(config: Path, summary: dict, pop: int, gens: int, seed: int, budget_s: float, stop_at=None):
    """pymoo's NSGA-II on ``evaluate`` (2 worker processes) for ``gens`` generations or until
    ``budget_s`` of wall time, whichever comes first. Returns (the archive's non-dominated
    feasible objectives (every design it evaluated, not only its last population), the wall time,
    the evaluations, the archive's history ((seconds, evaluations, hypervolume) after each
    generation's evaluations), its answer's history ((seconds, hypervolume, designs) of the
    population's feasible non-dominated designs after each generation)), both against the study's
    reference point. ``stop_at``: a hypervolume at which it stops as soon as both its answer and its
    archive have reached it (the aim is then decided: ``verdict``)."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.optimize import minimize
    cfg = load_config(config)[0]
    paths = [v.path for v in cfg.design.variables]
    lo = np.array([v.lower for v in cfg.design.variables])
    hi = np.array([v.upper for v in cfg.design.variables])
    log = (lo > 0) & (hi / np.where(lo > 0, lo, 1) >= 10)
    objectives, norm = summary["objectives"], summary["normalization"]
    ref = np.asarray(summary["reference_point"], dtype=float)
    pool = ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn"))
    feasible, history, count = [], [], [0]

    def to_theta(u):
        th = lo + u * (hi - lo)
        th[log] = np.exp(np.log(lo[log]) + u[log] * (np.log(hi[log]) - np.log(lo[log])))
        return th

    class Study(Problem):
        def __init__(self):
            super().__init__(n_var=len(paths), n_obj=len(objectives), n_ieq_constr=N_CONSTRAINTS, xl=0.0, xu=1.0)

        def _evaluate(self, U, out, *args, **kwargs):
            if time.perf_counter() - t0 > budget_s:
                raise _Budget
            if stop_at is not None and history and answer and min(history[-1][2], answer[-1][1]) >= stop_at:
                raise _Budget
            thetas = [to_theta(u) for u in U]
            n = len(thetas)
            res = list(pool.map(evaluate, [str(config)] * n, [paths] * n, thetas, [objectives] * n, [norm] * n))
            count[0] += n
            out["F"] = np.array([r[0] for r in res])
            out["G"] = np.array([r[1] for r in res])
            feasible.extend(r[0] for r in res if max(r[1]) <= 0)
            F = np.array(feasible) if feasible else np.zeros((0, len(objectives)))
            hv = hypervolume_2d(F[nondominated(F)], ref) if len(F) else 0.0
            history.append((time.perf_counter() - t0, count[0], hv))
            print(f"  NSGA-II: {history[-1][0]:.0f} s, {count[0]} simulations, {len(feasible)} feasible, "
                  f"archive hypervolume {hv:.4f}", flush=True)

    def population(algorithm):
        """After each generation: the hypervolume of NSGA-II's own answer (``algorithm.opt``: the
        feasible non-dominated designs of its population), beside the archive's."""
        opt = algorithm.opt
        F = opt.get("F")[opt.get("feasible").ravel()] if opt is not None and len(opt) else np.zeros((0, 2))
        answer.append((time.perf_counter() - t0, hypervolume_2d(F, ref) if len(F) else 0.0, len(F)))

    answer = []
    t0 = time.perf_counter()
    try:
        minimize(Study(), NSGA2(pop_size=pop), ("n_gen", gens), seed=seed, verbose=False, callback=population)
    except _Budget:
        pass
    wall = time.perf_counter() - t0
    pool.shutdown()
    F = np.array(feasible) if feasible else np.zeros((0, len(objectives)))
    return (F[nondominated(F)] if len(F) else F), wall, count[0], history, answer


def verdict(hv_designopt: float, wall_designopt: float, history, wall_nsga: float, ratio: float) -> str:
    """The aim, a hypervolume >= NSGA-II's at <= 1/ratio of its wall time, from NSGA-II's
    archive hypervolume over time: NOT met if NSGA-II reached designopt's before ratio x
    designopt's wall time; met if it had not when it stopped at or after that time;
    undetermined if it stopped earlier without reaching it."""
    reached = next((t for t, _, hv in history if hv >= hv_designopt), None)
    if reached is not None and reached < ratio * wall_designopt:
        return (f"NOT met: NSGA-II reached designopt's hypervolume after {reached:.0f} s, "
                f"{reached / wall_designopt:.2f}x designopt's wall time (aim: not before {ratio:g}x)")
    if wall_nsga >= ratio * wall_designopt:
        return (f"met: NSGA-II had not reached designopt's hypervolume after {wall_nsga:.0f} s, "
                f"{wall_nsga / wall_designopt:.2f}x designopt's wall time")
    return (f"undetermined: NSGA-II stopped after {wall_nsga:.0f} s ({wall_nsga / wall_designopt:.2f}x designopt's "
            f"wall time, short of {ratio:g}x) without reaching designopt's hypervolume")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=None, help="a pareto config (default: the small problem)")
    ap.add_argument("--points", type=int, default=None,
                    help="points of the study (default: the config's; 6 for the small problem)")
    ap.add_argument("--pop", type=int, default=12)
    ap.add_argument("--gens", type=int, default=8, help="NSGA-II's generations at most")
    ap.add_argument("--budget-ratio", type=float, default=10.0,
                    help="NSGA-II's wall time at most, in designopt's 2-worker wall times (the aim's ratio)")
    ap.add_argument("--max-nsga-s", type=float, default=None, help="NSGA-II's wall time at most, s (a cap on the ratio)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip-serial", action="store_true", help="no 1-worker run (no speed-up measured)")
    ap.add_argument("--skip-nsga", action="store_true")
    ap.add_argument("--stop-when-decided", action="store_true",
                    help="stop NSGA-II once its answer and its archive reach designopt's hypervolume")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="designopt-pareto-bench-"))
    config, points = args.config, args.points
    if config is None:
        config = tmp / "small.yaml"
        config.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml", points=points or 6))
        points = None
    s2, wall2 = run_study(config, tmp / "w2", 2, points)
    objectives = s2["objectives"]
    print(f"designopt pareto, {s2['n_points']} points ({s2['n_converged']} converged), 2 workers: {wall2:.0f} s "
          f"(aim <= 300 s for the flagship's 11 points); hypervolume {s2['hypervolume']:.4f} against "
          f"{s2['reference_point']}", flush=True)
    out = {"config": str(args.config or "small"), "points": s2["n_points"], "wall_2_workers_s": wall2,
           "hypervolume": s2["hypervolume"], "reference_point": s2["reference_point"]}
    if not args.skip_serial:
        s1, wall1 = run_study(config, tmp / "w1", 1, points)
        f1, f2 = front_of(tmp / "w1", objectives), front_of(tmp / "w2", objectives)
        same = sorted(f1) == sorted(f2) and all(np.allclose(f1[k], f2[k], rtol=1e-6) for k in f1)
        print(f"  1 worker {wall1:.0f} s: speed-up {wall1 / wall2:.2f} (aim >= 1.7); fronts equal: {same}")
        out.update(wall_1_worker_s=wall1, speedup=wall1 / wall2, fronts_equal=same)
    if not args.skip_nsga:
        try:
            if importlib.util.find_spec("pymoo") is None:
                raise ImportError("pymoo")
        except ImportError:
            print("NSGA-II: pymoo is not installed (pip install -e '.[bench]'); skipped")
        else:
            budget = min(args.budget_ratio * wall2, args.max_nsga_s or np.inf)
            F, wall_n, n_eval, history, answer = nsga2(config, s2, args.pop, args.gens, args.seed, budget,
                                                       s2["hypervolume"] if args.stop_when_decided else None)
            hv = hypervolume_2d(F, np.asarray(s2["reference_point"])) if len(F) else 0.0
            hv_answer = answer[-1][1] if answer else 0.0
            print(f"NSGA-II (pymoo, pop {args.pop}, at most {args.gens} generations or {budget:.0f} s, {n_eval} "
                  f"simulations on 2 workers): {wall_n:.0f} s; its answer (the last population's "
                  f"{answer[-1][2] if answer else 0} feasible non-dominated designs) hypervolume {hv_answer:.4f}; "
                  f"every design it evaluated ({len(F)} non-dominated feasible) {hv:.4f}")
            aim = verdict(s2["hypervolume"], wall2, [(t, None, h) for t, h, _ in answer], wall_n, args.budget_ratio)
            aim_archive = verdict(s2["hypervolume"], wall2, history, wall_n, args.budget_ratio)
            print(f"designopt / NSGA-II: hypervolume {s2['hypervolume'] / max(hv_answer, 1e-300):.3f} against its "
                  f"answer, {s2['hypervolume'] / max(hv, 1e-300):.3f} against every design it evaluated")
            print(f"aim (>= NSGA-II's at <= 1/{args.budget_ratio:g} of its wall time), against its answer: {aim}; "
                  f"against every design it evaluated: {aim_archive}")
            out.update(nsga_wall_s=wall_n, nsga_evaluations=n_eval, nsga_hypervolume=hv_answer,
                       nsga_archive_hypervolume=hv, nsga_pop=args.pop, nsga_gens=args.gens, nsga_answer=answer,
                       nsga_archive=history, aim=aim, aim_archive=aim_archive)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    RunDir(ROOT / "results" / "benchmarks").write_json(f"pareto-{stamp}.json", out)


if __name__ == "__main__":
    main()
