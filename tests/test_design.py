"""Exact derivatives of robot metrics by design parameters, through the whole coupled transient."""
from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems.design import DesignModel
from designopt.problems.optimize import DesignProblem
from designopt.schema import replace_path
from designopt.simulation.robot_run import simulate

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["robot.suspension.front.stiffness_N_m", "robot.mount.stiffness_N_m"]


@pytest.fixture(scope="module")
def design():
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0]
    cfg = replace_path(cfg, "simulation.duration_s", 0.25)
    cfg = replace_path(cfg, "robot.mount.mode", "elastic")  # frees the recoil DOF: k_m matters
    return cfg, DesignModel.build(cfg, PATHS)


@pytest.mark.slow
def test_design_metrics_equal_the_simulation(design):
    """The differentiable metric function reproduces what `simulate` reports."""
    cfg, dm = design
    values = dict(zip(dm.metric_names(1), np.asarray(dm.metric_function(1)(dm.theta)).ravel()))
    run = simulate(cfg)
    assert max(values["pitch_above"], values["pitch_below"]) == pytest.approx(run.metrics["pitch_max_rad"], rel=1e-3)
    assert max(values["x_above"], values["x_below"]) == pytest.approx(run.metrics["x_max_m"], rel=1e-3)
    assert values["muzzle_elevation_error_rad_0"] == pytest.approx(run.metrics["muzzle_elevation_error_rad"][0],
                                                                   rel=1e-4)


@pytest.mark.slow
def test_design_jacobian_matches_central_differences(design):
    """Event times (implicit function), peaks (envelope) and the rest state (rootfinder) are
    differentiated exactly: AD against central FD at h = 1 % (FD noise below, see test_weapon)."""
    _, dm = design
    F = dm.metric_function(1)
    theta = dm.theta
    value = np.asarray(F(theta)).ravel()
    J = F.jacobian_at(theta)
    for j in range(len(PATHS)):
        h = 1e-2 * theta[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h; tm[j] -= h
        fd = (np.asarray(F(tp)).ravel() - np.asarray(F(tm)).ravel()) / (2 * h)
        # compare elasticities d ln m / d ln theta; below 1e-3 they only need to be small
        e_ad, e_fd = J[:, j] * theta[j] / np.abs(value), fd * theta[j] / np.abs(value)
        assert np.all(np.abs(e_ad - e_fd) <= 2e-2 * np.abs(e_fd) + 1e-3), (PATHS[j], e_ad, e_fd)
    # the mount stiffness matters: a real sensitivity, not a zero compared with a zero
    assert np.max(np.abs(J[:, 1] * theta[1] / np.abs(value))) > 1e-2


SMALL = ("extends: {base}\n"
         "robot: {{mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}}}\n"
         "simulation: {{duration_s: 0.08}}\n"
         "design:\n  variables:\n    - {{path: robot.mount.damping_N_s_m, lower: 50.0, upper: 5000.0}}\n")


#: the CLI tests check the command's exit codes, messages, files and round trip, each against the
#: same run at the same tolerance: rtol 1e-6 (atol 1e-7) instead of the default 1e-8 makes every
#: simulation and Jacobian ~30 % cheaper (the round trip, `simulate` of the saved config, runs at it too)
CLI_INTEGRATION = "integration: {rtol: 1.0e-6, atol: 1.0e-7}\n"


def _optimize_cli(tmp_path, design_extra: str, name="run"):
    import subprocess
    import sys
    cfg_file = tmp_path / f"{name}.yaml"
    cfg_file.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml") + design_extra)
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(cfg_file), "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=900)
    return r, out


@pytest.mark.slow
def test_optimize_command_reports_a_non_converged_run_and_keeps_the_last_iterate(tmp_path):
    """max_iter = 1: exit 4, the status in summary.json, the last iterate saved as a valid config,
    and a message that says what to try; the saved config re-simulated reproduces the optimizer's
    metrics to 0.1 % (the round trip)."""
    import json

    from designopt.cli import main
    r, out = _optimize_cli(tmp_path, "  weights: {pitch: 1.0, x: 1.0, pitch_rms: 0.5, muzzle: 0.5}\n  max_iter: 1\n"
                           + CLI_INTEGRATION)
    assert r.returncode == 4, r.stderr
    assert f"Try `designopt optimize --resume {out}`" in r.stderr and "more design.max_iter" in r.stderr
    assert "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is False and summary["status"] == "Maximum_Iterations_Exceeded"
    assert summary["transcription"].endswith("peak epigraphs on the largest located extrema")
    for key in ("objective_initial", "objective_final", "iterations", "wall_time_s", "design", "metrics_initial",
                "metrics_final", "active_bounds", "active_constraints", "multistart", "round_trip"):
        assert key in summary
    last = load_config(out / "optimized.yaml")[0]
    assert last.robot.mount.damping_N_s_m == pytest.approx(summary["design"]["robot.mount.damping_N_s_m"]["final"])
    assert (out / "report.md").exists() and (out / "pitch_x.png").read_bytes()[:4] == b"\x89PNG"
    # --json: stdout is the summary and nothing else; progress in physical terms went to stderr
    assert json.loads(r.stdout)["objective_final"] == summary["objective_final"]
    assert "iter   0  objective 1.00000 (1 = start)" in r.stderr and "iter   1  objective" in r.stderr
    assert "mount.damping_N_s_m 500" in r.stderr and "Ipopt" not in r.stderr + r.stdout
    assert "This is Ipopt" in (out / "ipopt.log").read_text()
    # history.csv: a row per iteration (0 is the start), the design in SI at each
    import csv
    with open(out / "history.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["iteration"]) for r in rows] == [0.0, 1.0]
    assert float(rows[0]["objective"]) == pytest.approx(summary["objective_initial"], rel=1e-9)
    assert float(rows[0]["robot.mount.damping_N_s_m"]) == 500.0
    assert float(rows[-1]["robot.mount.damping_N_s_m"]) == pytest.approx(
        summary["design"]["robot.mount.damping_N_s_m"]["final"], rel=1e-12)
    assert float(rows[0]["pitch_over_reference"]) == pytest.approx(1.0, rel=1e-9)
    # the wheel-load margin is the scaled lowest load above the required margin
    margin = float(rows[0]["margin_wheel_load"])
    assert 0 < margin < 1 and "margin_droop_stop" in rows[0]
    assert (out / "convergence.png").read_bytes()[:4] == b"\x89PNG"
    for name in ("compare_dofs.png", "compare_wheel_loads.png", "compare_muzzle.png"):   # start vs optimum
        assert (out / name).read_bytes()[:4] == b"\x89PNG" and f"({name})" in (out / "report.md").read_text()
    # round trip: `designopt simulate optimized.yaml` reproduces every optimized metric to 0.1 %
    assert main(["simulate", str(out / "optimized.yaml"), "--out", str(tmp_path / "again"), "--json"]) == 0
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    final = summary["design_metrics_final"]
    for key, sim_key in (("pitch_peak", "pitch_max_rad"), ("x_peak", "x_max_m"), ("pitch_rms", "pitch_rms_rad"),
                         ("wheel_load_min_N", "wheel_load_min_N"), ("recoil_travel_m", "recoil_max_m")):
        assert final[key] == pytest.approx(again[sim_key], rel=1e-3), key
    assert final["muzzle_error_rad_by_round"][0] == pytest.approx(again["muzzle_error_rad"][0], rel=1e-3)
    assert summary["round_trip_max_relative"] <= 1e-3
    # --resume: a new run from this one's last iterate, its objective on the same scale (1 = the first
    # run's start, now its design.reference, as simulate measures it)
    resumed = tmp_path / "resumed"
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    assert main(["optimize", "--resume", str(out), "--out", str(resumed), "--set", "design.max_iter=1", "-q"]) == 4
    s2 = json.loads((resumed / "summary.json").read_text())
    path = "robot.mount.damping_N_s_m"
    assert s2["design"][path]["initial"] == summary["design"][path]["final"]
    assert s2["objective_initial"] == pytest.approx(summary["objective_final"], rel=1e-3)
    with open(resumed / "history.csv", newline="") as f:
        assert float(next(csv.DictReader(f))[path]) == summary["design"][path]["final"]
    assert "continues from the final design of the run" in (resumed / "config_original.yaml").read_text()
    ran = load_config(resumed / "config.yaml")[0]
    assert ran.design.multistart.starts == 1 and ran.design.reference.set == {path: 500.0}
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before   # the first run untouched


@pytest.mark.slow
def test_optimize_command_fails_clearly_on_an_impossible_constraint(tmp_path):
    """A static sinkage below what the ground allows (the mount damping cannot change it): the
    run exits 4, names the unmet constraint, and still writes the last iterate. (One IPOPT
    iteration: no design reaches the limit, so more iterations cannot meet it either; the
    command's report of the violation at the last iterate is what is checked.)"""
    import json
    r, out = _optimize_cli(tmp_path, "  constraints: {static_sinkage_max_m: 1.0e-4}\n  max_iter: 1\n" + CLI_INTEGRATION)
    assert r.returncode == 4, r.stderr
    assert "constraints not met: static_sinkage_max_m" in r.stderr and "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is False
    assert summary["violated_constraints"]["static_sinkage_max_m <= limit"] > 7e-3  # ~7.3 mm sinkage vs 0.1 mm
    assert load_config(out / "optimized.yaml")[0].design is not None


@pytest.mark.slow
def test_multistart_runs_every_start_in_parallel_and_reports_them(tmp_path):
    """Three starts (the configured one and two of a Latin hypercube) in two worker processes:
    each is run and reported; the best is the lowest objective; the count of starts reaching it."""
    import json
    r, out = _optimize_cli(tmp_path, "  multistart: {starts: 3, workers: 2, seed: 1}\n  max_iter: 1\n" + CLI_INTEGRATION)
    assert r.returncode == 4, r.stderr  # one iteration does not converge: still every start is reported
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["multistart"]["runs"]
    assert len(runs) == 3 and all(run["error"] is None for run in runs)
    starts = [run["start"][0] for run in runs]
    assert starts[0] == pytest.approx(500.0) and len(set(starts)) == 3 and all(50 <= s <= 5000 for s in starts)
    best = min(run["objective"] for run in runs if run["feasible"])
    assert summary["objective_final"] == pytest.approx(best, rel=1e-6)  # re-evaluated in the parent process
    assert 1 <= summary["multistart"]["reached_best"] <= 3
    assert (out / "ipopt_start_01.log").exists() and (out / "ipopt_start_02.log").exists()
    assert "start 3/3" in r.stderr or "start 2/3" in r.stderr
    # each worker's iterations: progress lines named by start, and a history file of its own;
    # history.csv is the best start's
    import csv
    for k in (1, 2, 3):
        assert f"start {k}/3: iter   1  objective" in r.stderr
        with open(out / f"history_start_{k:02d}.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert [float(row["iteration"]) for row in rows] == [0.0, 1.0]
        assert float(rows[0]["robot.mount.damping_N_s_m"]) == pytest.approx(starts[k - 1], rel=1e-9)
    with open(out / "history.csv", newline="") as f:
        last = list(csv.DictReader(f))[-1]
    assert float(last["robot.mount.damping_N_s_m"]) == pytest.approx(
        summary["design"]["robot.mount.damping_N_s_m"]["final"], rel=1e-12)


@pytest.mark.slow
def test_a_start_stopped_early_below_the_converged_best_is_saved_and_reported(tmp_path, monkeypatch):
    """Multi-start where the lowest feasible objective belongs to a start that hit its iteration
    limit: the converged start still wins (it has IPOPT's certificate), `reached_best` counts only
    starts within 1e-3 of the winner (not lower ones), and the lower design is saved as a complete
    config, named in summary.json, report.md and on stderr."""
    import json

    from designopt.cli import main
    from designopt.problems import results as opt
    from designopt.problems import solve

    def two_starts(problem, points, **_):
        thetas = [np.array([500.0]), np.array([2500.0])]
        js = [problem.objective(problem.evaluate(th)) for th in thetas]
        lo, hi = (1, 0) if js[1] < js[0] else (0, 1)
        assert abs(js[0] - js[1]) > 1e-2 * js[hi]   # a real difference between the two designs
        done = opt.StartResult(start=points[0], theta=thetas[hi], objective=js[hi], status="Solve_Succeeded",
                               success=True, iterations=5, wall_time_s=1.0, feasible=True)
        early = opt.StartResult(start=points[1], theta=thetas[lo], objective=js[lo],
                                status="Maximum_Iterations_Exceeded", success=False, iterations=3, wall_time_s=1.0,
                                feasible=True)
        return [done, early]

    monkeypatch.setattr(solve, "_run_starts", two_starts)
    cfg_file = tmp_path / "ms.yaml"
    cfg_file.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml")
                        + "  multistart: {starts: 2, workers: 1}\n")
    out = tmp_path / "run"
    assert main(["optimize", str(cfg_file), "--out", str(out), "--json"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    ms = summary["multistart"]
    assert summary["status"] == "Solve_Succeeded" and ms["reached_best"] == 1
    (lower,) = ms["lower_unconverged"]
    assert lower["start"] == 2 and lower["objective"] < summary["objective_final"]
    saved = load_config(out / lower["config"])[0]
    assert saved.robot.mount.damping_N_s_m == pytest.approx(ms["runs"][1]["final"][0])
    assert "Start 2 stopped (Maximum_Iterations_Exceeded)" in (out / "report.md").read_text()


def test_finite_difference_second_derivatives_of_an_exact_jacobian_callback():
    """ExactJacobianCallback.second_order = 'finite-difference': the Hessian CasADi forms through
    the callback (what IPOPT's exact-Hessian mode gets) equals the analytic one to the forward
    differences' truncation (fd_step); with the default 'zero' it is zero."""
    import casadi as ca

    from designopt.engine.hybrid import ExactJacobianCallback

    class Toy(ExactJacobianCallback):
        n_p, n_out = 2, 2

        def __init__(self, mode):
            ca.Callback.__init__(self)
            self.second_order = mode
            self.construct(f"toy_{mode.replace('-', '_')}", {})

        def eval(self, arg):
            a, b = np.asarray(arg[0], float).ravel()
            return [np.array([a ** 2 * b, math.sin(a) * b ** 3])]

        def jacobian_at(self, theta):
            a, b = np.asarray(theta, float).ravel()
            return np.array([[2 * a * b, a ** 2], [math.cos(a) * b ** 3, 3 * math.sin(a) * b ** 2]])

    x, lam = ca.MX.sym("x", 2), np.array([0.7, -1.3])
    theta = np.array([0.9, 1.4])
    a, b = theta
    exact = (lam[0] * np.array([[2 * b, 2 * a], [2 * a, 0]])
             + lam[1] * np.array([[-math.sin(a) * b ** 3, 3 * math.cos(a) * b ** 2],
                                  [3 * math.cos(a) * b ** 2, 6 * math.sin(a) * b]]))
    fd = Toy("finite-difference")
    H = np.asarray(ca.Function("H", [x], [ca.hessian(ca.dot(ca.DM(lam), fd(x)), x)[0]])(theta))
    np.testing.assert_allclose(H, exact, rtol=5e-3, atol=5e-3 * np.abs(exact).max())
    assert np.abs(H - exact).max() > 1e-9        # forward differences, not exact
    zero = Toy("zero")
    H0 = np.asarray(ca.Function("H0", [x], [ca.hessian(ca.dot(ca.DM(lam), zero(x)), x)[0]])(theta))
    assert np.all(H0 == 0)


@pytest.fixture(scope="module")
def small_optimum(tmp_path_factory):
    """The small problem (one shot, the mount damper) solved to tol 1e-6 by L-BFGS on the located
    peaks: the reference optimum of the tests below (config, StartResult).

    Integrated at rtol 1e-6 (atol 1e-7) instead of the default 1e-8: these tests compare optimizers
    and epigraphs on one problem with one another, not against tight physics, and each design
    evaluation then costs ~30 % less (the Jacobian 4.3 s against 6.1 s of CPU, measured). The
    optimum is unchanged (the upper bound, c_m = 5000 N s/m; L-BFGS 12 iterations, objective
    0.895030 against 0.895008 at rtol 1e-8)."""
    path = tmp_path_factory.mktemp("small") / "small.yaml"
    path.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml") + "  tol: 1.0e-6\n"
                    + "integration: {rtol: 1.0e-6, atol: 1.0e-7}\n")
    base = load_config(path)[0]
    result = DesignProblem(base).solve(echo=False)
    assert result.success, result.status
    return base, result


@pytest.mark.slow
def test_a_run_stopped_early_and_resumed_reaches_the_uninterrupted_optimum(small_optimum, tmp_path):
    """`optimize --resume`: the small problem stopped after 2 IPOPT iterations (exit 4) and resumed
    from its final design ends at the design and objective the uninterrupted run reaches (IPOPT
    restarts cold, so the path differs; the optimum must not), its objective still relative to the
    first run's start."""
    import json

    from designopt.cli import main
    _, uninterrupted = small_optimum
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml") + "  tol: 1.0e-6\n"
                        + "integration: {rtol: 1.0e-6, atol: 1.0e-7}\n")
    first, resumed = tmp_path / "first", tmp_path / "resumed"
    assert main(["optimize", str(cfg_file), "--out", str(first), "--set", "design.max_iter=2", "-q"]) == 4
    stopped = json.loads((first / "summary.json").read_text())
    path = "robot.mount.damping_N_s_m"
    assert stopped["iterations"] == 2 and stopped["design"][path]["final"] != pytest.approx(uninterrupted.theta[0], rel=1e-3)
    # the resumed run is the config the first one ran, its max_iter of 2 included: lifted here
    assert main(["optimize", "--resume", str(first), "--out", str(resumed), "--set", "design.max_iter=50", "-q"]) == 0
    done = json.loads((resumed / "summary.json").read_text())
    assert done["success"] and done["design"][path]["final"] == pytest.approx(uninterrupted.theta[0], rel=1e-4)
    assert done["objective_final"] == pytest.approx(uninterrupted.objective, rel=1e-3)


@pytest.mark.slow
def test_finite_difference_hessian_reaches_the_limited_memory_optimum(small_optimum):
    """design.hessian: finite-difference (IPOPT's exact-Hessian mode on differences of the exact
    Jacobian) converges to the optimum that L-BFGS finds. Its iteration count is not compared:
    the optimum sits on the damper's bound, where the barrier's path depends on round-off (no more
    iterations than L-BFGS on one machine, 16 against 10 on another, 2026-12-23).

    Run on the compiled model (the suite's shared library cache), as `designopt optimize`
    runs by default: each iteration is a value and two exact Jacobians, 2.7x cheaper compiled
    (measured on this small problem: 28.5 s against 64.3 s for L-BFGS's solve); the reference
    optimum is the interpreted one."""
    base, lm = small_optimum
    fd_cfg = replace_path(replace_path(base, "design.hessian", "finite-difference"), "integration.compile", True)
    fd = DesignProblem(fd_cfg).solve(echo=False)
    assert fd.success, fd.status
    assert fd.objective == pytest.approx(lm.objective, rel=1e-4)
    assert fd.theta[0] == pytest.approx(lm.theta[0], rel=2e-2)


@pytest.mark.slow
def test_natural_frequencies_and_their_exact_derivatives(design):
    """The natural-frequency constraint: the frequencies equal `check`'s linearization with the
    carrier held, and their eigenvalue derivatives (through the rest state's rootfinder) match
    central differences."""
    from designopt.model import robot_rest
    cfg, dm = design
    nf = dm.natural_frequency_function()
    theta = dm.theta
    freqs = np.asarray(nf(theta)).ravel()
    # the same eigenproblem by robot.linear_modes on the numeric model, bolt held at rest
    rm = dm.model.robot
    nominal = simulate(cfg).model
    modes = robot_rest.linear_modes(nominal.robot, nominal.q_rest)
    # linear_modes keeps the carrier; its robot-like modes must be among ours (the carrier's own
    # mode on the return spring is what holding it removes)
    for label in ("z", "pitch", "roll"):
        f = modes.frequencies_hz[modes.labels.index(label)]
        assert np.min(np.abs(freqs - f)) <= 0.05 * f, (label, f, freqs)
    assert len(freqs) == rm.n - 1 and np.all(np.diff(freqs) >= 0)
    J = nf.jacobian_at(theta)
    for j in range(len(PATHS)):
        h = 1e-5 * theta[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h; tm[j] -= h
        fd = (np.asarray(nf(tp)).ravel() - np.asarray(nf(tm)).ravel()) / (2 * h)
        assert np.allclose(J[:, j], fd, rtol=1e-4, atol=1e-6 * np.max(np.abs(fd))), (PATHS[j], J[:, j], fd)
    # the mount stiffness sets the gun's recoil mode: a real, positive sensitivity
    assert np.max(J[:, 1]) > 0


@pytest.mark.slow
def test_rms_and_sinkage_metrics_equal_the_simulation(design):
    """RMS deviations (quadrature states) and static sinkages (rest state) against `simulate`'s."""
    cfg, dm = design
    values = dict(zip(dm.metric_names(1), np.asarray(dm.metric_function(1)(dm.theta)).ravel()))
    run = simulate(cfg)
    assert values["pitch_rms"] == pytest.approx(run.metrics["pitch_rms_rad"], rel=1e-4)
    assert values["x_rms"] == pytest.approx(run.metrics["x_rms_m"], rel=1e-4)
    sinkages = run.model.rest["sinkages"]
    for w, s in sinkages.items():
        assert values[f"{w}_sinkage_m"] == pytest.approx(s, rel=1e-9)
    # the elastic mount's recoil travel from rest, as `simulate` reports it
    assert max(values["recoil_above"], values["recoil_below"]) == pytest.approx(run.metrics["recoil_max_m"], rel=1e-3)


def test_latin_hypercube_strata_and_log_scaling():
    """One point per stratum per variable; log-uniform strata where the bounds span >= 10x."""
    from designopt.problems.solve import latin_hypercube
    lower, upper = np.array([50.0, -1.0]), np.array([5000.0, 1.0])
    pts = latin_hypercube(lower, upper, 20, seed=3)
    assert pts.shape == (20, 2) and np.all(pts >= lower) and np.all(pts <= upper)
    u_log = (np.log(pts[:, 0]) - np.log(50.0)) / (np.log(5000.0) - np.log(50.0))
    u_lin = (pts[:, 1] + 1) / 2
    for u in (u_log, u_lin):
        assert sorted(np.floor(u * 20).astype(int)) == list(range(20))
    assert np.array_equal(pts, latin_hypercube(lower, upper, 20, seed=3))
    assert not np.array_equal(pts, latin_hypercube(lower, upper, 20, seed=4))


@pytest.mark.slow
def test_extrema_at_the_end_of_the_run_have_the_end_state_derivative():
    """A minimum still falling when the run ends (the rear wheels' load, the recoil's lowest
    point in this one-shot, 0.07 s run) is a boundary extremum: its derivative is the state's at
    the fixed end time, not at a fixed time after the settle phase's start (which moves with the
    design). Exact against central differences of the numeric pass (1 % steps)."""
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml",
                      ["robot.mount.mode=elastic", "robot.mount.stiffness_N_m=5.0e+4",
                       "robot.mount.damping_N_s_m=500.0", "robot.mount.travel_m=0.012",
                       "simulation.duration_s=0.07"])[0]
    paths = ["robot.mount.damping_N_s_m"]
    dm = DesignModel.build(cfg, paths)
    F = dm.metric_function(1)
    traj = F.trajectory(dm.theta)
    ends = {pk.name for pk in traj.peaks if pk.fraction >= 1 - 1e-9 and pk.segment == len(traj.segments) - 1}
    assert {"rear_left_load_min", "recoil_min"} <= ends   # the case this test is about
    names = dm.metric_names(1)
    J = F.jacobian_at(dm.theta)[:, 0]
    h = 1e-2 * dm.theta[0]
    fd = (np.asarray(F(dm.theta + h)).ravel() - np.asarray(F(dm.theta - h)).ravel()) / (2 * h)
    for name in ("rear_left_load_min_N", "rear_right_load_min_N", "recoil_below"):
        i = names.index(name)
        assert J[i] == pytest.approx(fd[i], rel=2e-3), (name, J[i], fd[i])


@pytest.mark.slow
def test_peak_grid_bounds_the_located_peaks_and_is_differentiated_exactly(tmp_path):
    """The peak grid (design.peak_grid_s): each extreme's deviation from rest at every grid time.
    A sampled deviation never exceeds the located extremum and, at 0.5 ms, the governing peak
    (pitch below rest) is met to within 0.1 %; its Jacobian rows
    (the states at fixed times, through the event-time shifts before them) match central
    differences of the numeric pass."""
    path = tmp_path / "grid.yaml"
    path.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml") + "  peak_grid_s: 5.0e-4\n")
    prob = DesignProblem(load_config(path)[0])
    assert prob.grid.size == 159 and prob.grid[0] == pytest.approx(5e-4) and prob.grid[-1] < 0.08
    m = prob.baseline
    for d in ("pitch", "x"):
        dev = np.array([m[f"{d}_at_{i}"] for i in range(prob.grid.size)])
        assert dev.max() <= m[f"{d}_above"] + 1e-12 and -dev.min() <= m[f"{d}_below"] + 1e-12
    dev = np.array([m[f"pitch_at_{i}"] for i in range(prob.grid.size)])
    assert -dev.min() >= (1 - 1e-3) * m["pitch_below"]
    theta = prob.theta0
    J = prob.F.jacobian_at(theta)
    h = 1e-2 * theta[0]
    fd = (np.asarray(prob.F(theta + h)).ravel() - np.asarray(prob.F(theta - h)).ravel()) / (2 * h)
    for d in ("pitch", "x"):
        rows = [prob.names.index(f"{d}_at_{i}") for i in range(prob.grid.size)]
        size = max(m[f"{d}_above"], m[f"{d}_below"])
        e_ad, e_fd = J[rows, 0] * theta[0] / size, fd[rows] * theta[0] / size
        assert np.max(np.abs(e_ad - e_fd)) <= 1e-2 * np.max(np.abs(e_fd)) + 1e-4, d
        assert np.max(np.abs(e_fd)) > 1e-2   # the damper moves the trajectory: not zeros compared


def _grid_run(tmp_path):
    """The small elastic-mount design on the 0.5 ms peak grid at its start: (model, theta, grid,
    trajectory, its graph_inputs, its sample_plan)."""
    path = tmp_path / "grid.yaml"
    path.write_text(SMALL.format(base=ROOT / "configs" / "paper_single_15deg.yaml") + "  peak_grid_s: 5.0e-4\n")
    prob = DesignProblem(load_config(path)[0])
    model, theta, grid = prob.dm.model, prob.theta0, prob.grid
    traj = prob.F.trajectory(theta)
    return model, theta, grid, traj, model.system.graph_inputs(traj), model.system.sample_plan(traj, grid)


@pytest.mark.slow
def test_peak_grid_runs_are_the_chained_pieces_flow_map(tmp_path):
    """The graph reaches a run of equal grid intervals in one integrator call with an output at each
    grid time (HybridSystem._advance_run), not one restarted piece per interval: the same flow map,
    so its grid states equal the numeric pass's and the chained pieces' (the graph before runs,
    HybridSystem.unrolled, kept as this oracle) to the integration tolerance, and so do their
    Jacobians (measured 2026-12-23: states 5e-7 of the largest deviation, Jacobians 9e-5 of the
    largest entry; 14 integrator calls for 159 grid times)."""
    model, theta, grid, traj, (durations, fractions, names), plan = _grid_run(tmp_path)
    system = model.system
    assert system.plan_samples(plan) == grid.size
    assert sum(len(pieces) for pieces in plan) < grid.size / 4
    x0 = model.x0(theta)

    def grid_states_and_jacobian(p):
        g = system.graph(traj.structure(), names, fractions, durations, p)
        th = ca.MX.sym("theta", theta.size)
        xs = g(x0=model.x0(th), p=th, durations=durations, peak_fractions=fractions,
               sample_times=grid)["x_samples"]
        f = ca.Function("f", [th], [ca.vec(xs), ca.jtimes(ca.vec(xs), th, ca.DM.eye(theta.size))])
        return (np.asarray(v) for v in f(theta))

    x_runs, J_runs = grid_states_and_jacobian(plan)
    x_chain, J_chain = grid_states_and_jacobian(system.unrolled(plan))
    x_num = system.states_at(traj, theta, grid)
    n_x = system.n_x
    for q in ("x", "z", "pitch"):
        i = model.index(q)
        rows = np.arange(grid.size) * n_x + i
        size = np.max(np.abs(x_num[i] - np.asarray(x0).ravel()[i]))
        assert np.max(np.abs(x_runs[rows, 0] - x_num[i])) <= 5e-6 * size, q
        assert np.max(np.abs(x_runs[rows, 0] - x_chain[rows, 0])) <= 5e-6 * size, q
        scale = np.max(np.abs(J_chain[rows]))
        assert scale > 0
        assert np.max(np.abs(J_runs[rows] - J_chain[rows])) <= 1e-3 * scale, q   # measured 9e-5


@pytest.mark.slow
def test_the_numeric_grid_states_and_their_replayed_jacobian_are_the_graphs(tmp_path):
    """``states_at`` (the value of every grid output, and the states the replay graph linearizes
    each piece at) equals the graph's x_samples in every state, velocities and the weapon's
    included, to the integration tolerance; and the replay graph fed those states has the plain
    graph's Jacobian. Interpolating everywhere (the Hermite-Simpson check off) left the states
    9.7e-4 of their scale off at the carrier's impacts (measured 2026-12-24: 4e-5 with it; on a
    stiffer mount's Pareto point 0.4, and its wheel-load rows' Jacobian 25 % off, IPOPT stalling)."""
    import designopt.engine.sampling as sampling
    model, theta, grid, traj, (durations, fractions, names), plan = _grid_run(tmp_path)
    system = model.system
    th = ca.MX.sym("theta", theta.size)
    args = dict(x0=model.x0(th), p=th, durations=durations, peak_fractions=fractions, sample_times=grid)
    xs = ca.vec(system.graph(traj.structure(), names, fractions, durations, plan)(**args)["x_samples"])
    replay, tags = system.graph(traj.structure(), names, fractions, durations, plan, replay=True)
    x_nominal = ca.MX.sym("x_nominal", system.n_x, len(tags))
    xr = ca.vec(replay(**args, x_nominal=x_nominal)["x_samples"])
    x_graph, J_graph = (np.asarray(v) for v in ca.Function("f", [th], [xs, ca.jacobian(xs, th)])(theta))
    J_replay = ca.Function("r", [th, x_nominal], [ca.jacobian(xr, th)])

    def off(x_num):   # the largest state difference in units of its scale, and the replayed Jacobian
        rel = np.abs(x_graph.reshape(grid.size, system.n_x).T - x_num) / system.x_scale[:, None]
        return rel.max(), np.asarray(J_replay(theta, system.nominal_states(tags, traj, x_num)))
    checked, J_checked = off(system.states_at(traj, theta, grid))
    assert checked <= 2e-4
    # each state's sensitivity to the damper, in units of its largest along the grid
    J_graph = J_graph.reshape(grid.size, system.n_x)
    scale = np.abs(J_graph).max(axis=0)
    moved = scale > 1e-9 * scale.max()

    def error(J):
        return np.max(np.abs(J.reshape(grid.size, system.n_x) - J_graph)[:, moved] / scale[moved])
    assert error(J_checked) <= 3e-4   # measured 9.5e-5; 8.0e-4 linearized at the unchecked states
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sampling, "_HERMITE_DEFECT", np.inf)
        unchecked, J_unchecked = off(system.states_at(traj, theta, grid))
    assert unchecked > 5 * checked   # the check is what makes them agree here: not a test of a smooth run


@pytest.mark.slow
def test_peak_grid_epigraph_reaches_the_located_peak_optimum(small_optimum):
    """The same small design problem with the epigraph on the peak grid instead of on the located
    extrema: IPOPT converges to the same design, and the objective (re-evaluated on the located
    peaks) agrees to the grid's resolution. The gridded run stops at IPOPT's default tol 1e-4
    (the design to 5e-2 and the objective to 2e-3 are asked, not the reference's 1e-6: measured
    12 iterations, objective within 7e-6 of the located one, c_m 4999.95 against 5000)."""
    base, located = small_optimum
    gridded = DesignProblem(replace_path(replace_path(base, "design.peak_grid_s", 5.0e-4), "design.tol", 1.0e-4)
                            ).solve(echo=False)
    assert gridded.success, gridded.status
    assert gridded.objective == pytest.approx(located.objective, rel=2e-3)
    assert gridded.theta[0] == pytest.approx(located.theta[0], rel=5e-2)


@pytest.mark.slow
def test_peaks_reached_from_the_grid_are_the_chained_peaks_flow_map(tmp_path):
    """On the peak grid the graph reaches each located peak from the last grid state before it in
    its segment (HybridSystem.peak_starts), not along a chain from the segment's start (the graph
    before, ``peaks_from_samples`` False, kept as this oracle): the same flow map, so the peak
    states agree with the chain's and the numeric pass's to the integration tolerance, and so do
    their Jacobians; and every peak of a sampled segment is reached from a sample of its own
    segment, less than one grid interval before it."""
    model, theta, grid, traj, (durations, fractions, names), plan = _grid_run(tmp_path)
    system = model.system
    starts = system.peak_starts(traj, grid)
    seg_of = system.sample_segments(traj, grid)
    from_grid = 0
    for pk, (i, length) in zip(traj.peaks, starts):
        if i >= 0:
            from_grid += 1
            assert seg_of[i] == pk.segment and 0 <= length < 5.0e-4 + 1e-12 and grid[i] + length == pytest.approx(pk.t)
    assert from_grid >= len(traj.peaks) // 2   # the case this test is about

    def peak_states_and_jacobian(peak_starts):
        g = system.graph(traj.structure(), names, fractions, durations, plan, peak_starts)
        th = ca.MX.sym("theta", theta.size)
        xk = g(x0=model.x0(th), p=th, durations=durations, peak_fractions=fractions, sample_times=grid)["x_peaks"]
        f = ca.Function("f", [th], [ca.vec(xk), ca.jtimes(ca.vec(xk), th, ca.DM.eye(theta.size))])
        return (np.asarray(v) for v in f(theta))

    x_new, J_new = peak_states_and_jacobian(starts)
    x_chain, J_chain = peak_states_and_jacobian(None)
    x_num = traj.x_peaks()
    n_x = system.n_x
    for q in ("x", "z", "pitch", "recoil"):
        i = model.index(q)
        rows = np.arange(len(traj.peaks)) * n_x + i
        size = np.max(np.abs(x_num[i] - np.asarray(model.x0(theta)).ravel()[i]))
        assert np.max(np.abs(x_new[rows, 0] - x_num[i])) <= 1e-6 * size, q
        assert np.max(np.abs(x_new[rows, 0] - x_chain[rows, 0])) <= 1e-6 * size, q
        scale = np.max(np.abs(J_chain[rows]))
        assert scale > 0
        assert np.max(np.abs(J_new[rows] - J_chain[rows])) <= 1e-3 * scale, q
