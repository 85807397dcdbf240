"""Exact derivatives of robot metrics by design parameters, through the whole coupled transient."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems.design import DesignModel
from designopt.robot_run import simulate
from designopt.schema import replace_path

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["robot.suspension.front.stiffness_N_m", "robot.mount.stiffness_N_m"]


@pytest.fixture(scope="module")
def design():
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0]
    cfg = replace_path(cfg, "simulation.duration_s", 0.25)
    cfg = replace_path(cfg, "robot.mount.mode", "elastic")  # frees the recoil DOF: k_m matters
    return cfg, DesignModel.build(cfg, PATHS)


def test_design_metrics_equal_the_simulation(design):
    """The differentiable metric function reproduces what `simulate` reports."""
    cfg, dm = design
    values = dict(zip(dm.metric_names(1), np.asarray(dm.metric_function(1)(dm.theta)).ravel()))
    run = simulate(cfg)
    assert max(values["pitch_above"], values["pitch_below"]) == pytest.approx(run.metrics["pitch_max_rad"], rel=1e-3)
    assert max(values["x_above"], values["x_below"]) == pytest.approx(run.metrics["x_max_m"], rel=1e-3)
    assert values["muzzle_elevation_error_rad_0"] == pytest.approx(run.metrics["muzzle_elevation_error_rad"][0],
                                                                   rel=1e-4)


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


def test_optimize_command_reports_a_non_converged_run_and_keeps_the_last_iterate(tmp_path):
    """max_iter = 1: exit 4, the status in summary.json, the last iterate saved as a valid config,
    and a message that says what to try."""
    import json
    import subprocess
    import sys
    cfg_file = tmp_path / "opt.yaml"
    cfg_file.write_text(
        f"extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}\n"
        "robot: {mount: {mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}\n"
        "simulation: {duration_s: 0.12}\n"
        "design:\n  variables:\n    - {path: robot.mount.stiffness_N_m, lower: 5.0e+3, upper: 5.0e+5}\n"
        "  max_iter: 1\n")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(cfg_file), "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 4, r.stderr
    assert "Try more design.max_iter" in r.stderr and "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is False and summary["status"] == "Maximum_Iterations_Exceeded"
    for key in ("objective_initial", "objective_final", "iterations", "wall_time_s", "design", "metrics_initial",
                "metrics_final"):
        assert key in summary
    last = load_config(out / "optimized.yaml")[0]
    assert last.robot.mount.stiffness_N_m == pytest.approx(summary["design"]["robot.mount.stiffness_N_m"]["final"])
    assert (out / "report.md").exists() and (out / "pitch_x.png").read_bytes()[:4] == b"\x89PNG"
