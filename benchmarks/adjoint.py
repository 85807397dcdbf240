"""Adjoint against forward sensitivities through the weapon's phases (CVODES, CasADi 3.8.2).

Run: python benchmarks/adjoint.py [--grid N] [--graph]

Why designopt's design Jacobians use forward sensitivities (HybridFunction: one direction per
design variable) and not CasADi's adjoint (issue item 2a asks for the adjoint). For each segment
of a one-shot trajectory (the tests' small design: elastic mount, 0.08 s), the segment's graph
integrator is differentiated by

  * one forward direction (d xf / d mount damper, CVODES forward sensitivities), and
  * one adjoint (the gradient of w . xf by every input, CVODES's backward problem),

both timed after a warm-up, with their d/d(mount damper) compared. CasADi's CVODES interface
(cvodes_interface.cpp, resetB) gives the backward problem CVODES's default limit of 500 steps per
output interval (``max_num_steps`` is the forward's only), so an integrator with one output
time fails its backward solve with CV_TOO_MUCH_WORK in the carrier's strokes; ``--grid N``
output times (default 400; the value read at the last) is the workaround measured here.
``--graph``: also the adjoint of one output (peak pitch) through the whole hybrid graph with
gridded pieces. It failed once (CV_CONV_FAILURE at the first backward step of the first in-bore
piece, although that piece's adjoint alone passed from any seed tried); on 2026-12-24 (3617fca,
``--graph --grid 100``) it passed: d pitch_below / d c_mount -2.72251e-07 against the forward
direction's -2.72277e-07 (1e-5 apart), 3.08 s against 2.44 s, while the return stroke's segment
alone still failed its backward solve (CV_TOO_MUCH_WORK) at 1 and 100 outputs.

No assertion on any time; a JSON record goes to results/benchmarks/adjoint-<UTC>.json.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from designopt.config import load_config  # noqa: E402
from designopt.problems.design import DesignModel  # noqa: E402


def small_design():
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml",
                      ["robot.mount.mode=elastic", "robot.mount.stiffness_N_m=5.0e+4",
                       "robot.mount.damping_N_s_m=500.0", "simulation.duration_s=0.08"])[0]
    return DesignModel.build(cfg, ["robot.mount.damping_N_s_m"])


def cvodes_options(system):
    """The graph integrators' CVODES options (HybridSystem._compile), without step bounds."""
    return {"reltol": system.rtol, "abstol": system.atol, "max_num_steps": 100_000, "second_order_correction": False}


def last_output(integrator, name):
    """x0, p -> the state at the integrator's last output time (a Function like a one-output one)."""
    x, p = ca.MX.sym("x0", integrator.size1_in("x0")), ca.MX.sym("p", integrator.size1_in("p"))
    return ca.Function(name, [x, p], [integrator(x0=x, p=p)["xf"][:, -1]], ["x0", "p"], ["xf"])


def timed(fn, *args):
    fn(*args)                               # warm-up (and the failure, if it fails)
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


def failure(err: RuntimeError) -> str:
    lines = [ln for ln in str(err).splitlines() if "returned" in ln or ln.startswith("At t")]
    return " ".join(ln.split("cpp:")[-1].strip() for ln in lines[:2]) or str(err).splitlines()[-1]


def segment_rows(dm, grid: int):
    system = dm.model.system
    F = dm.metric_function(1)
    traj = F.trajectory(dm.theta)
    w = np.random.default_rng(0).standard_normal(system.n_x)
    rows = []
    for k, seg in enumerate(traj.segments):
        ph = system.phases[seg.phase]
        _, dae = system._scaled_dae(ph)
        opts = cvodes_options(system)
        x0 = seg.x_start / system.x_scale
        p = np.concatenate([dm.theta, [seg.duration]])
        xs, ps = ca.MX.sym("x", system.n_x), ca.MX.sym("p", system.n_p + 1)
        one = ca.integrator(f"{seg.phase}_1", "cvodes", dae, 0.0, [1.0], opts)
        out = ca.dot(ca.DM(w), one(x0=xs, p=ps)["xf"])
        seed = ca.DM([1.0] + [0.0] * system.n_p)
        fwd = ca.Function("fwd", [xs, ps], [ca.jtimes(out, ps, seed)])
        t_sim, _ = timed(lambda a, b: one(x0=a, p=b), x0, p)
        t_fwd, d_fwd = timed(fwd, x0, p)
        row = {"segment": k, "phase": seg.phase, "duration_s": seg.duration, "simulation_s": t_sim,
               "forward_direction_s": t_fwd, "d_forward": float(d_fwd)}
        for n in (1, grid):
            I = one if n == 1 else last_output(ca.integrator(f"{seg.phase}_{n}", "cvodes", dae, 0.0,
                                                             list(np.linspace(0, 1, n + 1)[1:]), opts), "g")
            expr = out if n == 1 else ca.dot(ca.DM(w), I(x0=xs, p=ps)["xf"])
            rev = ca.Function("rev", [xs, ps], [ca.gradient(expr, ps)])
            try:
                t_rev, d_rev = timed(rev, x0, p)
                row[f"adjoint_grid{n}_s"] = t_rev
                row[f"d_adjoint_grid{n}"] = float(np.asarray(d_rev).ravel()[0])
            except RuntimeError as err:
                row[f"adjoint_grid{n}_s"] = None
                row[f"adjoint_grid{n}_error"] = failure(err)
        rows.append(row)
        print_row(row, grid)
    return rows


def print_row(row, grid):
    def adj(n):
        t = row.get(f"adjoint_grid{n}_s")
        if t is None:
            return f"fails ({row[f'adjoint_grid{n}_error'][:60]})"
        rel = abs(row[f"d_adjoint_grid{n}"] - row["d_forward"]) / max(abs(row["d_forward"]), 1e-300)
        return f"{t:7.3f} s ({t / row['forward_direction_s']:5.1f}x fwd, rel diff {rel:.1e})"
    print(f"{row['segment']:2d} {row['phase']:12s} {row['duration_s'] * 1e3:7.3f} ms  sim {row['simulation_s']:6.3f} s  "
          f"fwd {row['forward_direction_s']:6.3f} s  adjoint, 1 output: {adj(1)}; {grid} outputs: {adj(grid)}",
          flush=True)


def graph_row(dm, grid: int):
    """The adjoint of peak pitch through the whole graph, every piece integrator gridded."""
    system = dm.model.system
    for name, ph in system.phases.items():
        _, dae = system._scaled_dae(ph)
        opts = cvodes_options(system)
        times = list(np.linspace(0, 1, grid + 1)[1:])
        system._end[name]   # the phase's integrators' factory made (HybridSystem._compile), then its pieces replaced
        system._factory[name]["piece"] = (lambda span, name=name, dae=dae, ph=ph, opts=opts, times=times: last_output(
            ca.integrator(f"{name}_piece", "cvodes", dae, 0.0, times, dict(opts, max_step_size=ph.max_step_s / span)),
            f"{name}_piece_last"))
        system._end[name] = last_output(ca.integrator(f"{name}_end", "cvodes", dae, 0.0, times, dict(
            opts, max_step_size=ph.max_step_s / ph.max_duration_s)), f"{name}_end_last")
    system._pieces.clear()
    system._graphs.clear()
    F = dm.metric_function(1)
    names = dm.metric_names(1)
    traj, dur, frac = F._evaluate(dm.theta)[:3]
    g = system.graph(traj.structure(), [(pk.name, pk.segment) for pk in traj.peaks], list(frac), list(dur), ())
    p, d, f = ca.MX.sym("p", system.n_p), ca.MX.sym("d", len(dur)), ca.MX.sym("f", len(frac))
    res = g(x0=F.x0_fun(p), p=p, durations=d, peak_fractions=f, sample_times=ca.DM([]))
    out = F._outputs(res["x_ends"], res["x_peaks"], res["t_events"], p, traj, res["x_samples"])
    row = {"output": "pitch_below"}
    pick = out[names.index("pitch_below")]
    fwd = ca.Function("fwd", [p, d, f], [ca.jtimes(pick, p, ca.DM.eye(system.n_p))])
    rev = ca.Function("rev", [p, d, f], [ca.gradient(pick, p)])
    t0 = time.perf_counter()
    row["d_forward"] = float(fwd(dm.theta, dur, frac))
    row["forward_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        row["d_adjoint"] = float(rev(dm.theta, dur, frac))
    except RuntimeError as err:
        row["adjoint_error"] = failure(err)
    row["adjoint_s"] = time.perf_counter() - t0
    print(f"whole graph, d pitch_below / d c_mount: forward {row['d_forward']:.6e} ({row['forward_s']:.2f} s); "
          f"adjoint {row.get('d_adjoint', row.get('adjoint_error'))} ({row['adjoint_s']:.2f} s)")
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=400, help="output times of the gridded integrators")
    ap.add_argument("--graph", action="store_true", help="also the adjoint through the whole hybrid graph")
    args = ap.parse_args(argv)
    dm = small_design()
    record = {"casadi": ca.__version__, "grid": args.grid, "segments": segment_rows(dm, args.grid)}
    ok = [r for r in record["segments"] if r.get(f"adjoint_grid{args.grid}_s")]
    if ok:
        ratios = [r[f"adjoint_grid{args.grid}_s"] / r["forward_direction_s"] for r in ok]
        print(f"one adjoint / one forward direction, {args.grid} outputs: median {np.median(ratios):.1f}x, "
              f"range {min(ratios):.1f}x to {max(ratios):.1f}x over {len(ok)} segments")
        record["adjoint_over_forward_median"] = float(np.median(ratios))
    if len(ok) == len(record["segments"]):   # the whole trajectory: what one design gradient would cost
        fwd = sum(r["forward_direction_s"] for r in ok)
        adj = sum(r[f"adjoint_grid{args.grid}_s"] for r in ok)
        print(f"over the trajectory: one adjoint {adj:.2f} s, one forward direction {fwd:.2f} s ({adj / fwd:.1f}x)")
        record["trajectory_adjoint_s"], record["trajectory_forward_direction_s"] = adj, fwd
    if args.graph:
        record["graph"] = graph_row(small_design(), args.grid)
    out_dir = ROOT / "results" / "benchmarks"
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".adjoint-", suffix=".json.tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(record, fh, indent=2)
    path = out_dir / f"adjoint-{stamp}.json"
    os.replace(tmp, path)
    print(f"written: {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
