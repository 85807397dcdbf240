"""A design judged as an engineer would (issue 13): against a reference design (design.reference,
the paper's rigid-mount robot in the flagship), with the mount's travel measured from its free
position (the sag under gravity included) and its stops never engaged.

References: `simulate` of the reference config (an independent run of the full model), the
static sag of a spring-mounted gun along an inclined bore, and the design model's own
metrics against `simulate`'s (two methods).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config, reference_config
from designopt.problems.optimize import DesignProblem
from designopt.problems.terms import simulated_objective
from designopt.simulation.robot_run import simulate

ROOT = Path(__file__).resolve().parents[1]
#: a single shot on an elastic mount, 0.08 s (its cycle closes at 0.068 s); 2 rounds: the mount's return
SMALL = ("extends: {base}\n"
         "robot: {{mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}}}\n"
         "simulation: {{duration_s: {duration}}}\n"
         "firing: {{rounds: {rounds}}}\n"
         "design:\n"
         "  variables:\n    - {{path: robot.mount.damping_N_s_m, lower: 50.0, upper: 5000.0}}\n"
         "  weights: {{pitch: 3.0, x: 1.0}}\n"
         "  reference: {{name: paper, set: {{robot.mount.mode: rigid}}}}\n")


def small_config(tmp_path, rounds=1, duration=0.08, extra=""):
    path = tmp_path / f"small_{rounds}.yaml"
    path.write_text(SMALL.format(base=ROOT / "configs" / "paper_burst3_15deg.yaml", rounds=rounds,
                                 duration=duration) + extra)
    return path


def test_reference_config_is_the_config_with_its_set_and_no_design(tmp_path):
    cfg = load_config(small_config(tmp_path))[0]
    ref = reference_config(cfg)
    assert ref.robot.mount.mode == "rigid" and ref.design is None
    assert ref.robot.suspension == cfg.robot.suspension and ref.aim == cfg.aim and ref.firing == cfg.firing


def test_a_bad_reference_key_is_a_config_error_naming_it(tmp_path):
    path = small_config(tmp_path).read_text().replace("robot.mount.mode: rigid", "robot.mount.modes: rigid")
    (tmp_path / "bad.yaml").write_text(path)
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(tmp_path / "bad.yaml"),
                        "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "design.reference.set.robot.mount.modes" in r.stderr and "reference 'paper'" in r.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("reference, labels", [
    ("  reference: {name: paper, set: {robot.mount.mode: rigid}}\n", ["paper", "start", "optimum"]),
    ("  reference: {name: paper, set: {}}\n", ["start = paper", "optimum"]),
    ("", ["start", "optimum"]),
], ids=["other-design", "the-start", "none"])
def test_comparison_plots_draw_the_reference_design_beside_start_and_optimum(tmp_path, reference, labels):
    """compare_*.png draw the reference design (design.reference, simulated for them) first, then the
    start and the optimum; a reference that is the start is drawn once, labelled as both."""
    from types import SimpleNamespace

    from designopt.problems import design_result
    text = small_config(tmp_path).read_text().replace("  reference: {name: paper, set: {robot.mount.mode: rigid}}\n",
                                                      reference)
    (tmp_path / "ref.yaml").write_text(text)
    cfg = load_config(tmp_path / "ref.yaml")[0]
    simulated = []
    result = SimpleNamespace(initial=[500.0], config=lambda c, theta=None: c,   # the start: the config's values
                             simulations=lambda c: simulated.append(c) or "reference run")
    runs = design_result.compared_runs(cfg, result, "start run", "optimum run")
    assert list(runs) == labels
    assert list(runs.values())[-2:] == ["start run", "optimum run"]
    if labels[0] == "paper":
        (ref,) = simulated
        assert ref.robot.mount.mode == "rigid" and runs["paper"] == "reference run"
    else:
        assert simulated == []


@pytest.fixture(scope="module")
def two_rounds(tmp_path_factory):
    cfg = load_config(small_config(tmp_path_factory.mktemp("ref"), rounds=2, duration=0.15))[0]
    return cfg, DesignProblem(cfg)


@pytest.mark.slow
def test_the_objective_is_normalized_by_the_reference_design_simulated(two_rounds):
    """Each term's normalization is `simulate`'s value of the rigid-mount reference; the weights
    are relative (3:1 is 0.75:0.25), so the reference's objective is 1, and the start's objective
    from the design model equals the one from `simulate` of the start (two methods, 1e-3)."""
    cfg, problem = two_rounds
    ref = simulate(reference_config(cfg)).metrics
    assert problem.norm["pitch"] == pytest.approx(ref["pitch_max_rad"], rel=1e-12)
    assert problem.norm["x"] == pytest.approx(ref["x_max_m"], rel=1e-12)
    assert problem.norm["muzzle"] == pytest.approx(max(ref["muzzle_error_rad"]), rel=1e-12)
    assert problem.weights == pytest.approx({"pitch": 0.75, "x": 0.25})
    assert simulated_objective(ref, problem.weights, problem.norm) == pytest.approx(1.0, rel=1e-12)
    start = simulate(cfg).metrics
    assert problem.objective(problem.baseline) == pytest.approx(
        simulated_objective(start, problem.weights, problem.norm), rel=1e-3)
    # the rigid reference has no recoil: that term keeps the start's value
    assert problem.norm["recoil_travel"] == pytest.approx(problem.baseline["recoil_travel_m"], rel=1e-12)


@pytest.mark.slow
def test_mount_travel_is_measured_from_the_free_position_with_the_sag(two_rounds):
    """At rest the spring carries the gun's and carrier's weight along the bore: recoil_rest =
    (m_gun + m_carrier) g sin(elevation of the bore at rest) / k_m (the carrier's return spring
    passes its share to the gun body; 1 %: the robot's pitch at rest tilts the bore). The travel from
    the free position is rest + the peak from rest, and equals `simulate`'s largest |recoil| and its
    recoil off rest at the next ignition (1e-4)."""
    cfg, problem = two_rounds
    m = problem.baseline
    b, g = cfg.robot.bodies, cfg.robot.gravity_m_s2
    sag = (b.gun_body.mass_kg + b.bolt_carrier.mass_kg) * g * math.sin(math.radians(cfg.aim.elevation_deg)) \
        / cfg.robot.mount.stiffness_N_m
    assert m["recoil_rest_m"] == pytest.approx(sag, rel=1e-2)
    assert m["mount_travel_m"] == pytest.approx(m["recoil_rest_m"] + max(m["recoil_above"], m["recoil_below"]
                                                                         - 2 * m["recoil_rest_m"]), rel=1e-12)
    run = simulate(cfg).metrics
    assert m["mount_travel_m"] == pytest.approx(run["mount_travel_max_m"], rel=1e-4)
    assert len(run["recoil_at_next_round_m"]) == 1
    assert m["recoil_at_next_round_m_0"] == pytest.approx(run["recoil_at_next_round_m"][0], rel=1e-4, abs=1e-9)
    assert m["mount_return_m"] == pytest.approx(abs(run["recoil_at_next_round_m"][0]), rel=1e-4, abs=1e-9)


@pytest.mark.slow
def test_droop_stop_margin_is_the_least_unit_compression_of_simulate(two_rounds):
    """Each unit with a hub mass has a droop stop at its free length: the design model's least
    compression (located minima) equals the least of `simulate`'s compression signals over its
    samples and located rows (1e-3 relative: the samples may pass beside the minimum), and at the
    paper's start every unit stays compressed."""
    cfg, problem = two_rounds
    m = problem.baseline
    run = simulate(cfg)
    sig = dict(zip(run.model.signal_names, run.signals))
    least = min(float(np.min(sig[f"{u}_compression"])) for u in ("front_left", "front_right", "rear"))
    assert problem.dm.droop == ("front_left_compression", "front_right_compression", "rear_compression")
    assert m["suspension_compression_min_m"] == pytest.approx(least, rel=1e-3)
    assert m["suspension_compression_min_m"] > 0
    assert not any(c["stop"].endswith("droop_stop") for c in run.metrics["stop_contacts"])


@pytest.mark.slow
def test_optimize_keeps_the_mount_within_its_travel_limit_and_reports_the_reference(tmp_path):
    """The muzzle error of a single shot wants a soft mount: without a limit this problem ends at
    k_m = 7.1e3 N/m and 11.5 mm of travel, just inside the stops (measured, 15 iterations). With
    3 mm, below the start's 4.27 mm from the free position, the optimum meets it by `simulate`; and
    summary.json and report.md set the reference beside the start and the optimum.

    Integrated at rtol 1e-6 (atol 1e-7), not the default 1e-8: the optimum is checked against the
    limit by `simulate` and the round trip compares the design model with `simulate`, each pair
    at the same tolerance, and every design evaluation costs less."""
    text = small_config(tmp_path).read_text()
    text = text.replace("robot.mount.damping_N_s_m, lower: 50.0, upper: 5000.0",
                        "robot.mount.stiffness_N_m, lower: 5.0e+3, upper: 5.0e+5")
    text = text.replace("weights: {pitch: 3.0, x: 1.0}", "weights: {muzzle: 1.0}")
    path = tmp_path / "limited.yaml"
    path.write_text(text + "  constraints: {mount_travel_max_m: 0.003}\n  max_iter: 25\n"
                    "  checks: [{name: steep, set: {aim.elevation_deg: 60.0}}]\n"
                    "integration: {rtol: 1.0e-6, atol: 1.0e-7}\n")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(path), "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=900)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics_initial"]["mount_travel_max_m"] > 0.004
    assert summary["metrics_final"]["mount_travel_max_m"] <= 0.003 * (1 + 1e-4), r.stderr[-2000:]
    assert summary["round_trip"]["mount_travel_m"]["relative"] < 1e-4
    ref = summary["reference"]
    assert ref["name"] == "paper" and ref["set"] == {"robot.mount.mode": "rigid"}
    assert ref["objective"] == pytest.approx(1.0, rel=1e-12)
    assert max(ref["metrics"]["muzzle_error_rad"]) == pytest.approx(summary["objective_normalization"]["muzzle"],
                                                                    rel=1e-12)
    # the check case: every design re-simulated at 60 deg, where the sag along the bore is larger
    steep = summary["checks"]["steep"]
    assert set(steep) == {"reference", "start", "optimized"}
    assert steep["optimized"]["mount_travel_max_m"] > summary["metrics_final"]["mount_travel_max_m"]
    assert "mount_travel_max_m" not in steep["reference"] and "violations" not in steep["reference"]
    report = (out / "report.md").read_text()
    assert "## Check cases" in report and "| steep | stop contacts |" in report
    assert "| metric | reference | start | optimized | optimized vs reference |" in report
    # report.md opens with that side-by-side table, in engineering units, before the design and the objective
    assert report.index("## Side by side") < report.index("| metric | reference |") < report.index("## Design")
    travel = summary["metrics_final"]["mount_travel_max_m"]
    assert f"| mount_travel_max [mm] | - | {1e3 * summary['metrics_initial']['mount_travel_max_m']:.6g} | {1e3 * travel:.6g} |" in report
    assert "the reference design: 1)" in report
