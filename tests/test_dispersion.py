"""Shot dispersion on the target (designopt.model.dispersion): the flat-fire geometry against hand
formulas and limits, and the group metrics of a 2-round burst through `simulate` and through the
design model's exact Jacobian."""
from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.model import dispersion
from designopt.problems.design import DesignModel
from designopt.problems.design_config import check_design
from designopt.problems.optimize import DesignProblem
from designopt.problems.terms import SIMULATED_TERM, simulated_objective, summarize, term_value
from designopt.schema import ConfigError, replace_path
from designopt.simulation.robot_run import simulate

ROOT = Path(__file__).resolve().parents[1]
R, G, V0 = 100.0, 9.81, 866.0
EL0, AZ0 = math.radians(15.0), math.radians(15.0)


def direction(el, az):
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


E0 = direction(EL0, AZ0)
M0 = np.array([0.3, 0.1, 0.6])
H_AXIS, U_AXIS = (np.array(v, dtype=float) for v in dispersion.sight_frame(E0))


# --------------------------------------------------------------------------- the geometry


def test_sight_frame_is_orthonormal_horizontal_left_and_up():
    assert np.allclose([H_AXIS @ H_AXIS, U_AXIS @ U_AXIS, H_AXIS @ U_AXIS, H_AXIS @ E0, U_AXIS @ E0],
                       [1, 1, 0, 0, 0], atol=1e-15)
    assert H_AXIS[2] == 0 and U_AXIS[2] == pytest.approx(math.cos(EL0), rel=1e-15)
    # left of the line of sight is a positive azimuth (a turn about +Z0)
    assert H_AXIS @ (direction(EL0, AZ0 + 1e-3) - E0) > 0


def test_constant_elevation_error_lands_R_tan_above_the_aim_point():
    """A barrel raised by del_el at exit (no other motion): R tan(del_el) without gravity; with it,
    less the extra drop of the longer flight t = R / (v0 cos del_el)."""
    for d_el in (1e-4, 2e-3, -5e-3):
        e = direction(EL0 + d_el, AZ0)
        h0, v0 = dispersion.impact_point(M0, E0, M0, e, np.zeros(3), V0, R, 0.0)
        assert h0 == pytest.approx(0.0, abs=1e-14)
        assert v0 == pytest.approx(R * math.tan(d_el), rel=1e-12)
        _, vg = dispersion.impact_point(M0, E0, M0, e, np.zeros(3), V0, R, G)
        drop = G * math.cos(EL0) * R ** 2 * math.tan(d_el) ** 2 / (2 * V0 ** 2)
        assert vg == pytest.approx(R * math.tan(d_el) - drop, rel=1e-12)


def test_constant_azimuth_error_lands_to_the_side():
    """An azimuth error del_az (a turn about the vertical): at zero elevation R tan(del_az) to the
    left; at el0 the plane's geometry gives R cos(el0) sin(del_az) / (cos^2(el0) cos(del_az) + sin^2(el0))."""
    d_az = 3e-3
    e0_flat = direction(0.0, AZ0)
    h, v = dispersion.impact_point(M0, e0_flat, M0, direction(0.0, AZ0 + d_az), np.zeros(3), V0, R, 0.0)
    assert h == pytest.approx(R * math.tan(d_az), rel=1e-12) and v == pytest.approx(0.0, abs=1e-14)
    h, _ = dispersion.impact_point(M0, E0, M0, direction(EL0, AZ0 + d_az), np.zeros(3), V0, R, 0.0)
    c, s = math.cos(EL0), math.sin(EL0)
    assert h == pytest.approx(R * c * math.sin(d_az) / (c ** 2 * math.cos(d_az) + s ** 2), rel=1e-12)


def test_jump_from_the_muzzle_velocity_and_the_drop_of_a_slower_round():
    """Muzzle velocity w = w_h h + w_u u + w_a e0 at exit, barrel on the line of sight: the round
    flies along v0 e0 + w, t = R / (v0 + w_a): H = R w_h / (v0 + w_a) (the jump w_h / v0 to first
    order), V = R w_u / (v0 + w_a) less the extra drop g u_z (t^2 - (R / v0)^2) / 2."""
    w_h, w_u, w_a = 0.05, -0.12, -1.5   # m/s; w_a < 0: the gun recoiling
    w = w_h * H_AXIS + w_u * U_AXIS + w_a * E0
    h, v = dispersion.impact_point(M0, E0, M0, E0, w, V0, R, G)
    t, t_ref = R / (V0 + w_a), R / V0
    assert h == pytest.approx(R * w_h / (V0 + w_a), rel=1e-12)
    assert v == pytest.approx(R * w_u / (V0 + w_a) - G * math.cos(EL0) * (t ** 2 - t_ref ** 2) / 2, rel=1e-12)
    # to first order: the jump angle w_h / v0 times R (0.17 % off at w_a / v0 = -0.17 %)
    assert h == pytest.approx(R * w_h / V0, rel=2.5e-3)


def test_muzzle_displacement_carries_over_to_the_target():
    """A muzzle moved by d_h h + d_u u + d_a e0, barrel on the line of sight, no velocity: the round
    lands (d_h, d_u) from the aim point, d_u less the drop difference of its (R - d_a) flight."""
    d_h, d_u, d_a = 2e-4, -3e-4, -5e-3
    m = M0 + d_h * H_AXIS + d_u * U_AXIS + d_a * E0
    h, v = dispersion.impact_point(M0, E0, m, E0, np.zeros(3), V0, R, G)
    assert h == pytest.approx(d_h, rel=1e-9)
    assert v == pytest.approx(d_u - G * math.cos(EL0) * ((R - d_a) ** 2 - R ** 2) / (2 * V0 ** 2), rel=1e-9)


def test_the_geometry_is_the_same_on_casadi_symbols():
    """One piece of code for `simulate` (floats) and the design model (expressions)."""
    x = ca.SX.sym("x", 13)
    expr = dispersion.impact_point(x[0:3], E0, x[3:6], x[6:9] / ca.norm_2(x[6:9]), x[9:12], x[12], R, G)
    f = ca.Function("f", [x], [ca.vertcat(*expr)])
    rng = np.random.default_rng(1)
    m = M0 + 1e-3 * rng.standard_normal(3)
    e = E0 + 1e-3 * rng.standard_normal(3)
    w = 0.1 * rng.standard_normal(3)
    ref = dispersion.impact_point(M0, E0, m, e / np.linalg.norm(e), w, 850.0, R, G)
    assert np.allclose(np.asarray(f(np.concatenate([M0, m, e, w, [850.0]]))).ravel(), ref, rtol=1e-13, atol=1e-16)


def test_pointing_error_is_the_angle_between_the_bore_lines():
    """The muzzle pointing error from |e - e0|: the arccos of e . e0, the haversine formula in
    (del_el, del_az), and NOT hypot(del_el, del_az), whose azimuth part is 1 / cos(el0) too big."""
    rng = np.random.default_rng(3)
    for el0 in (0.0, math.radians(15.0), math.radians(60.0)):
        e0 = direction(el0, AZ0)
        for d_el, d_az in rng.normal(0.0, 5e-3, (5, 2)):
            e = direction(el0 + d_el, AZ0 + d_az)
            hav = dispersion.pointing_haversine(e, e0)
            theta = dispersion.pointing_error(hav)
            # arccos loses digits near 0: compare with atan2(|e x e0|, e . e0)
            assert theta == pytest.approx(math.atan2(np.linalg.norm(np.cross(e, e0)), e @ e0), rel=1e-12)
            formula = math.sin(d_el / 2) ** 2 + math.cos(el0) * math.cos(el0 + d_el) * math.sin(d_az / 2) ** 2
            assert hav == pytest.approx(formula, rel=1e-12)
            # to second order: the azimuth arc at the mean elevation
            assert theta == pytest.approx(math.hypot(d_el, math.cos(el0 + d_el / 2) * d_az), rel=1e-4)
    # a pure azimuth error at 60 deg: half the naive value
    e0, e = direction(math.radians(60.0), 0.0), direction(math.radians(60.0), 4e-3)
    assert dispersion.pointing_error(dispersion.pointing_haversine(e, e0)) == pytest.approx(2e-3, rel=1e-5)


def test_pointing_error_row_is_the_epigraph_of_the_angle():
    """(hav - sin^2(t n / 2)) / sin^2(n / 2) <= 0 exactly when theta <= t n, and it is 0 there."""
    norm = 2.5e-3
    for theta in (1e-4, 2e-3, 7e-3):
        hav = math.sin(theta / 2) ** 2
        t = theta / norm
        assert dispersion.pointing_error_row(hav, t, norm) == pytest.approx(0.0, abs=1e-12)
        assert dispersion.pointing_error_row(hav, 1.01 * t, norm) < 0 < dispersion.pointing_error_row(hav, 0.99 * t, norm)
    assert dispersion.pointing_error_row(math.sin(norm / 2) ** 2, 0.0, norm) == pytest.approx(1.0, rel=1e-12)


def test_group_metrics_of_known_groups():
    """Extreme spread and mean radius by hand; NATO mils (1/6400 circle) at the range."""
    pts = [(0.0, 0.0), (0.03, 0.0), (0.0, 0.04)]              # a 3-4-5 triangle, cm
    assert dispersion.extreme_spread(pts) == pytest.approx(0.05, rel=1e-15)
    c = (0.01, 0.04 / 3)
    mr = np.mean([math.hypot(p[0] - c[0], p[1] - c[1]) for p in pts])
    assert float(dispersion.mean_radius(pts)) == pytest.approx(mr, abs=1.1e-9)   # the 1 nm smoothing
    # two rounds: the mean radius is half the spread
    assert float(dispersion.mean_radius(pts[:2])) == pytest.approx(0.015, abs=1.1e-9)
    # 1 NATO mil subtends R 2 pi / 6400 = 98.17 mm at 100 m
    assert dispersion.to_mil(R * 2 * math.pi / 6400, R) == pytest.approx(1.0, rel=1e-15)
    one = dispersion.group_summary([(0.01, -0.02)], R)
    assert one["dispersion_extreme_spread_mm"] == 0 and one["dispersion_mean_radius_mm"] == 0
    assert one["dispersion_impact_horizontal_m"] == [0.01] and one["dispersion_impact_vertical_m"] == [-0.02]


# --------------------------------------------------------------------------- the robot


PATH = "robot.suspension.front.stiffness_N_m"
# a 2-round burst of the paper's Fig. 13 case (15 deg / 15 deg), 0.14 s: the second round leaves
# at 0.069 s, the carrier returns to battery at 0.136 s
BURST2 = f"""extends: {ROOT / 'configs' / 'paper_burst3_15deg.yaml'}
firing: {{rounds: 2}}
simulation: {{duration_s: 0.14}}
design:
  variables:
    - {{path: {PATH}, lower: 2.0e+5, upper: 5.0e+6}}
  weights: {{dispersion_spread: 1.0, dispersion_mean_radius: 0.5}}
"""


@pytest.fixture(scope="module")
def burst2(tmp_path_factory):
    path = tmp_path_factory.mktemp("burst2") / "burst2.yaml"
    path.write_text(BURST2)
    cfg = load_config(path)[0]
    return cfg, simulate(cfg)


@pytest.mark.slow
def test_a_motionless_robot_gives_zero_spread(burst2):
    """The robot's own kinematics, every round leaving from the rest state (rigid and motionless):
    every impact on the aim point, zero spread. Rounds of unequal v0 then spread only vertically,
    by their drop difference g u_z R^2 (1/v1^2 - 1/v2^2) / 2 (the sight zeroed at the mean v0)."""
    _, run = burst2
    model = run.model
    rm = model.robot
    kin = dispersion.muzzle_kinematics(rm)
    still = np.zeros(rm.n)
    v0 = run.traj.x_ends()[model.index("projectile_velocity"), run.traj.phase_ends("bore_open")[0]]
    assert 800 < v0 < 900                                # the weapon's muzzle velocity (paper: 865.93 m/s)
    points = dispersion.burst_impacts(kin, model.q_rest, [(model.q_rest, still, v0)] * 3, R, G)
    points = [(float(h), float(v)) for h, v in points]
    assert np.allclose(points, 0.0, atol=1e-12)       # 1 pm: rounding
    summary = dispersion.group_summary(points, R)
    assert summary["dispersion_extreme_spread_mm"] == 0.0 and summary["dispersion_mean_radius_mm"] == 0.0
    v1, v2 = 860.0, 870.0
    points = [(float(h), float(v)) for h, v in dispersion.burst_impacts(
        kin, model.q_rest, [(model.q_rest, still, v1), (model.q_rest, still, v2)], R, G)]
    e0 = np.asarray(kin(model.q_rest, still)[1]).ravel()
    drop = G * math.hypot(e0[0], e0[1]) * R ** 2 * (1 / v1 ** 2 - 1 / v2 ** 2) / 2
    assert [p[0] for p in points] == pytest.approx([0, 0], abs=1e-12)
    assert points[0][1] - points[1][1] == pytest.approx(-drop, rel=1e-9)


@pytest.mark.slow
def test_simulate_reports_the_group_from_the_exit_states(burst2):
    """`simulate`'s impact points are the flat-fire ones of its muzzle errors: to first order the
    angle R del + the displacement + the jump; the group's spread is the distance of the 2 rounds."""
    cfg, run = burst2
    m = run.metrics
    assert m["dispersion_range_m"] == cfg.target.range_m == 100.0
    h, v = m["dispersion_impact_horizontal_m"], m["dispersion_impact_vertical_m"]
    assert len(h) == len(v) == 2
    spread = math.hypot(h[1] - h[0], v[1] - v[0])
    assert m["dispersion_extreme_spread_mm"] == pytest.approx(1e3 * spread, rel=1e-12)
    # two rounds: each at half the spread from their centre, less the smoothing length (1 nm; an
    # abs=1e-6 mm check sat on that length and passed or not by round-off)
    smooth = dispersion._SMOOTH_M
    assert m["dispersion_mean_radius_mm"] == pytest.approx(1e3 * (math.hypot(spread / 2, smooth) - smooth), rel=1e-9)
    assert m["dispersion_extreme_spread_mil"] == pytest.approx(spread / R / (2 * math.pi / 6400), rel=1e-12)
    # the first-order sum of angle, displacement and jump terms, each from the exit state
    model, traj = run.model, run.traj
    rm = model.robot
    kin = dispersion.muzzle_kinematics(rm)
    q0 = model.index(rm.coordinates[0])
    m0, e0, _ = (np.asarray(a).ravel() for a in kin(model.q_rest, np.zeros(rm.n)))
    hh, uu = (np.array(a, dtype=float) for a in dispersion.sight_frame(e0))
    for k, col in enumerate(traj.phase_ends("bore_open")):
        x = traj.x_ends()[:, col]
        mk, ek, wk = (np.asarray(a).ravel() for a in kin(x[q0:q0 + rm.n], x[q0 + rm.n:q0 + 2 * rm.n]))
        v0 = x[model.index("projectile_velocity")]
        lin_h = (mk - m0) @ hh + R * (ek @ hh) + R * (wk @ hh) / v0
        lin_v = (mk - m0) @ uu + R * (ek @ uu) + R * (wk @ uu) / v0
        assert h[k] == pytest.approx(lin_h, rel=1e-3, abs=1e-6)
        assert v[k] == pytest.approx(lin_v, rel=1e-3, abs=1e-6)
        # the elevation error alone is not the whole story: the jump term is measured
        assert abs(R * (wk @ uu) / v0) > 1e-4


@pytest.fixture(scope="module")
def problem2(burst2):
    """The design NLP of the burst: built once (its design model and baseline simulation are the
    costly part) for the design-model tests and the NLP's own."""
    cfg, _ = burst2
    return DesignProblem(cfg)


@pytest.fixture(scope="module")
def design2(burst2, problem2):
    """The design model of the burst, ``DesignModel.build(cfg, [PATH])`` and its metric function for
    2 rounds: the design problem's own (it builds exactly these from the config, whose start is the
    config itself: no variable has an ``initial``), so one build serves every test here."""
    cfg, run = burst2
    assert [v.initial for v in cfg.design.variables] == [None] and problem2.paths == [PATH]
    assert problem2.rounds == 2 and problem2.grid.size == 0   # metric_function(2), no peak grid
    dm, F = problem2.dm, problem2.F
    assert isinstance(dm, DesignModel) and dm.metric_names(2) == problem2.names
    values = dict(zip(dm.metric_names(2), np.asarray(F(dm.theta)).ravel()))
    return dm, F, values


@pytest.mark.slow
def test_design_model_dispersion_equals_simulate(burst2, design2):
    """The design model's impact points and group metrics equal `simulate`'s at the same design
    (the round trip of an optimized config)."""
    cfg, run = burst2
    dm, _, values = design2
    summary = summarize(values, 2, cfg.target.range_m)
    for key in ("dispersion_extreme_spread_mm", "dispersion_mean_radius_mm", "dispersion_extreme_spread_mil"):
        assert summary[key] == pytest.approx(run.metrics[key], rel=1e-5), key
    for key in ("dispersion_impact_horizontal_m", "dispersion_impact_vertical_m"):
        assert summary[key] == pytest.approx(run.metrics[key], rel=1e-5, abs=1e-8), key
    assert summary["muzzle_error_rad_by_round"] == pytest.approx(run.metrics["muzzle_error_rad"], rel=1e-5)


@pytest.mark.slow
def test_simulate_muzzle_error_is_the_haversine_of_its_angle_errors(burst2):
    """At 15 deg elevation `simulate`'s muzzle error is the angle between the bore lines, the
    haversine of its own elevation and azimuth errors from rest (the rest elevation is 15 deg plus
    the static pitch)."""
    _, run = burst2
    m = run.metrics
    rm = run.model.robot
    e0 = np.asarray(ca.Function("e", [rm.q], [rm.barrel_direction])(run.model.q_rest)).ravel()
    el0 = math.asin(e0[2])
    assert el0 == pytest.approx(EL0, abs=2e-2)
    for err, d_el, d_az in zip(m["muzzle_error_rad"], m["muzzle_elevation_error_rad"], m["muzzle_azimuth_error_rad"]):
        hav = math.sin(d_el / 2) ** 2 + math.cos(el0) * math.cos(el0 + d_el) * math.sin(d_az / 2) ** 2
        assert err == pytest.approx(2 * math.asin(math.sqrt(hav)), rel=1e-9)


@pytest.mark.slow
def test_dispersion_jacobian_matches_central_differences_of_simulate(burst2, design2):
    """d(impact points, mean radius, spread) / d k_front through the exact hybrid Jacobian against
    central differences of `simulate` at h = 1 %."""
    cfg, _ = burst2
    dm, F, values = design2
    theta = dm.theta
    J = F.jacobian_at(theta)[:, 0]
    names = dm.metric_names(2)
    h = 1e-2 * theta[0]
    sims = [simulate(replace_path(cfg, PATH, float(theta[0] + s * h))).metrics for s in (1, -1)]

    def sim_value(m, name):
        if name == "dispersion_mean_radius_m":
            return 1e-3 * m["dispersion_mean_radius_mm"]
        if name.startswith("muzzle_haversine_"):
            return math.sin(m["muzzle_error_rad"][int(name.rsplit("_", 1)[1])] / 2) ** 2
        axis, k = name.rsplit("_m_", 1)
        return m[f"dispersion_impact_{axis.split('_')[1]}_m"][int(k)]

    for name in (n for n in names if n.startswith(("dispersion_", "muzzle_haversine_"))):
        fd = (sim_value(sims[0], name) - sim_value(sims[1], name)) / (2 * h)
        ad = J[names.index(name)]
        assert ad == pytest.approx(fd, rel=2e-2, abs=1e-3 * abs(values[name]) / theta[0]), (name, ad, fd)
    # the spread's derivative (a pair distance) by the chain rule, against FD of simulate's
    i = [names.index(f"dispersion_{a}_m_{k}") for a in ("horizontal", "vertical") for k in (0, 1)]
    dh, dv = values[names[i[1]]] - values[names[i[0]]], values[names[i[3]]] - values[names[i[2]]]
    d_spread = 1e3 * (dh * (J[i[1]] - J[i[0]]) + dv * (J[i[3]] - J[i[2]])) / math.hypot(dh, dv)
    fd = (sims[0]["dispersion_extreme_spread_mm"] - sims[1]["dispersion_extreme_spread_mm"]) / (2 * h)
    assert d_spread == pytest.approx(fd, rel=2e-2)
    # a real sensitivity, not a zero against a zero (measured: d ln ES / d ln k_front = -0.026)
    elasticity = d_spread * theta[0] / (1e3 * math.hypot(dh, dv))
    assert abs(elasticity) > 5e-3, elasticity


@pytest.mark.slow
def test_design_problem_terms_epigraph_and_gradient(burst2, problem2):
    """The design NLP with the dispersion terms: the objective `simulate` gives equals the
    optimizer's at the baseline; the spread's epigraph constraint (squared pair distance) is active
    at tau = ES / ES_0 = 1; the NLP's exact Jacobian of f and g equals central differences."""
    cfg, run = burst2
    problem = problem2
    base = problem.baseline
    assert simulated_objective(run.metrics, problem.weights, problem.norm) == pytest.approx(
        problem.objective(base), rel=1e-5)
    for term in ("dispersion_spread", "dispersion_mean_radius"):
        assert term_value(base, term) == pytest.approx(run.metrics[SIMULATED_TERM[term]], rel=1e-5)
    nlp, lbg, ubg, peak_terms = problem.nlp({})
    assert peak_terms == ["dispersion_spread"]
    fg = ca.Function("fg", [nlp["x"]], [nlp["f"], nlp["g"]])
    jac = ca.Function("nlp_jacobian", [nlp["x"]], [ca.jacobian(ca.vertcat(nlp["f"], nlp["g"]), nlp["x"])])
    x0 = np.array([problem.theta0[0] / problem.scale[0], 1.0])
    f0, g0 = (np.asarray(v).ravel() for v in fg(x0))
    assert f0[0] == pytest.approx(1.0, rel=1e-9)   # each term over its baseline value, the weights' mean
    # the epigraph rows come first: one pair for two rounds, active at the start
    assert g0[0] == pytest.approx(0.0, abs=1e-9) and ubg[0] == 0.0
    J = np.asarray(jac(x0))
    h = 1e-2 * x0[0]
    plus, minus = ([np.concatenate([np.asarray(v).ravel() for v in fg(x0 + [d, 0.0])]) for d in (h, -h)])
    fd = (plus - minus) / (2 * h)
    assert J[:, 0] == pytest.approx(fd, rel=2e-2, abs=1e-4), (J[:, 0], fd)
    assert abs(J[0, 0]) > 1e-3 and J[1, 1] == pytest.approx(-2.0)   # d(-tau^2)/d tau at tau = 1
    assert "extreme spread set by the pair(s) of rounds 1-2" in problem.active_constraints(base)


# --------------------------------------------------------------------------- config checks


@pytest.mark.slow
def test_target_range_and_dispersion_terms_are_checked(tmp_path):
    base = ROOT / "configs" / "paper_single_15deg.yaml"
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {base}\ntarget: {{range_m: -5.0}}\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert "target.range_m" in str(err.value) and "-5" in str(err.value)
    single = tmp_path / "single.yaml"
    single.write_text(f"extends: {base}\ndesign:\n  variables:\n"
                      "    - {path: robot.suspension.front.damping_N_s_m, lower: 50.0, upper: 5000.0}\n"
                      "  weights: {dispersion_spread: 1.0}\n")
    cfg = load_config(single)[0]
    with pytest.raises(ConfigError) as err:
        check_design(cfg, str(single))
    assert "design.weights" in str(err.value) and "firing.rounds" in str(err.value)
    burst = replace_path(cfg, "firing.rounds", 2)
    check_design(burst, str(single))   # a burst has a group
    with pytest.raises(ConfigError) as err:
        check_design(replace_path(burst, "design.variables[0].path", "target.range_m"), str(single))
    assert "design.variables[0].path" in str(err.value) and "target.range_m" in str(err.value)
    with pytest.raises(ConfigError) as err:
        check_design(replace_path(burst, "design.transcription", "collocation"), str(single))
    assert "design.transcription" in str(err.value) and "shooting" in str(err.value)
    # the CLI: exit 2, the key named, no traceback, no run directory
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "simulate", str(bad), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "target.range_m" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


def test_console_and_target_plot_give_impacts_with_one_sign_and_no_spread_for_one_round():
    """simulate's line and target.png both read (left, up): the plot's x values are the impacts'
    +left offsets, on an axis reversed so that left is drawn left; one round has no group spread
    (not a spread of 0)."""
    from designopt.io import plots
    from designopt.io.simulation_outputs import dispersion_line
    one = {"dispersion_range_m": 100.0, "dispersion_impact_horizontal_m": [0.004], "dispersion_impact_vertical_m":
           [0.028], "dispersion_extreme_spread_mm": 0.0, "dispersion_extreme_spread_mil": 0.0,
           "dispersion_mean_radius_mm": 0.0, "dispersion_mean_radius_mil": 0.0}
    line = dispersion_line(one)
    assert "(4.00, 28.00)" in line and "no group spread" in line and "extreme spread" not in line
    two = dict(one, dispersion_impact_horizontal_m=[0.004, -0.002], dispersion_impact_vertical_m=[0.028, 0.1],
               dispersion_extreme_spread_mm=72.2, dispersion_extreme_spread_mil=0.722)
    assert "extreme spread 72.20 mm" in dispersion_line(two)
    fig = plots.target_plot([0.004, -0.002], [0.028, 0.1], 100.0, 72.2, 36.0)["target.png"]
    ax = fig.axes[0]
    x, y = ax.lines[0].get_data()
    assert list(x) == [4.0, -2.0] and list(y) == [28.0, 100.0]
    assert ax.xaxis_inverted() and ax.get_xlabel().startswith("left of the aim point")
    assert "no group spread" in plots.target_plot([0.004], [0.028], 100.0, 0.0, 0.0)["target.png"].axes[0].get_title()
