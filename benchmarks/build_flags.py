"""gcc optimization levels for the compiled libraries: build time against run time, side by side.

Run: python benchmarks/build_flags.py [--levels -O0,-Og,-O1] [--repeats 3]

One design model (configs/paper_single_15deg.yaml, elastic mount, 0.25 s, the front spring and
the mount spring as design variables: the shape of the suite's design tests) is built once
interpreted and once per gcc level, each level into its own empty library cache, so every level
pays its build. Reported per row: the library's build (s: code generation and gcc), then medians over
--repeats new design points (1 % steps) of one value (a simulation) and one exact Jacobian, and
the largest difference of the values and Jacobians from the first compiled level's (bit-identical
is 0). No assertion is made on any time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from designopt.config import load_config  # noqa: E402
from designopt.engine import integrators  # noqa: E402
from designopt.problems.design import DesignModel  # noqa: E402
from designopt.schema import replace_path  # noqa: E402

PATHS = ["robot.suspension.front.stiffness_N_m", "robot.mount.stiffness_N_m"]
BUILDS: list = []   # seconds of each build_libraries call


def _timed(build):
    def call(*args, **kwargs):
        t = time.perf_counter()
        try:
            return build(*args, **kwargs)
        finally:
            BUILDS.append(time.perf_counter() - t)
    return call


integrators.build_libraries = _timed(integrators.build_libraries)


def measure(cfg, repeats: int):
    """(library build s, median value s, median Jacobian s, values and Jacobians at the last point)."""
    BUILDS.clear()
    dm = DesignModel.build(cfg, PATHS)
    F = dm.metric_function(1)
    F(dm.theta)   # the first evaluation builds the integrators (and the library, compiled)
    F.jacobian_at(dm.theta)
    build = sum(BUILDS)
    values, jacobians = [], []
    for k in range(1, repeats + 1):
        theta = dm.theta * (1 + 0.01 * k)
        t = time.perf_counter()
        v = np.asarray(F(theta)).ravel()
        values.append(time.perf_counter() - t)
        t = time.perf_counter()
        J = np.asarray(F.jacobian_at(theta))
        jacobians.append(time.perf_counter() - t)
    return build, statistics.median(values), statistics.median(jacobians), np.concatenate([v, J.ravel()])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", default="-O0,-Og,-O1")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0]
    cfg = replace_path(replace_path(cfg, "simulation.duration_s", 0.25), "robot.mount.mode", "elastic")
    os.environ["DESIGNOPT_COMPILE"] = "0"
    _, v, j, _ = measure(replace_path(cfg, "integration.compile", False), args.repeats)
    print(f"interpreted: value {v:.2f} s; exact Jacobian {j:.2f} s")
    first = None
    for level in args.levels.split(","):
        with tempfile.TemporaryDirectory(prefix="designopt-flags-") as cache:
            os.environ.update(DESIGNOPT_CACHE=cache, DESIGNOPT_OPT=level, DESIGNOPT_QUIET="1")
            build, v, j, out = measure(replace_path(cfg, "integration.compile", True), args.repeats)
        first = out if first is None else first
        print(f"gcc {level}: library build {build:.1f} s; value {v:.2f} s; exact Jacobian {j:.2f} s; "
              f"largest difference from {args.levels.split(',')[0]}: {np.max(np.abs(out - first)):.3g}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
