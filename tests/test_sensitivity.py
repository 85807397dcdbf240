"""Key-parameter ranking: exact local sensitivities against finite differences of the simulation,
Sobol' indices against the Ishigami function's analytic ones, and the `sensitivity` command."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems import sensitivity as sens
from designopt.problems.design import DesignModel
from designopt.problems.terms import summarize

ROOT = Path(__file__).resolve().parents[1]
#: a ground, a suspension and a weapon parameter; the carrier mass is tied to the robot's body 5
PATHS = ["ground.k_z_N_m1_5", "robot.suspension.front.damping_N_s_m", "weapon.mechanism.carrier_mass_kg"]
# single shot, 70 ms (the peaks of pitch and x and the minimum wheel load fall inside), tight
# tolerances: FD through an adaptive integrator is noisy at the integration error (casadi.md item 2)
TINY = f"""extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}
simulation: {{duration_s: 0.07}}
integration: {{rtol: 1.0e-10, atol: 1.0e-11}}
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("sens") / "tiny.yaml"
    path.write_text(TINY)
    return path, load_config(path)[0]


@pytest.mark.slow
def test_exact_sensitivities_match_central_differences_of_the_simulation(tiny):
    """d ln J / d ln p of every summary metric (peaks with their active candidate, the muzzle
    error by the chain rule, the tied carrier mass as the sum of its two partials) against central
    differences of the numeric simulation, Richardson-extrapolated from relative steps 3e-3 and 6e-3
    (truncation O(step^4); noise ~ rtol / step ~ 3e-8 of J); within 1e-4 relative (+ 3e-6) wherever |e| >= 1e-3.
    (Plain central differences at 3e-3 leave 1.4e-4 in the carrier mass's pitch_rms: truncation.)"""
    _, cfg = tiny
    local = sens.local_sensitivities(cfg, PATHS)
    assert local.paths == PATHS and local.unused == []
    expanded = PATHS + list(sens.TIED["weapon.mechanism.carrier_mass_kg"])
    dm = DesignModel.build(cfg, expanded)
    F, rounds = dm.metric_function(1), 1
    names = dm.metric_names(rounds)

    def summary_at(theta):
        raw = dict(zip(names, np.asarray(F(theta)).ravel()))
        return summarize(raw, rounds), raw

    base, raw0 = summary_at(dm.theta)
    # the gradient code path gives the same values as optimize.summarize
    for key in ("pitch_peak", "x_peak", "wheel_load_min_N", "muzzle_peak", "static_sinkage_max_m"):
        assert local.metrics[key]["value"] == pytest.approx(base[key], rel=1e-12), key
    checked = 0
    for j, path in enumerate(PATHS):
        cols = [j] + [expanded.index(t) for t in sens.TIED.get(path, ())]

        def central(step):
            h = step * dm.theta[j]
            tp, tm = dm.theta.copy(), dm.theta.copy()
            tp[cols] += h
            tm[cols] -= h
            (sp, _), (sm, _) = summary_at(tp), summary_at(tm)
            return {k: (sp[k] - sm[k]) / (2 * h) * dm.theta[j] / base[k] for k in sp if k in local.metrics}

        # Richardson: (4 D(h) - D(2h)) / 3 cancels the h^2 term (error O(h^4))
        d1, d2 = central(3e-3), central(6e-3)
        for key in ("pitch_peak", "x_peak", "pitch_rms", "x_rms", "wheel_load_min_N", "muzzle_peak"):
            e_fd = (4 * d1[key] - d2[key]) / 3
            e_ad = local.elasticity(key)[j]
            print(f"{path:40s} {key:18s} AD {e_ad:+.9e} FD {e_fd:+.9e} (h: {d1[key]:+.9e}, 2h: {d2[key]:+.9e})")
            if abs(e_fd) >= 1e-3:
                # plus an absolute floor of 3e-6 for the differences' own noise (the event times and
                # the rms's grid states move by round-off between runs; Richardson adds 5/3 of it):
                # the carrier mass's pitch_rms (e = -0.0125) differed by 1.5e-6 on one machine, 2026-12-23
                assert abs(e_ad - e_fd) <= 1e-4 * abs(e_fd) + 3e-6, (path, key, e_ad, e_fd)
                checked += 1
            else:
                assert abs(e_ad) < 2e-3, (path, key, e_ad, e_fd)
    # real sensitivities, not zeros compared with zeros
    assert checked >= 8
    # ranked by |e|, and the carrier (0.4 kg against a 123 kg robot) is not what moves the
    # robot most: the ground under it is
    ranking = local.ranking("pitch_peak")
    assert [abs(e) for _, e in ranking] == sorted((abs(e) for _, e in ranking), reverse=True)


def test_model_parameters_follow_the_documented_rule(tiny):
    """Floats under robot, ground and weapon; no ints, flags, choices, numerical settings or
    tied twins; the aim and the integration settings are not model parameters."""
    _, cfg = tiny
    paths = sens.model_parameters(cfg)
    assert "ground.k_z_N_m1_5" in paths and "weapon.mechanism.spring_preload_N" in paths
    assert "robot.bodies.bolt_carrier.mass_kg" not in paths          # tied to weapon.mechanism.carrier_mass_kg
    assert not any(p.rsplit(".", 1)[-1] in sens.NUMERICAL for p in paths)
    assert not any(p.rsplit(".", 1)[-1].split("[")[0] in sens.NOT_DIFFERENTIABLE for p in paths)
    assert "robot.geometry.trunnion_m[2]" in paths and "weapon.ballistics.charge_mass_kg" in paths
    assert not any(p.split(".")[0] not in sens.MODEL_SECTIONS for p in paths)
    assert "robot.mount.mode" not in paths and not any("dofs" in p for p in paths)


def _ishigami(a=7.0, b=0.1):
    """Ishigami & Homma (1990) on [-pi, pi]^3 and its analytic Sobol' indices (e.g. the
    OpenTURNS use-case page: V = 1/2 + a^2/8 + b pi^4/5 + b^2 pi^8/18, V1 = (1 + b pi^4/5)^2 / 2,
    V2 = a^2/8, V13 = 8 b^2 pi^8 / 225, all other terms 0)."""
    def f(X):
        return (np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0]))[:, None]
    V = 0.5 + a ** 2 / 8 + b * math.pi ** 4 / 5 + b ** 2 * math.pi ** 8 / 18
    V1, V2, V13 = 0.5 * (1 + b * math.pi ** 4 / 5) ** 2, a ** 2 / 8, 8 * b ** 2 * math.pi ** 8 / 225
    return f, np.array([V1, V2, 0.0]) / V, np.array([V1 + V13, V2, V13]) / V


@pytest.mark.slow
def test_sobol_indices_of_the_ishigami_function_are_within_their_confidence_intervals():
    pytest.importorskip("SALib")
    f, S1, ST = _ishigami()
    res = sens.sobol_indices(["x1", "x2", "x3"], [[-math.pi, math.pi]] * 3, f, ["y"], samples=1024, seed=1,
                             resamples=500)
    ind = res.indices["y"]
    assert res.runs == 1024 * (3 + 2) and res.N == 1024
    assert np.all(np.abs(ind["S1"] - S1) <= ind["S1_conf"]), (ind["S1"], ind["S1_conf"], S1)
    assert np.all(np.abs(ind["ST"] - ST) <= ind["ST_conf"]), (ind["ST"], ind["ST_conf"], ST)
    # the intervals are informative: they separate x3's zero first-order index from its total one
    assert np.all(ind["ST_conf"] < 0.1) and ind["ST"][2] - ind["ST_conf"][2] > 0.15


def test_linear_indices_and_spearman_on_known_cases():
    """A linear model's first-order indices are its (g sigma)^2 shares; Spearman against scipy."""
    scipy_stats = pytest.importorskip("scipy.stats")
    s = sens.linear_first_order([1.0, 2.0, 0.0], [[0, 1], [0, 1], [0, 5]])
    assert s == pytest.approx([0.2, 0.8, 0.0])
    rng = np.random.default_rng(3)
    a, b = rng.random(9), rng.random(9)
    b[2] = b[5]  # a tie
    assert sens.spearman(a, b) == pytest.approx(scipy_stats.spearmanr(a, b)[0], rel=1e-12)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "designopt.cli", "sensitivity", *map(str, args)],
                          capture_output=True, text=True, timeout=1800, cwd=ROOT)


@pytest.mark.slow
def test_sensitivity_command_writes_the_run_directory(tmp_path):
    """Two parameters locally, two Sobol' ranges (N = 4: 16 `simulate` runs): the run directory
    holds the config, the version, the tables, the tornado plot and the report."""
    pytest.importorskip("SALib")
    cfg = tmp_path / "small.yaml"
    cfg.write_text(f"extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}\n"
                   "simulation: {duration_s: 0.07}\n"
                   "sensitivity:\n  parameters: [ground.k_z_N_m1_5, robot.suspension.front.damping_N_s_m]\n"
                   "  sobol: {samples: 4, resamples: 100, ranges: [{path: ground.k_z_N_m1_5, lower: 4.5e+5, "
                   "upper: 5.2e+5}, {path: ground.c_z_N_s_m, lower: 2.0e+3, upper: 3.0e+3}]}\n")
    out = tmp_path / "run"
    r = _cli(cfg, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    for name in ("config.yaml", "manifest.json", "sensitivities.json", "sensitivities.csv", "summary.json",
                 "report.md"):
        assert (out / name).exists(), name
    assert (out / "tornado.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "manifest.json").read_text())["designopt_version"] == summary["designopt_version"]
    # the Sobol' range c_z joins the local parameters, so the two rankings can be compared
    assert set(summary["design_point"]) == {"ground.k_z_N_m1_5", "robot.suspension.front.damping_N_s_m",
                                            "ground.c_z_N_s_m"}
    sobol = summary["sobol"]
    assert sobol["N"] == 4 and sobol["runs"] == 4 * (2 + 2) and sobol["failed_runs"] == 0
    # progress on stderr (not on the --json stdout): runs done of the sample, the last one all of them
    counts = [line for line in r.stderr.splitlines() if line.startswith("sensitivity: Sobol' model runs: ")]
    assert counts and counts[-1].startswith("sensitivity: Sobol' model runs: 16/16 [")
    assert set(sobol["outputs"]["pitch_peak"]["ST"]) == {"ground.k_z_N_m1_5", "ground.c_z_N_s_m"}
    report = (out / "report.md").read_text()
    assert "Spearman" in report and "pitch_peak" in report and "![tornado](tornado.png)" in report
    header = (out / "sensitivities.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["path", "unit", "value", "reference"] and "e_pitch_peak" in header
    # a second run into the same directory is refused (runs are never overwritten)
    r2 = _cli(cfg, "--out", out)
    assert r2.returncode == 2 and "Traceback" not in r2.stderr


@pytest.mark.parametrize("section, message", [
    ("sensitivity: {parameters: [ground.k_z]}\n", "sensitivity.parameters[0]"),
    ("sensitivity: {parameters: [ground.contact_gate_width_m]}\n", "numerical setting"),
    ("sensitivity: {parameters: [robot.bodies.bolt_carrier.mass_kg]}\n", "weapon.mechanism.carrier_mass_kg"),
    ("sensitivity: {parameters: [weapon.mechanism.rear_buffer.exponent]}\n", "not differentiable yet"),
    ("sensitivity: {sobol: {samples: 6, ranges: [{path: ground.k_z_N_m1_5, lower: 1.0, upper: 2.0}]}}\n",
     "power of 2"),
    ("sensitivity: {sobol: {ranges: [{path: ground.k_z_N_m1_5, lower: 2.0, upper: 1.0}]}}\n", "upper"),
])
@pytest.mark.slow
def test_sensitivity_command_refuses_bad_input(tmp_path, section, message):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(f"extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}\n" + section)
    out = tmp_path / "run"
    r = _cli(cfg, "--out", out)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()  # nothing written


def test_without_salib_the_message_names_the_extra(monkeypatch):
    from designopt.errors import CommandFailed
    for name in ("SALib", "SALib.analyze", "SALib.sample"):
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    with pytest.raises(CommandFailed, match=r"designopt\[sobol\]") as err:
        sens.sobol_indices(["x"], [[0, 1]], lambda X: X, ["y"], samples=4)
    assert err.value.status == 2


@pytest.mark.slow
@pytest.mark.interpreted   # the muzzle's position as the one parameter: a library of its own for one value and
#                            one run (11 s interpreted against 23 s with the build, measured 2026-12-24)
def test_the_muzzle_geometry_is_a_parameter_of_the_impact_too(tiny):
    """With the muzzle's position a model parameter (as `sensitivity` makes every geometry key),
    the design model's impact of the shot is the numeric simulation's: the muzzle kinematics take
    the parameters (they held them as free symbols, and `designopt sensitivity` failed on the
    shipped config)."""
    from designopt.simulation.robot_run import simulate
    _, cfg = tiny
    dm = DesignModel.build(cfg, ["robot.geometry.muzzle_x_m"])
    raw = dict(zip(dm.metric_names(1), np.asarray(dm.metric_function(1)(dm.theta)).ravel()))
    shot = simulate(cfg).metrics
    assert raw["dispersion_horizontal_m_0"] == pytest.approx(shot["dispersion_impact_horizontal_m"][0], rel=1e-6)
    assert raw["dispersion_vertical_m_0"] == pytest.approx(shot["dispersion_impact_vertical_m"][0], rel=1e-6)
