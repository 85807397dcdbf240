"""Robust design over scenarios (design.scenarios): validation, the one-NLP worst case against the
nominal optimum by `simulate`, exact derivatives of the robust NLP, the epigraph's multipliers,
and the optimize command's scenario table."""
from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems.design import WHEEL_LOADS
from designopt.problems.design_config import check_design, scenario_config, without_scenarios
from designopt.problems.robust import RobustDesignProblem, compare_designs, scenario_norms
from designopt.problems.terms import term_value
from designopt.schema import ConfigError, replace_path

ROOT = Path(__file__).resolve().parents[1]

# The mount damper c_m trades the peak pitch (falls with c_m) against the muzzle's pointing error at
# the projectile's exit (grows with c_m: the recoil reaches the robot sooner); how much the pitch
# gains depends on the ground: on a ground 3x stiffer than the paper's the pitch falls 10 % from
# c_m = 300 to 1000 N s/m, on one 3x softer it barely moves (measured by `simulate`). Two scenarios
# that differ in ground stiffness (k_z, k_x together, as one soil). From the baseline c_m = 500 the
# soft ground's objective rises with c_m and the stiff one's falls, so the worst case has its
# minimum where the two cross (at the baseline, where both are 1 by the normalization), while
# the nominal (paper) ground's optimum lies at a higher c_m, which makes the soft case worse.
# Integrated at rtol 1e-6 (atol 1e-7), not the default 1e-8: the derivatives are checked against
# 1 % differences (whose error is far above the integrator's), the optima against one another and
# `simulate` at the same tolerance; a design evaluation costs less (on the single shot the
# Jacobian 4.3 s of CPU against 6.1 s, measured).
TINY = f"""extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}
robot:
  mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}
simulation: {{duration_s: 0.07}}
integration: {{rtol: 1.0e-6, atol: 1.0e-7}}
design:
  variables:
    - {{path: robot.mount.damping_N_s_m, lower: 100.0, upper: 5000.0}}
  weights: {{pitch: 1.0, muzzle: 0.05}}
  max_iter: 25
  tol: 1.0e-3
  scenarios:
    - {{name: soft, set: {{ground.k_z_N_m1_5: 1.5e+5, ground.k_x_N_m: 1.0e+5}}}}
    - {{name: stiff, set: {{ground.k_z_N_m1_5: 1.5e+6, ground.k_x_N_m: 9.0e+5}}}}
"""


def _config(tmp_path, text=TINY, name="tiny.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- validation (no simulation)


@pytest.mark.parametrize("scenarios, key, words", [
    ("[{name: a, set: {ground.k_zz_N_m1_5: 1.0e+5}}]", "design.scenarios[0].set.ground.k_zz_N_m1_5",
     "did you mean 'k_z_N_m1_5'"),
    ("[{name: a, set: {ground.k_z_N_m1_5: soft}}]", "design.scenarios[0].set", "a number in (0, "),
    ("[{name: a, set: {ground.k_z_N_m1_5: -1.0}}]", "design.scenarios[0].set", "ground.k_z_N_m1_5"),
    ("[{name: a, set: {}}, {name: a, set: {}}]", "design.scenarios", "distinct names"),
    ("[{name: a, set: {robot.mount.damping_N_s_m: 900.0}}]", "design.scenarios[0].set.robot.mount.damping_N_s_m",
     "design variable"),
    ("[{name: a, set: {integration.rtol: 1.0e-6}}]", "design.scenarios[0].set.integration.rtol",
     "may not change"),
    ("[{name: a, set: {ground.soil: loose_sand}}]", "design.scenarios[0].set", "null when the ground comes from soil"),
    ("[{name: 'a b', set: {}}]", "design.scenarios[0].name", "letters, digits"),
    ("[{name: a, set: {ground.k_z_N_m1_5: [1, 2]}}]", "design.scenarios[0].set.ground.k_z_N_m1_5",
     "a number, string, true/false or null"),
])
def test_bad_scenarios_are_config_errors_naming_file_key_and_value(tmp_path, scenarios, key, words):
    text = TINY.split("  scenarios:")[0] + f"  scenarios: {scenarios}\n"
    path = _config(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        cfg = load_config(path)[0]
        check_design(cfg, str(path))
    assert err.value.file == str(path) and err.value.key == key, str(err.value)
    assert words in str(err.value), str(err.value)


def test_unsupported_combinations_are_refused(tmp_path):
    """Collocation and Pareto studies with scenarios: a ConfigError saying why, not ignored."""
    from designopt.problems.pareto import check_pareto
    cfg = load_config(_config(tmp_path, TINY + "  transcription: collocation\n"))[0]
    with pytest.raises(ConfigError, match="shooting transcription only") as err:
        check_design(cfg, "f.yaml")
    assert err.value.key == "design.transcription"
    cfg = load_config(_config(tmp_path, TINY + "pareto: {objectives: [pitch, muzzle], points: 3}\n"))[0]
    with pytest.raises(ConfigError, match="not implemented") as err:
        check_pareto(cfg, "f.yaml")
    assert err.value.key == "design.scenarios"


def test_a_scenario_is_the_config_with_its_overrides_validated(tmp_path):
    """Ground, aim and rounds overrides land where they say (rounds re-bound as an integer); the
    nominal config keeps its own ground; nothing else changes."""
    text = TINY.split("  scenarios:")[0] + (
        "  scenarios:\n"
        "    - {name: soft, set: {ground.k_z_N_m1_5: 1.5e+5}}\n"
        "    - {name: burst, set: {firing.rounds: 3.0, aim.elevation_deg: 0.0, simulation.duration_s: 0.25}}\n"
        "    - {name: loam, set: {ground.k_z_N_m1_5: null, ground.c_z_N_s_m: null, ground.k_x_N_m: null,\n"
        "                          ground.c_x_N_s_m: null, ground.k_y_N_m: null, ground.c_y_N_s_m: null,\n"
        "                          ground.soil: loose_sand, ground.contact_radius_m: 0.04}}\n")
    cfg = load_config(_config(tmp_path, text))[0]
    check_design(cfg, "f.yaml")
    soft, burst, loam = (scenario_config(cfg, i) for i in range(3))
    assert soft.ground.k_z_N_m1_5 == 1.5e5 and soft.ground.k_x_N_m == cfg.ground.k_x_N_m
    assert burst.firing.rounds == 3 and isinstance(burst.firing.rounds, int)
    assert burst.aim.elevation_deg == 0.0 and burst.simulation.duration_s == 0.25 and burst.ground == cfg.ground
    assert loam.ground.soil == "loose_sand" and loam.ground.k_z_N_m1_5 is None
    assert not soft.design.scenarios and without_scenarios(cfg).ground == cfg.ground
    assert soft.robot == cfg.robot and soft.weapon == cfg.weapon


def test_the_cli_turns_a_bad_scenario_into_exit_2_without_a_traceback(tmp_path):
    text = TINY.split("  scenarios:")[0] + "  scenarios: [{name: a, set: {ground.k_z_N_m1_5: soft}}]\n"
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(_config(tmp_path, text)),
                        "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "design.scenarios[0].set" in r.stderr and "'soft'" in r.stderr
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------- the robust NLP


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    cfg = load_config(_config(tmp_path_factory.mktemp("robust")))[0]
    return RobustDesignProblem(cfg)


@pytest.mark.slow
def test_each_scenario_is_normalized_by_the_baseline_in_that_scenario(problem):
    """At the baseline design every scenario's objective is 1 (each term is 1 there, the weights
    relative), though the stiff ground's peak pitch is 28 % below the soft one's."""
    base = problem.baseline
    for name, p in problem.scenarios.items():
        assert base["scenario_objectives"][name] == pytest.approx(1.0, rel=1e-12)
        assert p.norm["pitch"] == pytest.approx(base["scenarios"][name]["pitch_peak"], rel=1e-12)
    assert base["scenarios"]["stiff"]["pitch_peak"] < 0.8 * base["scenarios"]["soft"]["pitch_peak"]
    # the nominal metrics (the config's own ground) are between the two
    assert (base["scenarios"]["stiff"]["pitch_peak"] < base["pitch_peak"] < base["scenarios"]["soft"]["pitch_peak"])


@pytest.mark.slow
def test_a_worker_rebuilds_the_problem_from_its_normalization_without_simulating(problem):
    """A multi-start worker gets ``worker_norm``: every scenario's normalization and the
    nominal's are the parent's, no baseline is measured, and the worker's objective at a design
    equals the parent's."""
    worker = RobustDesignProblem(problem.cfg, problem.worker_norm)
    assert all("baseline" not in p.__dict__ for p in [worker.nominal, *worker.scenarios.values()])
    for name, p in worker.scenarios.items():
        assert p.norm == problem.scenarios[name].norm
    assert worker.norm == problem.norm
    theta = problem.theta0 * 1.05
    assert worker.objective(worker.evaluate(theta)) == pytest.approx(problem.objective(problem.evaluate(theta)),
                                                                     rel=1e-12)


@pytest.fixture(scope="module")
def nlp_differences(problem):
    """The robust NLP's [f; g] Jacobian column of the design variable (AD, exact) and its
    central, forward and backward differences at h = 1 % (the integrator's tolerance leaves FD
    noise below that), at the start; with the row names."""
    F, n = problem.nlp_functions()
    _, _, _, extra = problem.nlp({})
    x0 = np.concatenate([problem.theta0 / problem.scale, problem.epigraph_start(problem.baseline, extra)])
    xs = ca.MX.sym("x", x0.size)
    fg = ca.vertcat(*F(xs))
    J = np.asarray(ca.Function("J", [xs], [ca.jacobian(fg, xs)])(x0))[:, 0]
    value = np.asarray(ca.Function("v", [xs], [fg])(x0)).ravel()
    h = 1e-2 * x0[0]
    xp, xm = x0.copy(), x0.copy()
    xp[0] += h; xm[0] -= h
    up, down = np.asarray(ca.vertcat(*F(xp))).ravel(), np.asarray(ca.vertcat(*F(xm))).ravel()
    names = ["f"] + [f"{name}: {row}" for name, p in problem.scenarios.items() for row in _g_rows(p)]
    names += [f"worst: {name}" for name in problem.scenarios]
    assert len(names) == value.size
    return names, value, J, (up - down) / (2 * h), (up - value) / h, (value - down) / h


def _g_rows(p):
    """Row names of a scenario's g (DesignProblem.nlp's order: peak epigraphs, wheel loads, the
    droop stops' least compressions, an elastic mount's travel from its free position both ways)."""
    rows = [f"{t}_{side}" for t in ("pitch", "x") if t in p.weights for side in ("above", "below")]
    rows += [f"muzzle_{r}" for r in range(p.rounds) if "muzzle" in p.weights]
    rows += [f"{w}_min_N" for w in WHEEL_LOADS] + [f"{c}_min_m" for c in p.dm.droop]
    return rows + (["mount_rear", "mount_front"] if p.mount_travel_limit() is not None else [])


def _close(ad, fd, scale):
    return np.abs(ad - fd) <= 3e-2 * np.abs(fd) + 1e-3 * scale


@pytest.mark.slow
def test_robust_nlp_derivatives_match_central_differences(problem, nlp_differences):
    """The robust NLP's f and g (every scenario's peak epigraphs and the worst-case rows
    J_s - t) differentiated exactly in the shared design variable, against central differences."""
    names, value, J, central, forward, backward = nlp_differences
    scale = np.max(np.abs(central))
    rows = [i for i, n in enumerate(names) if "_load_min_N" not in n]  # wheel loads: the next test
    bad = [(names[i], J[i], central[i]) for i in rows if not _close(J[i], central[i], scale)]
    print(f"\nrows {len(rows)}, largest |AD - FD| {max(abs(J[i] - central[i]) for i in rows):.3g} "
          f"of max |d/ds| {scale:.3g}")
    assert not bad, bad
    # the last rows are the worst-case epigraph J_s(s, tau_s) - t: 0 for the worst at the start
    assert np.max(value[-len(problem.scenarios):]) == pytest.approx(0.0, abs=1e-9)
    # a real sensitivity (the peaks move with c_m), not zeros compared with zeros
    assert np.max(np.abs(J[rows])) > 1e-2


@pytest.mark.slow
def test_wheel_load_minimum_derivatives_match_differences(nlp_differences):
    """The rear wheels' minimum load falls until the run's end: a boundary extremum, whose
    derivative is the state's at the (fixed) end time. (It once was the state's a fixed time after
    the settle phase's start, which moves with p: AD -0.033 against FD -0.025 on the soft ground,
    -3.8e-3 against +4.2e-3 on the stiff one; found by this test, fixed in hybrid.graph.)"""
    names, _, J, central, forward, backward = nlp_differences
    scale = np.max(np.abs(central))
    rows = [i for i, n in enumerate(names) if "_load_min_N" in n]
    # a least load is a minimum over time: where its time moves to another local minimum within
    # +-h, the central difference mixes two branches, and the exact derivative is the active
    # branch's, which the one-sided difference on that side measures. With the driven parts
    # inertial the stiff ground's front-left and rear loads sit at such a switch (2026-12-21: AD
    # -0.0238, backward -0.0233, forward -0.0214; rear AD 0.00343, backward 0.00358, forward 0.00505)
    bad = [(names[i], J[i], central[i], forward[i], backward[i]) for i in rows
           if not any(_close(J[i], fd[i], scale) for fd in (central, forward, backward))]
    assert not bad, bad


@pytest.fixture(scope="module")
def solved(problem):
    """The robust optimum (with its epigraph multipliers and t) and the nominal one. The nominal
    design problem is the robust problem's own ``nominal`` (DesignProblem(without_scenarios(cfg)),
    built and evaluated at the baseline already, since no scenario is the config's own case):
    solving it is solving the nominal problem, without a second model build."""
    robust = problem.solve(echo=False)
    multipliers = problem.epigraph_multipliers()
    t_final = problem.last_solution["x"][-1]
    nominal_problem = problem.nominal
    assert nominal_problem.cfg == without_scenarios(problem.cfg) and nominal_problem.reference is None
    assert nominal_problem.norm == {t: max(term_value(nominal_problem.baseline, t), 1e-12)
                                    for t in nominal_problem.norm}   # its own baseline's, as a fresh one's
    nominal = nominal_problem.solve(echo=False)
    return robust, multipliers, t_final, nominal


@pytest.mark.slow
def test_worst_case_epigraph_is_active_at_the_worst_scenario(problem, solved):
    """At the robust optimum t equals the worst scenario's objective, the multipliers of the
    rows J_s <= t sum to 1 (stationarity in t) and vanish for a scenario below the worst."""
    robust, lam, t_final, _ = solved
    assert robust.success and robust.feasible, robust
    metrics = problem.evaluate(robust.theta)
    objectives = metrics["scenario_objectives"]
    worst = max(objectives, key=objectives.get)
    assert t_final == pytest.approx(objectives[worst], rel=1e-3)
    assert sum(lam.values()) == pytest.approx(1.0, rel=1e-3)
    assert lam[worst] > 1e-2
    for name, value in objectives.items():
        if value < objectives[worst] * (1 - 1e-2):
            assert abs(lam[name]) < 1e-3, (name, lam)
    assert problem.worst_scenarios(metrics)[0] in objectives


@pytest.mark.slow
def test_robust_optimum_worst_case_is_no_worse_than_the_nominal_optimum_by_simulate(problem, solved):
    """Both optima re-simulated by `simulate` in every scenario: the robust design's worst case is
    no worse than the nominal-optimal design's, nor than the baseline's (a feasible point of the
    robust NLP); here the nominal optimum, tuned to the paper's ground, is worse on the soft one."""
    robust, _, _, nominal = solved
    assert nominal.success
    norms = scenario_norms(problem.baseline, problem.weights)
    cmp = compare_designs(problem.cfg, {"baseline": problem.theta0, "nominal": nominal.theta,
                                        "robust": robust.theta}, norms)["by_design"]
    print(f"\nc_m: nominal-optimal {nominal.theta[0]:.1f}, robust-optimal {robust.theta[0]:.1f} N s/m; "
          f"worst case: baseline {cmp['baseline']['worst']:.5f}, nominal-optimal {cmp['nominal']['worst']:.5f} "
          f"({cmp['nominal']['worst_scenario']}), robust-optimal {cmp['robust']['worst']:.5f} "
          f"({cmp['robust']['worst_scenario']})")
    assert cmp["baseline"]["worst"] == pytest.approx(1.0, rel=2e-3)  # simulate against the design model
    assert cmp["robust"]["worst"] <= cmp["nominal"]["worst"] * (1 + 1e-4)
    assert cmp["robust"]["worst"] <= cmp["baseline"]["worst"] * (1 + 1e-4)
    # the distinction is real: more than the 1e-3 by which simulate and the design model may differ
    assert cmp["nominal"]["worst"] > cmp["robust"]["worst"] * (1 + 2e-3)
    assert cmp["nominal"]["worst_scenario"] == "soft"
    assert not cmp["robust"]["violated"]


@pytest.mark.slow
def test_mean_mode_averages_the_scenario_objectives(problem):
    """robust: mean: the NLP's f is the average of the scenarios' objectives (no epigraph t)."""
    mean = copy.copy(problem)
    mean.mode = "mean"
    nlp, lbg, _, extra = mean.nlp({})
    assert all(name is not None for name, _ in extra) and lbg.size == problem.nlp({})[1].size - 2
    x0 = np.concatenate([problem.theta0 / problem.scale, mean.epigraph_start(problem.baseline, extra)])
    f = float(ca.Function("f", [nlp["x"]], [nlp["f"]])(x0))
    assert f == pytest.approx(np.mean(list(problem.baseline["scenario_objectives"].values())), rel=1e-9)
    assert mean.objective(problem.baseline) == pytest.approx(f, rel=1e-9)


# --------------------------------------------------------------------------- the command


@pytest.mark.slow
def test_optimize_command_writes_the_scenario_table(tmp_path):
    """`designopt optimize` with scenarios (robust: mean, 1 iteration): summary.json's scenarios
    block holds every scenario's objective for the three designs (the baseline's is the sum of
    the weights, by simulate), their worst and mean, and the worst case's improvement;
    report.md the side-by-side table; optimized.yaml is again a robust config.

    What is checked is the command's bookkeeping, not an optimum: one IPOPT iteration (robust and
    nominal) is enough for it. Two starts in two workers: the nominal problem's starts queue behind
    the robust ones in the same pool, each is reported, and its result is the one it gets solved
    alone (in this process, one start after the other)."""
    from designopt.problems.solve import optimize
    text = TINY.replace("max_iter: 25", "max_iter: 1").replace(
        "  scenarios:", "  robust: mean\n  multistart: {starts: 2, seed: 1, workers: 2}\n  scenarios:")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "optimize", str(_config(tmp_path, text)),
                        "--out", str(out), "--json"], capture_output=True, text=True, timeout=1500)
    assert r.returncode in (0, 4) and "Traceback" not in r.stderr, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert r.stderr.count("nominal problem, start") == 2 and "solving the nominal problem" not in r.stderr, r.stderr
    alone = optimize(replace_path(without_scenarios(load_config(_config(tmp_path, text))[0]),
                                  "design.multistart.workers", 1), echo=False, say=lambda *_: None)
    beside = summary["scenarios"]["nominal_optimization"]
    assert beside["objective_final"] == pytest.approx(alone.objective_final, rel=1e-9)
    assert list(beside["final"].values()) == pytest.approx(list(alone.final), rel=1e-9)
    block = summary["scenarios"]
    assert block["robust"] == "mean" and set(block["by_scenario"]) == {"soft", "stiff"}
    for name, row in block["by_scenario"].items():
        assert set(row) == {"baseline", "nominal_optimal", "robust_optimal"}
        assert row["baseline"]["objective"] == pytest.approx(1.0, rel=2e-3), name
        assert row["robust_optimal"]["metrics"]["pitch_max_rad"] > 0
    for design, agg in block["by_design"].items():
        objectives = [row[design]["objective"] for row in block["by_scenario"].values()]
        assert agg["worst"] == max(objectives) and agg["mean"] == pytest.approx(np.mean(objectives))
    nominal_worst, robust_worst = (block["by_design"][d]["worst"] for d in ("nominal_optimal", "robust_optimal"))
    assert block["worst_case_improvement_percent"] == pytest.approx(
        100 * (nominal_worst - robust_worst) / nominal_worst)
    # the robust objective is the mean of the design model's scenario objectives
    final = summary["design_metrics_final"]["scenario_objectives"]
    assert summary["objective_final"] == pytest.approx(np.mean(list(final.values())), rel=1e-9)
    assert summary["round_trip_max_relative"] <= 1e-3  # the nominal case, re-simulated
    report = (out / "report.md").read_text()
    assert "## Scenarios" in report and "| soft |" in report and "| stiff |" in report and "**worst**" in report
    # the three designs side by side in the robust optimum's worst scenario, linked from the report
    plots = block["worst_case_plots"]
    assert plots["scenario"] == block["by_design"]["robust_optimal"]["worst_scenario"]
    for name in ("worst_case_compare_dofs.png", "worst_case_compare_wheel_loads.png", "worst_case_compare_muzzle.png"):
        assert name in plots["files"] and (out / name).read_bytes()[:4] == b"\x89PNG" and f"]({name})" in report
    again = load_config(out / "optimized.yaml")[0]
    assert [s.name for s in again.design.scenarios] == ["soft", "stiff"] and again.design.robust == "mean"
    assert again.robot.mount.damping_N_s_m == pytest.approx(summary["design"]["robot.mount.damping_N_s_m"]["final"])
    assert (out / "nominal" / "ipopt.log").exists()


def test_a_report_simulates_each_distinct_run_once(monkeypatch):
    """robot_run.Simulations: the flagship's config in its own scenario (the first, with no
    overrides), the config itself without its design section (a reference that is the start) and
    the config are one simulation; another elevation, or another design value, is another."""
    from designopt.simulation import robot_run
    calls = []
    monkeypatch.setattr(robot_run, "simulate", lambda cfg: calls.append(cfg) or object())
    cfg = load_config(ROOT / "configs" / "burst3_optimize_elevations.yaml")[0]
    assert cfg.design.scenarios[0].set == {}
    sim = robot_run.Simulations()
    run = sim(cfg)
    assert sim(scenario_config(cfg, 0)) is run and sim(replace_path(cfg, "design", None)) is run
    assert len(calls) == 1
    other_aim, other_design = sim(scenario_config(cfg, 1)), sim(replace_path(cfg, "robot.tires.hertz_coefficient_N_m1_5", 2.0e7))
    assert len({id(run), id(other_aim), id(other_design)}) == 3 and len(calls) == 3
    assert calls[1].aim.elevation_deg == 0.0


@pytest.mark.slow
def test_the_report_reuses_the_reference_runs_of_the_problem(tmp_path, monkeypatch):
    """A robust problem whose reference is its start simulates the reference once per scenario
    for its normalization, into its ``simulations``, which the report takes: the baseline in every
    scenario is then not simulated again."""
    from designopt.schema import with_values
    from designopt.simulation import robot_run
    calls, real = [], robot_run.simulate
    monkeypatch.setattr(robot_run, "simulate", lambda cfg: calls.append(cfg) or real(cfg))
    cfg = load_config(_config(tmp_path, TINY + "  reference: {name: paper, set: {}}\n"))[0]
    problem = RobustDesignProblem(cfg)
    runs = len(cfg.design.scenarios) + 1   # and the nominal case (the config's own ground), no scenario here
    assert len(calls) == runs
    for i, sc in enumerate(cfg.design.scenarios):
        run = problem.simulations(with_values(scenario_config(cfg, i), problem.paths, problem.theta0))
        assert run.metrics["pitch_max_rad"] == problem.scenarios[sc.name].reference["pitch_max_rad"]
    assert problem.simulations(cfg).metrics["pitch_max_rad"] == problem.nominal.reference["pitch_max_rad"]
    assert len(calls) == runs


@pytest.mark.slow
def test_the_runs_made_while_the_nominal_problem_runs_are_the_reports(tmp_path, monkeypatch):
    """Companion.meanwhile (the robust starts done, the nominal problem's still running) simulates
    what the report will: the report's check then simulates only the nominal optimum in every
    scenario, the one design it could not know. A design that is neither the start nor the
    reference, and a check case, so that every kind of run the report makes is among them."""
    from designopt.problems.optimize import DesignProblem
    from designopt.problems.results import StartResult
    from designopt.problems.solve import Companion, _design_result
    from designopt.simulation import robot_run
    calls, real = [], robot_run.simulate
    monkeypatch.setattr(robot_run, "simulate", lambda cfg: calls.append(cfg) or real(cfg))
    text = TINY + "  reference: {name: stiff_mount, set: {robot.mount.damping_N_s_m: 2000.0}}\n" + \
        "  checks: [{name: level, set: {aim.elevation_deg: 0.0}}]\n"
    cfg = load_config(_config(tmp_path, text))[0]
    problem = RobustDesignProblem(cfg)
    def start(theta):
        return StartResult(start=problem.theta0, theta=np.array(theta, float), objective=1.0, status="Solve_Succeeded",
                           success=True, iterations=1, wall_time_s=0.0, feasible=True)
    robust = [start([800.0])]
    Companion(without_scenarios(cfg), None, "nominal problem, ", "").meanwhile(problem, robust, lambda *_: None)
    nominal_problem = DesignProblem(without_scenarios(cfg))
    nominal = _design_result(nominal_problem, [start([650.0])], None, 0.0)
    result = _design_result(problem, robust, None, 0.0, nominal)
    before = len(calls)
    result.check()
    made = calls[before:]
    assert len(made) == len(cfg.design.scenarios), [c.robot.mount.damping_N_s_m for c in made]
    assert {c.robot.mount.damping_N_s_m for c in made} == {650.0}
    assert sorted(c.ground.k_z_N_m1_5 for c in made) == [1.5e5, 1.5e6]
