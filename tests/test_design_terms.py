"""The design terms (designopt/design_terms.py): each record is what the schema, the design model,
the NLPs and `simulate` agree on; the peak-heave term `z`, added as one record, is optimized and
reproduced by `simulate` like the paper's pitch and x."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.design_terms import TERMS
from designopt.problems.design_config import check_design
from designopt.problems.optimize import DesignProblem
from designopt.problems.terms import metric_unit, simulated_term
from designopt.schema import ConfigError, replace_path
from designopt.simulation.robot_run import simulate

ROOT = Path(__file__).resolve().parents[1]

#: one shot on an elastic mount, 80 ms, the rear spring as the design variable (the flagship's range:
#: 1.55e6 N/m x/ 2; the elasticity of peak heave to it is about -0.5, of the front dampers 3e-4)
HEAVE = ("extends: {base}\n"
         "robot: {{mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}}}\n"
         "simulation: {{duration_s: 0.08}}\n"
         # rtol 1e-7: at 1e-6 the constraints' integration noise (~1e-6) reached IPOPT's tol 1e-6,
         # and which path IPOPT took near the bound then depended on round-off (after b0c465b changed
         # the located peaks at that level, the line search failed 2e-6 infeasible: Infeasible_Problem_Detected)
         "integration: {{rtol: 1.0e-7, atol: 1.0e-8}}\n"
         "design:\n  variables:\n    - {{path: robot.suspension.rear.stiffness_N_m, lower: 7.75e+5, upper: 3.1e+6}}\n"
         "  weights: {{z: 1.0}}\n  tol: 1.0e-6\n")


def _heave_config(tmp_path):
    path = tmp_path / "heave.yaml"
    path.write_text(HEAVE.format(base=ROOT / "configs" / "paper_single_15deg.yaml"))
    return load_config(path)[0]


def test_every_term_is_measured_by_simulate_in_its_unit(tmp_path):
    """A burst of two on an elastic mount has every term: `simulate` gives each a finite,
    non-negative value, and the design summary's key of each names the record's unit."""
    cfg = _heave_config(tmp_path)
    cfg = replace_path(replace_path(cfg, "firing.rounds", 2), "simulation.duration_s", 0.2)
    metrics = simulate(cfg).metrics
    for name, term in TERMS.items():
        value = simulated_term(metrics, name)
        assert value is not None and math.isfinite(value) and value >= 0, (name, value)
        assert metric_unit(term.summary_key) == term.unit, name
    # heave is a real motion of this shot, not a zero: the deck bounces by micrometres at least
    assert metrics["z_max_m"] > 1e-6


def test_a_term_of_a_locked_coordinate_is_refused_by_name(tmp_path):
    cfg = replace_path(_heave_config(tmp_path), "robot.dofs.locked", ("z",))
    with pytest.raises(ConfigError) as err:
        check_design(cfg, "heave.yaml")
    assert err.value.key == "design.weights" and err.value.value == "z"
    assert "locks" in str(err.value) and "z" in str(err.value)


def test_an_unknown_term_is_refused_with_the_terms_listed(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(HEAVE.format(base=ROOT / "configs" / "paper_single_15deg.yaml").replace("{z: 1.0}", "{heave: 1.0}"))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert "heave" in str(err.value) and ", z," in str(err.value)


@pytest.mark.slow
def test_the_heave_term_is_optimized_exactly_and_reproduced_by_simulate(tmp_path):
    """z: the design model tracks its located extremes, its derivative matches central
    differences, IPOPT lowers it, and `simulate` of the optimum gives the same peak (0.1 %)."""
    cfg = _heave_config(tmp_path)
    problem = DesignProblem(cfg)
    assert "z" in problem.dm.extremes
    assert problem.baseline["z_peak"] == pytest.approx(simulate(cfg).metrics["z_max_m"], rel=1e-3)
    assert problem.objective(problem.baseline) == pytest.approx(1.0)
    # exact derivative of the larger extreme against central differences at 1 %
    F, theta = problem.F, problem.theta0
    side = max(("z_above", "z_below"), key=lambda n: problem.baseline[n])
    row = problem.names.index(side)
    h = 1e-2 * theta[0]
    fd = (float(np.asarray(F(theta + h))[row, 0]) - float(np.asarray(F(theta - h))[row, 0])) / (2 * h)
    ad = float(F.jacobian_at(theta)[row, 0])
    assert abs(ad * theta[0] / problem.baseline[side]) > 1e-3   # the spring matters to heave
    assert ad == pytest.approx(fd, rel=2e-2)
    result = problem.solve(echo=False)
    assert result.success and result.feasible, result.status
    assert result.objective < 1.0
    optimum = simulate(replace_path(cfg, "robot.suspension.rear.stiffness_N_m", float(result.theta[0]))).metrics
    assert problem.evaluate(result.theta)["z_peak"] == pytest.approx(optimum["z_max_m"], rel=1e-3)
