"""Cost of one exact design gradient on the flagship design problem, in simulations.

Run: python benchmarks/design_gradient.py [--rounds 1] [--duration 0.1] [--repeats 3] [--set PATH=VALUE ...]

The flagship's design model (configs/burst3_optimize.yaml: 4 design variables, the peak grid at
0.5 ms) at a reduced scale by default (1 round, 0.1 s: "1/3 scale"); --rounds 3 --duration 0.3
is the flagship itself. Measured, each a median over --repeats new design points (1 % steps, so
that every evaluation runs the numeric pass again): the value (one numeric pass: the hybrid
simulation, the located peaks, the grid states) and the exact Jacobian (forward sensitivities
through the graph), and their ratio, the gradient's cost in simulations. The first evaluation
(graph and integrator construction) is reported apart. --compare measures, in the same run, the
graph with one restarted piece per grid time (what runs of equal grid intervals replaced);
--compare-peak-chains the graph with each sampled segment's peaks chained from its start (what
reaching them from the grid replaced). No assertion is made on any time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from designopt.config import load_config  # noqa: E402
from designopt.problems.design import DesignModel  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "burst3_optimize.yaml"))
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compiled", action="store_true",
                    help="keep the config's integration.compile (default: interpreted, so that the measurement "
                         "includes no C build and compares with an interpreted reference)")
    ap.add_argument("--compare", action="store_true",
                    help="also measure, in the same run, the graph with one piece per grid time (the path before "
                         "runs of equal grid intervals were integrated by one call each)")
    ap.add_argument("--compare-peak-chains", action="store_true",
                    help="also measure, in the same run, the graph with the peaks of a sampled segment chained from "
                         "its start (the path before they were reached from the grid states)")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                    help="a config override, as designopt's --set (repeatable), e.g. integration.rtol=1e-6")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    overrides = [f"firing.rounds={args.rounds}", f"simulation.duration_s={args.duration}"] + args.set
    cfg, _ = load_config(args.config, overrides + ([] if args.compiled else ["integration.compile=false"]))
    paths = [v.path for v in cfg.design.variables]
    variants = {"runs": (True, True)}   # label -> (grid runs, peaks from the grid)
    if args.compare:
        variants["one piece per grid time"] = (False, True)
    if args.compare_peak_chains:
        variants["peaks chained from the segment's start"] = (True, False)
    rows = {label: measure(cfg, paths, args, *how, label) for label, how in variants.items()}
    for label, (v, j) in rows.items():
        print(f"{label}: value (one simulation) median {v:.2f} s; exact Jacobian median {j:.2f} s = {j / v:.2f} "
              f"simulations (gradient with its value: {(v + j) / v:.2f})")
    for label in list(rows)[1:]:
        print(f"Jacobian ratio, {label} / runs: {rows[label][1] / rows['runs'][1]:.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


def measure(cfg, paths, args, runs: bool, peaks_from_grid: bool, label: str):
    """(median value time, median Jacobian time) in s over --repeats new design points."""
    t = time.perf_counter()
    dm = DesignModel.build(cfg, paths)
    dm.model.system.grid_runs = runs
    dm.model.system.peaks_from_samples = peaks_from_grid
    grid = DesignModel.peak_grid(args.duration, cfg.design.peak_grid_s)
    F = dm.metric_function(args.rounds, grid)
    build = time.perf_counter() - t
    t = time.perf_counter()
    F(dm.theta)
    F.jacobian_at(dm.theta)
    first = time.perf_counter() - t
    values, jacobians = [], []
    for k in range(1, args.repeats + 1):
        theta = dm.theta * (1 + 0.01 * k)
        t = time.perf_counter()
        F(theta)
        values.append(time.perf_counter() - t)
        t = time.perf_counter()
        J = F.jacobian_at(theta)
        jacobians.append(time.perf_counter() - t)
    print(f"{label}: design model: {len(paths)} variables, {args.rounds} "
          f"round(s), {args.duration} s, {len(grid)} grid times, {F.n_out} outputs; compile {cfg.integration.compile}; "
          f"build {build:.1f} s; first value + Jacobian (graph construction) {first:.1f} s; "
          f"Jacobian finite: {bool(np.all(np.isfinite(J)))}")
    return statistics.median(values), statistics.median(jacobians)

if __name__ == "__main__":
    main()
