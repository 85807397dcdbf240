"""designopt's coupled simulation against scipy.integrate.solve_ivp on the same equations.

Run: python benchmarks/simulate.py [--repeats N] [--budget S] [--config configs/paper_burst3_15deg.yaml]

Issue acceptance item: ``designopt simulate configs/paper_burst3_15deg.yaml`` side by side, in
one run, with scipy's solve_ivp (its best method) on the same hybrid system,

  (a) with a NumPy right-hand side as a user would write it (benchmarks/numpy_model.py, verified
      here against the CasADi right-hand side at random states of every phase), scipy's own
      finite-difference Jacobians for the implicit methods;
  (b) calling the project's own CasADi Functions (each phase's rhs, guard, transition) through
      the fast ``Function.buffer()`` path, with the CasADi Jacobian of the rhs for the implicit
      methods.

Aims (issue 12): designopt (compiled, the default) >= 40x faster than (a) and >= 5x faster than
(b) with LSODA; the library call <= 0.2 s warm and the whole CLI process <= 2.5 s on a 2-core machine.
No assertion is made on any time; the numbers are printed.

The scipy peer runs the same phase sequence: each phase integrated from its start state with a
terminal event on its guard (direction -1), an event counted only where ``armed`` > 0 (else the
integration continues past it), the transition applied at the event. Same rtol, and the same
absolute tolerance per state (designopt's atol on the scaled states times each state's scale).
scipy gets no step bound (its best case); designopt keeps its per-phase bounds.

Agreement: peaks of x, z, pitch and roll relative to the static equilibrium (over designopt's
sample times, each scipy run evaluated there from its dense output), the bolt stroke (carrier
travel at each rearward-stroke event, the largest of the rounds), and the event times, each
against designopt; plus designopt at rtol/atol 100x tighter, for the size of
tolerance-level differences.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import scipy
from scipy.integrate import solve_ivp

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import numpy_model as NM  # noqa: E402

from designopt.config import load_config  # noqa: E402
from designopt.model import coupled as C  # noqa: E402
from designopt.model import robot as R  # noqa: E402

PEAK_COORDS = (("x", 1e3, "mm"), ("z", 1e3, "mm"), ("pitch", 1e3, "mrad"), ("roll", 1e3, "mrad"))


class OverBudget(Exception):
    pass


# ============================================================================== designopt

def build_designopt(cfg, *, rtol=None, atol=None, compile=False):
    """The coupled model; ``compile``: on the value-independent C libraries (robot_run.model_values)."""
    from designopt.simulation.robot_run import model_values
    rm = R.build_robot(cfg.robot, cfg.ground, azimuth_rad=np.radians(cfg.aim.azimuth_deg),
                       elevation_rad=np.radians(cfg.aim.elevation_deg))
    p = ca.SX.sym("p", 0)
    integ = cfg.integration
    interval = cfg.firing.interval_s if cfg.firing.mode == "fixed_interval" else None
    model = C.build(rm, cfg.weapon, p, duration_s=cfg.simulation.duration_s, method=integ.method,
                    rtol=integ.rtol if rtol is None else rtol, atol=integ.atol if atol is None else atol,
                    step_scale=integ.max_step_scale, interval_s=interval, compile=compile,
                    values=model_values(cfg) if compile else None)
    return model


def designopt_simulate(model, rounds):
    x0 = np.asarray(model.x0([])).ravel()
    return model.system.simulate(x0, [], model.schedule(rounds))


def cli_available():
    exe = shutil.which("designopt")
    cmd = [exe] if exe else [sys.executable, "-m", "designopt.cli"]
    try:
        r = subprocess.run(cmd + ["simulate", "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return cmd if r.returncode == 0 else None


# ============================================================================== scipy peer

class Peer:
    """Per-phase callables of one right-hand-side implementation, for the scipy hybrid loop."""

    def __init__(self, name, rhs, jac, guard, armed, transition, counter):
        self.name, self.rhs, self.jac, self.guard, self.armed, self.transition = name, rhs, jac, guard, armed, transition
        self.counter = counter  # dict: calls of rhs / jac


def numpy_peer(nm: NM.CoupledNumpy):
    counter = {"rhs": 0, "jac": 0}
    deadline = [float("inf")]

    def rhs(phase):
        def f(t, y):
            counter["rhs"] += 1
            if counter["rhs"] % 200 == 0 and time.perf_counter() > deadline[0]:
                raise OverBudget
            return nm.rhs(phase, y)
        return f

    peer = Peer("numpy", rhs, lambda phase: None,
                lambda phase: (lambda y: nm.guard(phase, y)[0]),
                lambda phase: (lambda y: nm.guard(phase, y)[1]),
                lambda phase: (lambda y: nm.transition(phase, y)), counter)
    peer.deadline = deadline
    return peer


class _Buffered:
    """A CasADi Function (x[, p]) -> one dense output, called through Function.buffer()."""

    def __init__(self, fn: ca.Function, n_x: int):
        self.fn = fn
        self.xin = np.zeros(n_x)
        self.out = np.zeros(fn.sparsity_out(0).numel())
        self.buf, self.trig = fn.buffer()
        self.buf.set_arg(0, memoryview(self.xin))
        self.buf.set_res(0, memoryview(self.out))

    def __call__(self, x):
        self.xin[:] = x
        self.trig()
        return self.out


def casadi_peer(model):
    """Scipy callables over the project's own CasADi Functions (rhs, guard, armed, transition)."""
    n_x = len(model.states)
    counter = {"rhs": 0, "jac": 0}
    deadline = [float("inf")]
    xs = ca.SX.sym("x", n_x)
    p0 = ca.SX(0, 1)
    fns = {}
    t0 = time.perf_counter()
    for name, ph in model.system.phases.items():
        # dense outputs, so that the buffers are plain arrays (rhs and guard are dense already)
        rhs = ca.Function(f"rhs_{name}_dense", [xs], [ca.densify(ph.rhs(xs, p0))])
        jac = ca.Function(f"jac_{name}_dense", [xs], [ca.densify(ca.jacobian(ph.rhs(xs, p0), xs))])
        fns[name] = dict(rhs=_Buffered(rhs, n_x), jac=_Buffered(jac, n_x),
                         guard=_Buffered(ca.Function(f"g_{name}", [xs], [ca.densify(ph.guard(xs, p0))]), n_x),
                         armed=_Buffered(ca.Function(f"a_{name}", [xs], [ca.densify(ph.armed(xs, p0))]), n_x)
                         if ph.armed is not None else None,
                         transition=ph.transition)
    setup_s = time.perf_counter() - t0

    def rhs(phase):
        b = fns[phase]["rhs"]

        def f(t, y):
            counter["rhs"] += 1
            if counter["rhs"] % 200 == 0 and time.perf_counter() > deadline[0]:
                raise OverBudget
            return b(y).copy()
        return f

    def jac(phase):
        b = fns[phase]["jac"]

        def J(t, y):
            counter["jac"] += 1
            return b(y).reshape((n_x, n_x), order="F").copy()
        return J

    def guard(phase):
        b = fns[phase]["guard"]
        return lambda y: float(b(y)[0])

    def armed(phase):
        b = fns[phase]["armed"]
        return (lambda y: 1.0) if b is None else (lambda y: float(b(y)[0]))

    def transition(phase):
        tr = fns[phase]["transition"]
        return (lambda y: np.array(y, float)) if tr is None else (lambda y: np.asarray(tr(y, [])).ravel())

    peer = Peer("casadi", rhs, jac, guard, armed, transition, counter)
    peer.deadline = deadline
    peer.setup_s = setup_s
    return peer


def scipy_hybrid(peer: Peer, x0, schedule, horizons, method, rtol, atol, *, use_jac, budget_s):
    """Run the phase chain with solve_ivp; returns a dict with pieces (dense output), events, stats."""
    peer.counter["rhs"] = peer.counter["jac"] = 0
    peer.deadline[0] = time.perf_counter() + budget_s
    x = np.array(x0, float)
    pieces, events, skipped = [], [], 0
    nsteps = 0
    for name in schedule:
        fun = peer.rhs(name)
        jac = peer.jac(name) if (use_jac and method in ("BDF", "Radau", "LSODA")) else None
        g = peer.guard(name)
        event = lambda t, y: g(y)  # noqa: E731
        event.terminal, event.direction = True, -1
        armed = peer.armed(name)
        t_start = float(x[0])
        t_end = t_start + horizons[name]
        kwargs = dict(method=method, rtol=rtol, atol=atol, dense_output=True)
        if jac is not None:
            kwargs["jac"] = jac
        while True:
            sol = solve_ivp(fun, (float(x[0]), t_end), x, events=event, **kwargs)
            if sol.status == -1:
                raise RuntimeError(f"solve_ivp {method} failed in phase {name} at t = {sol.t[-1]}: {sol.message}")
            nsteps += sol.t.size - 1
            pieces.append((float(sol.t[0]), float(sol.t[-1]), sol.sol))
            if sol.status == 1:
                te, xe = float(sol.t_events[0][-1]), sol.y_events[0][-1]
                if armed(xe) > 0:
                    break
                # a crossing where the guard is not armed: step past it without events, continue
                skipped += 1
                nudge = solve_ivp(fun, (te, min(te + 1e-7, t_end)), xe, **kwargs)
                nsteps += nudge.t.size - 1
                pieces.append((float(nudge.t[0]), float(nudge.t[-1]), nudge.sol))
                x = nudge.y[:, -1]
                continue
            # reached the phase horizon: only the settle phase may end there (its guard is the end time)
            te, xe = float(sol.t[-1]), sol.y[:, -1]
            if g(xe) > 1e-9 * max(1.0, abs(te)):
                raise RuntimeError(f"phase {name} did not end within {horizons[name]} s ({method})")
            break
        events.append((name, te, np.array(xe)))
        x = peer.transition(name)(xe)
    return dict(pieces=pieces, events=events, x_final=x, nfev=peer.counter["rhs"], njev=peer.counter["jac"],
                nsteps=nsteps, skipped=skipped)


def evaluate_pieces(pieces, t):
    """States at times t from the dense outputs (each time from the last piece that covers it)."""
    t = np.asarray(t)
    starts = np.array([p[0] for p in pieces])
    out = np.empty((pieces[0][2](pieces[0][0]).size, t.size))
    idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
    for k in np.unique(idx):
        cols = np.nonzero(idx == k)[0]
        lo, hi, sol = pieces[k]
        out[:, cols] = sol(np.clip(t[cols], lo, hi))
    return out


# ============================================================================== agreement

def metrics_from(states, xs, q_rest, stroke_states, event_times):
    """Peaks of x, z, pitch, roll from rest (signed value of the largest |deviation|), stroke, events."""
    out = {}
    for name, _, _ in PEAK_COORDS:
        if name in states:
            i = states.index(name)
            dev = xs[i] - q_rest[name]
            out[name] = float(dev[np.argmax(np.abs(dev))])
    ib = states.index("bolt")
    out["stroke"] = float(max(s[ib] for s in stroke_states))
    out["events"] = np.array(event_times)
    return out


def designopt_metrics(model, traj):
    q_rest = dict(zip(model.robot.coordinates, model.q_rest))
    # phase ends only (newer designopt also ends segments at "splits", e.g. the burnout kink, mid-phase)
    ends = [k for k, s in enumerate(traj.segments) if getattr(s, "ended_by", -1) == -1]
    strokes = [traj.segments[k + 1].x_start for k in ends if traj.segments[k].phase == "rearward"]
    return metrics_from(model.states, traj.x, q_rest, strokes, traj.event_times()[ends])


def scipy_metrics(model, run, t_samples):
    q_rest = dict(zip(model.robot.coordinates, model.q_rest))
    xs = evaluate_pieces(run["pieces"], t_samples)
    strokes = [xe for name, _, xe in run["events"] if name == "rearward"]
    return metrics_from(model.states, xs, q_rest, strokes, [te for _, te, _ in run["events"]])


def compare(ref, m):
    """Relative differences of the peaks and stroke, and the largest event-time difference (s)."""
    out = {}
    for name, _, _ in PEAK_COORDS:
        if name in ref:
            out[name] = (m[name] - ref[name]) / abs(ref[name])
    out["stroke"] = (m["stroke"] - ref["stroke"]) / abs(ref["stroke"])
    out["events"] = float(np.max(np.abs(m["events"] - ref["events"]))) if m["events"].size == ref["events"].size \
        else float("nan")
    return out


# ============================================================================== verification

def verify_numpy(model, nm, traj, rng, n_states=4):
    """Numpy rhs / guard / transition against the CasADi Functions at random states of every phase.

    States: samples of designopt's trajectory in that phase (the last run of it when the phase
    repeats), perturbed at random (q, qdot by 30 % of their nominal size, the weapon states by
    1 % of their value), so that rates are not those of a quiet rest state.
    Error measure per component: |f_np - f_ca| / max(|f_ca|, 1e-9 * scale_i * max_j |f_ca_j| / scale_j).
    """
    scale = model.system.x_scale
    n = model.robot.n
    iq = 1 + NM.N_W
    rows = []
    worst_overall = 0.0
    for name, ph in model.system.phases.items():
        segs = [k for k, s in enumerate(traj.segments) if s.phase == name]
        cols = np.nonzero(np.isin(traj.phase_index, segs))[0]
        worst, worst_state, worst_g, worst_tr = 0.0, "", 0.0, 0.0
        for j in rng.choice(cols, n_states, replace=False):
            x = traj.x[:, j].copy()
            x[1:iq] *= 1 + 0.01 * rng.standard_normal(iq - 1)
            x[iq:iq + 2 * n] += 0.3 * scale[iq:iq + 2 * n] * rng.standard_normal(2 * n)
            fc = np.asarray(ph.rhs(x, [])).ravel()
            fn = nm.rhs(name, x)
            floor = 1e-9 * scale * np.max(np.abs(fc / scale))
            err = np.abs(fn - fc) / np.maximum(np.abs(fc), floor)
            if err.max() > worst:
                worst, worst_state = float(err.max()), model.states[int(np.argmax(err))]
            gc, ac = float(ph.guard(x, [])), float(ph.armed(x, []))
            gn, an = nm.guard(name, x)
            worst_g = max(worst_g, abs(gn - gc) / max(abs(gc), 1e-300), abs(an - ac) / max(abs(ac), 1e-300))
            if ph.transition is not None:
                tc = np.asarray(ph.transition(x, [])).ravel()
                tn = nm.transition(name, x)
                worst_tr = max(worst_tr, float(np.max(np.abs(tn - tc) / np.maximum(np.abs(tc), 1e-300 + 1e-12 * scale))))
        rows.append((name, worst, worst_state, worst_g, worst_tr if ph.transition is not None else None))
        worst_overall = max(worst_overall, worst)
    return rows, worst_overall


def per_call_us(f, n=400):
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e6


# ============================================================================== main

def timed(fn, repeats):
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, result


def fmt_times(times):
    return ", ".join(f"{t:.3g}" for t in times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper_burst3_15deg.yaml"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=float, default=120.0, help="seconds allowed for one scipy run of a method")
    ap.add_argument("--repeat-limit", type=float, default=30.0,
                    help="a scipy method whose first run takes longer than this is not repeated (1 run quoted)")
    ap.add_argument("--methods", default="LSODA,BDF,Radau,RK45")
    ap.add_argument("--no-reference", action="store_true", help="skip designopt at 100x tighter tolerances")
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]

    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"machine: {os.cpu_count()} cores, {cpu}; Python {platform.python_version()}, numpy {np.__version__}, "
          f"scipy {scipy.__version__}, casadi {ca.__version__}")
    # both models in the form the NumPy peer transcribes (the driven parts relative to the gun)
    cfg, _ = load_config(args.config, NM.TRANSCRIBED)
    rounds = cfg.firing.rounds
    integ = cfg.integration
    print(f"config: {Path(args.config).name}: {rounds} rounds, {cfg.simulation.duration_s} s, "
          f"azimuth {cfg.aim.azimuth_deg} deg, elevation {cfg.aim.elevation_deg} deg; "
          f"integration {integ.method}, rtol {integ.rtol:g}, atol {integ.atol:g} (scaled states)")

    # ---------------------------------------------------------------- designopt
    print("\n== designopt")
    t0 = time.perf_counter()
    model = build_designopt(cfg)
    build_s = time.perf_counter() - t0
    sim_med, sim_times, traj = timed(lambda: designopt_simulate(model, rounds), args.repeats)
    schedule = model.schedule(rounds)
    print(f"model: {len(model.states)} states ({model.robot.n} DOF: {', '.join(model.robot.coordinates)}), "
          f"{len(schedule)} phases in the schedule ({len(traj.segments)} segments), {traj.t.size} samples")
    print(f"build (robot + coupled model, CVODES integrators): {build_s:.3f} s (once)")
    print(f"simulate (library call, in process): median {sim_med:.3f} s  [{fmt_times(sim_times)}]")
    e2e_med, e2e_times, _ = timed(lambda: designopt_simulate(build_designopt(cfg), rounds), args.repeats)
    print(f"build + simulate (in process):       median {e2e_med:.3f} s  [{fmt_times(e2e_times)}]")
    # compiled (integration.compile): the first build compiles unless the libraries are cached
    t0 = time.perf_counter()
    cmodel = build_designopt(cfg, compile=True)
    cbuild_s = time.perf_counter() - t0
    csim_med, csim_times, ctraj = timed(lambda: designopt_simulate(cmodel, rounds), args.repeats)
    print(f"compiled (integration.compile): first build {cbuild_s:.1f} s (includes the C build when not cached)")
    print(f"compiled simulate (library call):    median {csim_med:.3f} s  [{fmt_times(csim_times)}]")
    cli = cli_available()
    cli_med = None
    if cli:
        def run_cli():
            with tempfile.TemporaryDirectory() as d:
                subprocess.run(cli + ["simulate", args.config, "--out", str(Path(d) / "run"), "--json"],
                               check=True, capture_output=True, cwd=ROOT)
        cli_med, cli_times, _ = timed(run_cli, args.repeats)
        print(f"`designopt simulate` CLI, whole process: median {cli_med:.3f} s  [{fmt_times(cli_times)}]")
    else:
        print("`designopt simulate` CLI: not available in this checkout (`designopt simulate --help` fails); "
              "the library call above is the one timed")
    ref_metrics = designopt_metrics(model, traj)
    compiled_metrics = designopt_metrics(cmodel, ctraj)
    tight = None
    if not args.no_reference:
        tmodel = build_designopt(cfg, rtol=integ.rtol / 100, atol=integ.atol / 100)
        t0 = time.perf_counter()
        ttraj = designopt_simulate(tmodel, rounds)
        tight_s = time.perf_counter() - t0
        tight = designopt_metrics(tmodel, ttraj)

    # ---------------------------------------------------------------- numpy model check
    print("\n== (a) NumPy right-hand side (benchmarks/numpy_model.py): verification against the CasADi rhs")
    nm = NM.CoupledNumpy(cfg, interval_s=cfg.firing.interval_s if cfg.firing.mode == "fixed_interval" else None)
    assert nm.states == model.states, "state order differs"
    assert nm.schedule(rounds) == schedule, "schedule differs"
    x0_ca = np.asarray(model.x0([])).ravel()
    x0_np = nm.x0()
    iq = 1 + NM.N_W
    dq = np.max(np.abs(x0_np[iq:iq + nm.n] - x0_ca[iq:iq + nm.n]))
    dx0 = np.max(np.abs(x0_np - x0_ca) / np.maximum(np.abs(x0_ca), 1e-300 + 1e-12 * model.system.x_scale))
    print(f"static equilibrium (numpy Newton) vs designopt's: max |dq| = {dq:.2e} (q_rest z = "
          f"{model.q_rest[model.robot.index('z')] * 1e3:.4f} mm); whole x0: max relative difference {dx0:.1e}")
    rows, worst = verify_numpy(model, nm, traj, np.random.default_rng(20240601))
    print(f"{'phase':<12} {'rhs max rel err':>16}  {'(in state)':<22} {'guard/armed':>11} {'transition':>11}")
    for name, err, state, g, tr in rows:
        print(f"{name:<12} {err:16.2e}  {state:<22} {g:11.1e} {('-' if tr is None else f'{tr:.1e}'):>11}")
    print(f"worst relative rhs difference over all phases: {worst:.1e} (4 random states per phase)")
    worst_jump = max([r[3] for r in rows] + [r[4] for r in rows if r[4] is not None])
    if worst > 1e-6 or worst_jump > 1e-9 or dx0 > 1e-7:
        print("WARNING: the NumPy transcription no longer matches designopt's equations (has the model changed?); "
              "the (a) timings below are then not on the same equations")
    x_mid = traj.x[:, traj.t.size // 3]
    ph_mid = traj.segments[int(traj.phase_index[traj.t.size // 3])].phase
    cp = casadi_peer(model)
    us_np = per_call_us(lambda: nm.rhs(ph_mid, x_mid))
    cbuf = cp.rhs(ph_mid)
    cjac = cp.jac(ph_mid)
    us_ca = per_call_us(lambda: cbuf(0.0, x_mid), 2000)
    us_jac = per_call_us(lambda: cjac(0.0, x_mid), 500)
    us_plain = per_call_us(lambda: model.system.phases[ph_mid].rhs(x_mid, []), 500)
    print(f"cost of one rhs evaluation ({ph_mid}): numpy {us_np:.0f} us; CasADi via buffer {us_ca:.0f} us "
          f"(plain call {us_plain:.0f} us), CasADi Jacobian via buffer {us_jac:.0f} us; "
          f"(b) setup (dense rhs/Jacobian Functions, buffers): {cp.setup_s:.2f} s")

    # ---------------------------------------------------------------- scipy runs
    horizons = {name: ph.max_duration_s for name, ph in model.system.phases.items()}
    atol_vec = integ.atol * model.system.x_scale
    peers = {"a": (numpy_peer(nm), x0_np, False), "b": (cp, x0_ca, True)}
    results = {}
    t_samples = traj.t
    print(f"\n== scipy.integrate.solve_ivp, rtol {integ.rtol:g}, atol {integ.atol:g} x state scale, "
          f"budget {args.budget:g} s per run, repeats {args.repeats} (1 when a run exceeds {args.repeat_limit:g} s)")
    print(f"{'peer':<28} {'method':<6} {'median s':>9}  {'runs':<24} {'steps':>7} {'rhs':>8} {'jac':>6}")
    for key, label in (("a", "(a) numpy rhs, FD Jacobian"), ("b", "(b) CasADi rhs + Jacobian")):
        peer, x0, use_jac = peers[key]
        for method in methods:
            times, run = [], None
            status = ""
            for r in range(args.repeats):
                t0 = time.perf_counter()
                try:
                    run = scipy_hybrid(peer, x0, schedule, horizons, method, integ.rtol, atol_vec,
                                       use_jac=use_jac, budget_s=args.budget)
                except OverBudget:
                    status = f"skipped: one run exceeds the {args.budget:g} s budget"
                    run = None
                    break
                except Exception as err:  # noqa: BLE001 - report and go on
                    status = f"failed: {str(err).splitlines()[0][:90]}"
                    run = None
                    break
                times.append(time.perf_counter() - t0)
                if times[-1] > args.repeat_limit:
                    break
            if run is None:
                print(f"{label:<28} {method:<6} {'-':>9}  {status}")
                results[(key, method)] = None
                continue
            med = statistics.median(times)
            results[(key, method)] = dict(median=med, times=times, run=run,
                                          metrics=scipy_metrics(model, run, t_samples))
            print(f"{label:<28} {method:<6} {med:9.3f}  {fmt_times(times):<24} {run['nsteps']:7d} {run['nfev']:8d} "
                  f"{run['njev']:6d}" + (f"  ({run['skipped']} unarmed crossings stepped over)" if run['skipped'] else ""))

    # ---------------------------------------------------------------- agreement
    print("\n== agreement with designopt (same x0, same equations)")
    units = {n: (s, u) for n, s, u in PEAK_COORDS}
    head = "  ".join(f"{n + ' ' + units[n][1]:>12}" for n, _, _ in PEAK_COORDS if n in ref_metrics)
    print(f"{'':<36} {head}  {'stroke mm':>12}  {'max |dt_event|':>14}")
    vals = "  ".join(f"{ref_metrics[n] * units[n][0]:12.6f}" for n, _, _ in PEAK_COORDS if n in ref_metrics)
    print(f"{'designopt (peak from rest)':<36} {vals}  {ref_metrics['stroke'] * 1e3:12.6f}  {'':>14}")

    def row(label, m):
        d = compare(ref_metrics, m)
        vals = "  ".join(f"{d[n]:+12.1e}" for n, _, _ in PEAK_COORDS if n in d)
        print(f"{label:<36} {vals}  {d['stroke']:+12.1e}  {d['events']:12.1e} s")
    print("relative difference vs designopt:")
    row("designopt compiled", compiled_metrics)
    if tight is not None:
        row(f"designopt, tolerances / 100 ({tight_s:.1f} s)", tight)
    for (key, method), res in results.items():
        if res is not None:
            row(f"({key}) scipy {method}", res["metrics"])
    if tight is not None:
        print("relative difference vs designopt at tolerances / 100 (the reference for all):")
        ref_metrics, tight_ref = tight, ref_metrics
        row("designopt (default tolerances)", tight_ref)
        for (key, method), res in results.items():
            if res is not None:
                row(f"({key}) scipy {method}", res["metrics"])

    # ---------------------------------------------------------------- summary
    print("\n== summary")
    print(f"designopt compiled simulate: {csim_med:.3f} s (library call, median of {args.repeats})")
    print(f"designopt simulate: {sim_med:.3f} s (library call, median of {args.repeats}); build + simulate "
          f"{e2e_med:.3f} s" + (f"; CLI whole process {cli_med:.3f} s" if cli_med is not None else ""))
    aims = {"a": 40.0, "b": 5.0}
    for key, label in (("a", "(a) numpy rhs"), ("b", "(b) CasADi rhs")):
        done = {m: r for (k, m), r in results.items() if k == key and r is not None}
        if not done:
            print(f"{label}: no scipy method finished within the budget")
            continue
        best = min(done, key=lambda m: done[m]["median"])
        t_best = done[best]["median"]
        line = (f"{label}: best scipy method {best} {t_best:.3f} s; ratio scipy / designopt = {t_best / sim_med:.2f}"
                f" interpreted, {t_best / csim_med:.2f} compiled"
                f" (aim >= {aims[key]:g}; {t_best / e2e_med:.2f} counting designopt's build")
        if cli_med is not None:
            line += f", {t_best / cli_med:.2f} against the whole CLI process"
        line += ")"
        if t_best < csim_med:
            line += f": scipy is {csim_med / t_best:.1f}x FASTER than designopt compiled"
        elif t_best < sim_med:
            line += f": scipy is {sim_med / t_best:.1f}x faster than designopt interpreted (not the default)"
        print(line)
        skipped = [m for (k, m), r in results.items() if k == key and r is None]
        if skipped:
            print(f"    not finished within {args.budget:g} s: {', '.join(skipped)} (lower bound on their time)")
    print(f"compiled library call <= 0.2 s: {'yes' if csim_med <= 0.2 else 'NO'} ({csim_med:.3f} s)"
          + (f"; CLI process <= 2.5 s: {'yes' if cli_med <= 2.5 else 'NO'} ({cli_med:.3f} s)" if cli_med is not None
             else ""))


if __name__ == "__main__":
    main()
