"""Fitting the model to measured traces: the CSV format, the states-at-given-times output of the
hybrid machinery (two integration paths agree; exact Jacobian against central differences), and a
twin experiment through `designopt calibrate` (traces simulated with known ground constants plus
seeded noise; the fit from 25 % off recovers them within their reported standard errors).

Tiny problem: the paper's experiment (single shot, 0/0 deg, rigid mount; roll locked, which it
does not excite) over 0.07 s, two ground constants, X and Z sampled at 250 Hz.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems.trace_files import Trace, read_trace
from designopt.problems.traces import Measurements, displacement_function, synthetic_trace_csv
from designopt.schema import ConfigError, replace_path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT = ROOT / "configs" / "paper_experiment_0deg.yaml"
DURATION_S = 0.07
PATHS = ["ground.k_x_N_m", "ground.k_z_N_m1_5"]
TRUTH = {"ground.k_x_N_m": 3.0e5, "ground.k_z_N_m1_5": 4.85e5}   # configs/robot_paper.yaml
START = {"ground.k_x_N_m": 2.25e5, "ground.k_z_N_m1_5": 6.06e5}   # 25 % below, 25 % above
TIMES_S = np.arange(1, 18) * 4e-3                                 # 250 Hz, 4 .. 68 ms
SIGMA = {"x": 2e-6, "z": 4e-7}                                    # m, ~1 % and ~2 % of the peaks
#: fired at 0 deg azimuth and elevation, the robot does not roll (its roll over the run: 5e-19 rad,
#: measured): locking it changes no trace and no fit, and drops a DOF from every simulation and
#: Jacobian (the twin's calibration 80 s against 269 s, measured on a loaded machine, to the same
#: fit: k_x 299192.1 and k_z 471633 against 471631, s^2 0.9076 against 0.9074, 7 iterations each)
NO_ROLL = "robot.dofs.locked=[roll]"


def _write(tmp_path, text, name="trace.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- CSV format


def test_csv_units_and_both_header_forms(tmp_path):
    path = _write(tmp_path, "# a comment line\n"
                            "t [ms], x [mm], pitch [mrad], z_um, roll_deg, muzzle_z [m]\n"
                            "1.0, 0.5, 2.0, 30, 0.1, 1e-4\n"
                            "\n"
                            "2.5, -0.25, -1.0, -4, -0.2, 0\n")
    tr = read_trace(path, time_offset_s=1e-3, duration_s=0.01)
    assert tr.times_s == pytest.approx([2e-3, 3.5e-3])   # ms, plus the offset
    assert tr.columns["x"] == pytest.approx([5e-4, -2.5e-4])
    assert tr.columns["pitch"] == pytest.approx([2e-3, -1e-3])
    assert tr.columns["z"] == pytest.approx([3e-5, -4e-6])
    assert tr.columns["roll"] == pytest.approx([math.radians(0.1), math.radians(-0.2)])
    assert tr.columns["muzzle_z"] == pytest.approx([1e-4, 0.0])
    assert tr.units == {"x": "mm", "pitch": "mrad", "z": "um", "roll": "deg", "muzzle_z": "m"}
    alt = read_trace(_write(tmp_path, "time_s,x_m\n0.001,1e-5\n", "b.csv"))
    assert alt.times_s.tolist() == [0.001] and alt.columns["x"].tolist() == [1e-5]


@pytest.mark.parametrize("text, needles", [
    ("t [s],x [furlong]\n0.01,1\n", ["line 1, column 2", "unit 'furlong' not supported for x"]),
    ("t [s],pitch [mm]\n0.01,1\n", ["line 1, column 2", "not supported for pitch (angle)"]),
    ("t [s],heave [m]\n0.01,1\n", ["line 1, column 2", "unknown quantity 'heave'"]),
    ("x [m],t [s]\n0.01,1\n", ["line 1, column 1", "the time first"]),
    ("t [s],x [m]\n0.01,1\n0.02,nan\n", ["line 3, column 2 (x [m])", "'nan'", "a finite number"]),
    ("t [s],x [m]\n0.01,1\n0.02,\n", ["line 3, column 2", "a finite number"]),
    ("t [s],x [m]\n0.02,1\n0.01,2\n", ["line 3, column 1", "strictly increasing"]),
    ("t [s],x [m]\n0.01,1\n0.02,2,3\n", ["line 3", "2 comma-separated values"]),
    ("t [s],x [m]\n0.01,1\n0.5,2\n", ["line 3, column 1", "within the simulated [0, 0.07] s"]),
    ("t [s],x [m],x [mm]\n0.01,1,2\n", ["line 1, column 3", "appears twice"]),
], ids=["unknown-unit", "length-unit-for-an-angle", "unknown-column", "time-not-first", "nan", "empty-cell",
        "non-monotonic-time", "extra-value", "time-past-the-duration", "duplicate-column"])
def test_csv_errors_name_file_line_and_value(tmp_path, text, needles):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        read_trace(path, duration_s=DURATION_S)
    message = str(err.value)
    for needle in [str(path), *needles]:
        assert needle in message, (needle, message)


# --------------------------------------------------------------------------- states at given times


@pytest.fixture(scope="module")
def tiny():
    from designopt.problems.design import DesignModel

    # x is the turret axis at ground level here (robot.dofs.translation_of), the point this twin was
    # sized on: with x at the centre of mass (4x the signal against the same 2 um of noise) the
    # first pass at tol 1e-3 left 3.16 um RMS in x and the sigma estimate missed by 58 % (measured
    # 2026-12-18); this test is of the estimator's statistics, not of the reference point
    turret = "robot.dofs.translation_of=turret_axis_at_ground"
    cfg = load_config(EXPERIMENT, [f"simulation.duration_s={DURATION_S}", turret, NO_ROLL])[0]
    return cfg, DesignModel.build(cfg, PATHS, metrics=False)


@pytest.mark.slow
def test_states_at_times_two_integrations_agree_and_the_jacobian_matches_central_differences(tiny):
    """x(t_i) from the numeric pass (dense sample + short integration) equals the differentiable
    graph's (segment start + pieces, another integration path) to the tolerance; the graph's Jacobian
    (with the event-time shifts and the rest state's rootfinder) matches central FD at h = 0.1 %.
    Times include one in the bore (0.3 ms), event-adjacent ones and the run's end."""
    cfg, dm = tiny
    times = np.array([3e-4, 5e-3, 2.0e-2, 4.0e-2, 6.6e-2, DURATION_S])
    tr = Trace("t", times, {q: np.zeros(times.size) for q in ("x", "z", "pitch", "muzzle_z")}, {})
    meas = Measurements.of([tr])
    F = displacement_function(dm, meas, 1)
    theta = dm.theta
    value = np.asarray(F(theta)).ravel()
    # the graph's own values (pieces from each segment's start) against the numeric pass's
    system, traj = dm.model.system, F.trajectory(theta)
    durations, fractions, names = system.graph_inputs(traj)
    plan = system.sample_plan(traj, times)
    assert system.plan_samples(plan) == times.size and plan[0] != ()   # a sample in the first segment
    g = system.graph(traj.structure(), names, fractions, durations, sample_plan=plan)
    x_graph = np.asarray(g(x0=dm.model.x0(theta), p=theta, durations=durations, peak_fractions=fractions,
                           sample_times=times)["x_samples"])
    x_num = system.states_at(traj, theta, times)
    for q in ("x", "z", "pitch"):
        row = dm.model.index(q)
        scale = np.max(np.abs(x_num[row] - x_num[row, 0])) + 1e-12
        assert np.max(np.abs(x_graph[row] - x_num[row])) <= 1e-4 * scale, q
    assert np.max(np.abs(x_graph[0] - times)) < 1e-10   # time is a state: the samples sit at the t_i
    # the displacement of x at the run's end equals the end state of the numeric pass
    assert value[times.size - 1] == pytest.approx(traj.x_final[dm.model.index("x")] - np.asarray(
        dm.model.x0(theta)).ravel()[dm.model.index("x")], rel=1e-6, abs=1e-12)
    J = F.jacobian_at(theta)
    for j in range(len(PATHS)):
        h = 1e-3 * theta[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        fd = (np.asarray(F(tp)).ravel() - np.asarray(F(tm)).ravel()) / (2 * h)
        for c in range(len(meas.columns)):
            rows = meas.column == c
            size = np.max(np.abs(fd[rows]))
            assert size > 0, (PATHS[j], meas.columns[c])
            assert np.max(np.abs(J[rows, j] - fd[rows])) <= 2e-2 * size, (PATHS[j], meas.columns[c], J[rows, j],
                                                                          fd[rows])
    # both constants matter for the fit: sensitivities of x to k_x and of z to k_z are real
    elasticity = np.abs(J * theta[None, :])
    x_rows, z_rows = meas.column == 0, meas.column == 1
    assert elasticity[x_rows, 0].max() > 0.1 * np.abs(value[x_rows]).max()
    assert elasticity[z_rows, 1].max() > 0.1 * np.abs(value[z_rows]).max()


# --------------------------------------------------------------------------- twin experiment (CLI)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """The trace simulated at TRUTH plus seeded noise, the fit started 25 % off, through the CLI."""
    from designopt.cli import main
    work = tmp_path_factory.mktemp("twin")
    # x is the turret axis at ground level here (robot.dofs.translation_of), the point this twin was
    # sized on: with x at the centre of mass (4x the signal against the same 2 um of noise) the
    # first pass at tol 1e-3 left 3.16 um RMS in x and the sigma estimate missed by 58 % (measured
    # 2026-12-18); this test is of the estimator's statistics, not of the reference point
    turret = "robot.dofs.translation_of=turret_axis_at_ground"
    cfg = load_config(EXPERIMENT, [f"simulation.duration_s={DURATION_S}", turret, NO_ROLL])[0]
    for path, value in TRUTH.items():
        cfg = replace_path(cfg, path, value)
    text = synthetic_trace_csv(cfg, TIMES_S, SIGMA, seed=7, units={"x": "mm", "z": "um"}, note="tests/test_trace_fit.py")
    (work / "xz.csv").write_text(text)
    config = work / "fit.yaml"
    config.write_text(
        f"extends: {EXPERIMENT}\n"
        f"simulation: {{duration_s: {DURATION_S}}}\n"
        "robot: {dofs: {translation_of: turret_axis_at_ground, locked: [roll]}}\n"   # NO_ROLL
        f"ground: {{k_x_N_m: {START['ground.k_x_N_m']:.6e}, k_z_N_m1_5: {START['ground.k_z_N_m1_5']:.6e}}}\n"
        "calibration:\n"
        "  parameters:\n"
        "    - {path: ground.k_x_N_m, lower: 5.0e+4, upper: 2.0e+6}\n"
        "    - {path: ground.k_z_N_m1_5, lower: 1.0e+5, upper: 3.0e+6}\n"
        "  traces:\n"
        "    - {file: xz.csv, sigma: {z: 4.0e-7}}\n"   # x's sigma estimated from its residual
        "  max_iter: 30\n"
        "  tol: 1.0e-3\n")
    out = work / "run"
    # compiled, as `designopt calibrate` runs by default (into the suite's shared library cache); the
    # assertions are statistical, not bit-for-bit
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DESIGNOPT_COMPILE", "1")
        status = main(["calibrate", str(config), "--out", str(out), "--json"])
    return status, out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_twin_experiment_recovers_the_ground_constants_within_their_standard_errors(twin):
    status, out, s = twin
    assert status == 0 and s["success"], s["status"]
    for path, truth in TRUTH.items():
        p = s["parameters"][path]
        se = p["standard_error"]
        assert 1e-4 * truth < se < 0.1 * truth, (path, se)        # sane: neither zero nor the whole value
        assert abs(p["final"] - truth) <= 3 * se, (path, p["final"], truth, se)
        assert abs(p["initial"] - truth) > 10 * se                  # the start was far off, in these units
    # sigma the noise's (given, or estimated): the reduced chi-square is about 1 (32 dof: 0.45 .. 1.75 at 98 %)
    assert 0.4 < s["s2"] < 1.8, s["s2"]
    # z's sigma given; x's estimated (a first fit, its residual RMS, a second fit): near the true noise
    assert s["passes"] == 2
    assert s["columns"]["xz.csv:z"]["sigma_source"] == "given"
    assert s["columns"]["xz.csv:x"]["sigma_source"] == "estimated"
    assert s["columns"]["xz.csv:x"]["sigma_SI"] == pytest.approx(SIGMA["x"], rel=0.4)
    for label, col in s["columns"].items():
        assert col["residual_rms_SI"] < col["residual_rms_initial_SI"], label
        assert col["residual_rms_SI"] == pytest.approx(col["sigma_SI"], rel=0.5), label   # down to the noise
    # 25 % off in k_x is 25 sigma in x; in z the start is within 2 sigma of the noise
    assert s["columns"]["xz.csv:x"]["residual_rms_SI"] < 0.1 * s["columns"]["xz.csv:x"]["residual_rms_initial_SI"]
    corr = np.array(s["correlation"])
    assert np.allclose(np.diag(corr), 1.0) and np.all(np.abs(corr) <= 1 + 1e-12)


@pytest.mark.slow
def test_calibrate_with_traces_writes_its_run_directory(twin):
    status, out, s = twin
    for name in ("config.yaml", "config_original.yaml", "manifest.json", "summary.json", "report.md", "fit.csv",
                 "calibrated.yaml", "ipopt.log", "traces/0_xz.csv", "history.csv", "history_pass2.csv",
                 "convergence.png", "convergence_pass2.png"):
        assert (out / name).is_file(), name
    # each pass's iterations: a row per IPOPT iteration, the second pass starting where the first ended
    import csv
    passes = [list(csv.DictReader((out / name).read_text().splitlines())) for name in ("history.csv",
                                                                                        "history_pass2.csv")]
    assert sum(len(rows) - 1 for rows in passes) == s["iterations"]
    for path in TRUTH:
        assert float(passes[1][0][path]) == pytest.approx(float(passes[0][-1][path]), rel=1e-12)
        assert float(passes[1][-1][path]) == pytest.approx(s["parameters"][path]["final"], rel=1e-9)
    assert (out / "trace_fit.png").read_bytes()[:4] == b"\x89PNG"
    assert "SYNTHETIC" in (out / "traces/0_xz.csv").read_text()
    report = (out / "report.md").read_text()
    assert "ground.k_x_N_m" in report and "Correlation matrix" in report and "standard error" in report
    # calibrated.yaml: a complete config at the fitted values whose trace refers to the run's copy
    cal = load_config(out / "calibrated.yaml")[0]
    assert cal.ground.k_x_N_m == pytest.approx(s["parameters"]["ground.k_x_N_m"]["final"])
    assert cal.ground.k_z_N_m1_5 == pytest.approx(s["parameters"]["ground.k_z_N_m1_5"]["final"])
    from designopt.problems.trace_files import load_traces
    assert load_traces(cal, out / "calibrated.yaml")[0].columns.keys() == {"x", "z"}
    rows = np.loadtxt(out / "fit.csv", delimiter=",", skiprows=1)
    assert rows.shape == (2 * TIMES_S.size, 6)


# --------------------------------------------------------------------------- bad config input (CLI)


@pytest.mark.parametrize("csv, extra, needles", [
    ("t [s],x [mm]\n0.01,1\n0.09,2\n", "", ["line 3, column 1", "within the simulated [0, 0.07] s"]),
    ("t [s],x [mm]\n0.01,1\n", "sigma: {z: 1.0e-6}", ["calibration.traces[0].sigma.z", "a column of"]),
    ("t [s],recoil [mm]\n0.01,1\n", "", ["column recoil", "not a free coordinate"]),
], ids=["time-past-the-duration", "sigma-of-a-missing-column", "locked-coordinate"])
def test_calibrate_rejects_bad_traces_with_exit_2_and_writes_nothing(tmp_path, capsys, csv, extra, needles):
    from designopt.cli import main
    (tmp_path / "t.csv").write_text(csv)
    config = tmp_path / "bad.yaml"
    config.write_text(f"extends: {EXPERIMENT}\nsimulation: {{duration_s: {DURATION_S}}}\n"
                      "calibration:\n  parameters:\n    - {path: ground.k_x_N_m, lower: 1.0e+4, upper: 1.0e+7}\n"
                      f"  traces:\n    - {{file: t.csv{', ' + extra if extra else ''}}}\n")
    out = tmp_path / "run"
    assert main(["calibrate", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and not out.exists()
    for needle in needles:
        assert needle in err, (needle, err)
