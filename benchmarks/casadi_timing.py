"""What CasADi's own timing of its integrators' calls costs a compiled simulation and design gradient.

Run: python benchmarks/casadi_timing.py [--cycles 3] [--repeats 5] [--skip-gradient]

CasADi 3.8 times every call an integrator makes to its DAE functions (OracleFunction::calc_function
holds a ScopedTiming: FStats::tic/toc read std::clock() and the wall clock), whatever the
``record_time`` option says (casadi/casadi#2703, "record_time not observed in oracle", open).
std::clock() reads CLOCK_PROCESS_CPUTIME_ID, a system call on Linux (no vDSO path), so each right-hand
side and Jacobian that CVODES asks for pays two of them.

This script measures that cost side by side in one run. Each measurement runs in a child process
with a small C shim preloaded (LD_PRELOAD) that counts the calls of clock(): in the arm "real" the
shim forwards each call to the C library's clock() (the shipped behaviour, plus a counter), in the
arm "cheap" it answers from the vDSO's monotonic clock instead (no system call); a third arm, "none",
runs without the shim (the counter itself should cost nothing measurable). The three arms alternate,
--cycles times. Measured in each child, medians over --repeats: (1) the compiled paper burst
(configs/paper_burst3_15deg.yaml) simulated in process, as benchmarks/simulate.py times it; (2) the
value and the exact Jacobian of the rigid flagship's design model (configs/burst3_optimize_rigid.yaml,
3 rounds, 0.3 s, compiled), as benchmarks/design_gradient.py times them.

The shim is a measurement instrument only: designopt does not ship or preload it. It needs gcc (or
$DESIGNOPT_CC) and Linux. No assertion is made on any time.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent

SHIM = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
static long calls = 0;
long bench_clock_calls(void) { return calls; }
clock_t clock(void) {
    static clock_t (*real)(void) = 0;
    static int cheap = -1;
    calls++;
    if (cheap < 0) {
        const char *mode = getenv("BENCH_CLOCK");
        cheap = mode != 0 && strcmp(mode, "cheap") == 0;
        real = (clock_t (*)(void)) dlsym(RTLD_NEXT, "clock");
    }
    if (cheap) {   /* microseconds of the monotonic clock: a vDSO read, no system call */
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (clock_t) (ts.tv_sec * 1000000L + ts.tv_nsec / 1000);
    }
    return real();
}
"""


def build_shim(directory: Path) -> Path:
    src, lib = directory / "clock_shim.c", directory / "clock_shim.so"
    src.write_text(SHIM)
    cc = os.environ.get("DESIGNOPT_CC", "gcc")
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(src), "-ldl"], check=True)
    return lib


def clock_calls() -> int:
    """The shim's count so far (-1 without the shim)."""
    import ctypes
    try:
        return int(ctypes.CDLL(None).bench_clock_calls())
    except AttributeError:
        return -1


def child_simulate(repeats: int) -> dict:
    sys.path.insert(0, str(HERE))
    import numpy_model as NM
    import simulate as S

    from designopt.config import load_config
    cfg, _ = load_config(str(ROOT / "configs" / "paper_burst3_15deg.yaml"), NM.TRANSCRIBED)
    model = S.build_designopt(cfg, compile=True)
    rounds = cfg.firing.rounds
    S.designopt_simulate(model, rounds)   # the integrators built, the library loaded
    c0 = clock_calls()
    S.designopt_simulate(model, rounds)
    calls = clock_calls() - c0 if c0 >= 0 else -1
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        S.designopt_simulate(model, rounds)
        times.append(time.perf_counter() - t)
    return {"simulate_s": statistics.median(times), "simulate_calls": calls}


def child_gradient(repeats: int) -> dict:
    from designopt.config import load_config
    from designopt.problems.design import DesignModel
    cfg, _ = load_config(str(ROOT / "configs" / "burst3_optimize_rigid.yaml"),
                         ["firing.rounds=3", "simulation.duration_s=0.3"])
    paths = [v.path for v in cfg.design.variables]
    dm = DesignModel.build(cfg, paths)
    F = dm.metric_function(3, DesignModel.peak_grid(0.3, cfg.design.peak_grid_s))
    F(dm.theta)
    F.jacobian_at(dm.theta)
    values, jacobians, calls = [], [], []
    for k in range(1, repeats + 1):
        theta = dm.theta * (1 + 0.01 * k)   # a new point: the numeric pass runs again
        c0 = clock_calls()
        t = time.perf_counter()
        F(theta)
        values.append(time.perf_counter() - t)
        c1 = clock_calls()
        t = time.perf_counter()
        F.jacobian_at(theta)
        jacobians.append(time.perf_counter() - t)
        calls.append((c1 - c0, clock_calls() - c1))
    return {"value_s": statistics.median(values), "jacobian_s": statistics.median(jacobians),
            "value_calls": calls[0][0] if c0 >= 0 else -1, "jacobian_calls": calls[0][1] if c0 >= 0 else -1}


def run_child(kind: str, arm: str, shim: Path, repeats: int) -> dict:
    env = dict(os.environ)
    if arm != "none":
        env["LD_PRELOAD"] = str(shim)
        env["BENCH_CLOCK"] = arm
    out = subprocess.run([sys.executable, __file__, "--child", kind, "--repeats", str(repeats)], env=env,
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"child {kind} ({arm}) failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3, help="alternated runs of the three arms per measurement")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats inside each child (median)")
    ap.add_argument("--skip-gradient", action="store_true", help="only the paper burst's simulation")
    ap.add_argument("--child", choices=["simulate", "gradient"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        fn = child_simulate if args.child == "simulate" else child_gradient
        print(json.dumps(fn(args.repeats)))
        return
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp:
        shim = build_shim(Path(tmp))
        kinds = ["simulate"] + ([] if args.skip_gradient else ["gradient"])
        for kind in kinds:
            rows = {"none": [], "real": [], "cheap": []}
            for _ in range(args.cycles):   # the arms alternated: the machine's speed drifts within minutes
                for arm in rows:
                    rows[arm].append(run_child(kind, arm, shim, args.repeats))
            report(kind, rows)
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


def report(kind: str, rows: dict) -> None:
    keys = ["simulate_s"] if kind == "simulate" else ["value_s", "jacobian_s"]
    print(f"\n== {kind}")
    for key in keys:
        calls = rows["real"][0][key.replace("_s", "_calls")]   # clock() calls: two per call CasADi times
        med = {arm: statistics.median(r[key] for r in rs) for arm, rs in rows.items()}
        each = {arm: ", ".join(f"{r[key]:.3f}" for r in rs) for arm, rs in rows.items()}
        saved = med["real"] - med["cheap"]
        print(f"{key[:-2]}: {calls:,} clock() calls; medians: no shim {med['none']:.3f} s [{each['none']}], "
              f"clock() as shipped {med['real']:.3f} s [{each['real']}], clock() without its system call "
              f"{med['cheap']:.3f} s [{each['cheap']}]: CasADi's timing takes {100 * saved / med['real']:.1f} % "
              f"({saved / calls * 1e6:.2f} us a clock() call)")


if __name__ == "__main__":
    main()
