"""Acceptance checks of the robot-weapon multibody model (designopt.model.robot).

Mass matrix, energy conservation without dampers, rest at the static equilibrium, momentum
balance of a firing impulse, the paper baseline's statics and modes (NOTES item 7), and a
reduced model (z only) against its closed form.
"""

import dataclasses as dc
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from designopt.model import supports as sup
from designopt.model.robot import PAPER_COORDINATES, Dofs, GroundParams, RobotParams, build_robot, coordinates
from designopt.model.robot_rest import describe_rest, linear_modes, static_equilibrium
from designopt.schema import ConfigError, bind, load_yaml

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "robot_paper.yaml"
DEG = math.pi / 180
# test fixture for the carrier: a return spring F = -(P0 + k0 bolt) (positive rearward)
P0, K0 = 20.0, 2000.0


@pytest.fixture(scope="module")
def paper():
    data = load_yaml(CONFIG)
    assert set(data) == {"robot", "ground"}
    robot = bind(RobotParams, data["robot"], file=str(CONFIG), path="robot")
    ground = bind(GroundParams, data["ground"], file=str(CONFIG), path="ground")
    return robot, ground


def undamped(robot, ground):
    s = robot.suspension
    robot = dc.replace(robot, suspension=dc.replace(s, front=dc.replace(s.front, damping_N_s_m=0.0),
                                                    rear=dc.replace(s.rear, damping_N_s_m=0.0)),
                       mount=dc.replace(robot.mount, damping_N_s_m=0.0))
    return robot, dc.replace(ground, c_z_N_s_m=0.0, c_x_N_s_m=0.0, c_y_N_s_m=0.0)


HUBS = ["front_left_hub", "front_right_hub", "rear_hub"]


def massless_hubs(robot):
    """The paper's 6-DOF form: hubs massless, the suspension in series with the tire in closed form."""
    s = robot.suspension
    return dc.replace(robot, suspension=dc.replace(s, front=dc.replace(s.front, hub_mass_kg=None),
                                                   rear=dc.replace(s.rear, hub_mass_kg=None)))


def all_free(robot):
    """Elastic mount, y and yaw free: all 8 coordinates."""
    return dc.replace(robot, mount=dc.replace(robot.mount, mode="elastic"), dofs=Dofs(lateral=True, yaw=True))


def return_spring(model):
    bolt = model.q[model.index("bolt")]
    return model.generalized_force(0, -(P0 + K0 * bolt)), P0 * bolt + 0.5 * K0 * bolt ** 2


def integrator(model, ode, t_out, *, t=None, quad=None, max_step=None, reltol=1e-10, abstol=1e-12):
    dae = {"x": ca.vertcat(model.q, model.qdot), "ode": ode}
    if t is not None:
        dae["t"] = t
    if quad is not None:
        dae["quad"] = quad
    opts = {"reltol": reltol, "abstol": abstol, "max_num_steps": 10 ** 6}
    if max_step is not None:
        opts["max_step_size"] = max_step
    return ca.integrator("F", "cvodes", dae, 0.0, list(t_out), opts)


# --- coordinates and conventions ---------------------------------------------------------------


def test_coordinates(paper):
    robot, _ = paper
    assert coordinates(robot) == ["x", "z", "roll", "pitch", "bolt", *HUBS]  # rigid mount: recoil locked
    six = massless_hubs(dc.replace(robot, mount=dc.replace(robot.mount, mode="elastic")))
    assert coordinates(six) == ["x", "z", "roll", "pitch", "recoil", "bolt"]
    assert [PAPER_COORDINATES[c] for c in coordinates(six)] == ["q1", "q2", "q3", "q4", "q5", "q6"]
    assert coordinates(all_free(robot)) == ["x", "y", "z", "roll", "pitch", "yaw", "recoil", "bolt", *HUBS]


def test_sign_conventions(paper):
    robot, ground = paper
    model = build_robot(all_free(robot), ground, azimuth_rad=0.0, elevation_rad=0.0)
    f = ca.Function("f", [model.q], [model.muzzle_position, model.barrel_direction])
    q = np.zeros(model.n)
    muzzle0, barrel0 = (np.array(v).ravel() for v in f(q))
    np.testing.assert_allclose(barrel0, [1, 0, 0], atol=1e-15)
    q[model.index("pitch")] = 0.01
    assert np.array(f(q)[0]).ravel()[2] < muzzle0[2]  # positive pitch: nose down
    q[:] = 0
    q[model.index("recoil")] = 0.01
    assert np.array(f(q)[0]).ravel()[0] == pytest.approx(muzzle0[0] - 0.01)  # positive recoil: rearward
    up_left = build_robot(robot, ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    e = np.array(ca.Function("e", [up_left.q], [up_left.barrel_direction])(np.zeros(up_left.n))).ravel()
    np.testing.assert_allclose(e, [math.cos(15 * DEG) ** 2, math.cos(15 * DEG) * math.sin(15 * DEG), math.sin(15 * DEG)],
                               atol=1e-15)  # positive elevation raises, positive azimuth turns left (+Y0)


def test_weapon_forces_as_generalized_forces(paper):
    robot, ground = paper
    model = build_robot(all_free(robot), ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    F_gun, F_carrier = ca.SX.sym("F_gun"), ca.SX.sym("F_carrier")
    f = ca.Function("Q", [model.q, F_gun, F_carrier], [model.generalized_force(F_gun, F_carrier)])
    q = np.random.default_rng(3).uniform(-0.01, 0.01, model.n)
    Q_gun = np.array(f(q, 1000.0, 0.0)).ravel()
    assert Q_gun[model.index("recoil")] == pytest.approx(1000.0)  # along the recoil coordinate, rearward
    assert Q_gun[model.index("bolt")] == pytest.approx(0.0, abs=1e-9)
    Q_pair = np.array(f(q, 0.0, 500.0)).ravel()  # internal: work only on the relative coordinate
    expected = np.zeros(model.n)
    expected[model.index("bolt")] = 500.0
    np.testing.assert_allclose(Q_pair, expected, atol=1e-9)


# --- mass matrix and energy ----------------------------------------------------------------------


@pytest.mark.parametrize("hubs", ["hub masses", "massless hubs"])
def test_mass_matrix_symmetric_positive_definite(paper, hubs):
    robot, ground = paper
    if hubs == "massless hubs":
        robot = massless_hubs(robot)
    model = build_robot(all_free(robot), ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    M = ca.Function("M", [model.q], [model.eom().M])
    rng = np.random.default_rng(11)
    for _ in range(10):
        q = rng.uniform(-0.3, 0.3, model.n)
        m = np.array(M(q))
        np.testing.assert_allclose(m, m.T, atol=1e-12)
        assert np.linalg.eigvalsh(m).min() > 0
    # rigid translation: the mass matrix's x-x entry is the total mass (Table 2)
    assert np.array(M(np.zeros(model.n)))[0, 0] == pytest.approx(robot.bodies.total_mass())


@pytest.mark.slow
@pytest.mark.parametrize("hubs", ["hub masses", "massless hubs"])
def test_energy_is_conserved_without_dampers(paper, hubs):
    robot, ground = undamped(*paper)
    if hubs == "massless hubs":
        robot = massless_hubs(robot)
    model = build_robot(all_free(robot), ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    Q_spring, Pi_spring = return_spring(model)
    rest = static_equilibrium(model, Q_extra=Q_spring)
    eom = model.eom(Q_spring)
    n = model.n
    x0 = np.concatenate([rest["q_rest"], np.zeros(n)])
    kick = {"x": 0.01, "y": 0.005, "z": 0.03, "roll": 0.05, "pitch": 0.05, "yaw": 0.02, "recoil": 0.1, "bolt": 0.2}
    for name, v in kick.items():
        x0[n + model.index(name)] = v
    F = integrator(model, eom.ode(), np.linspace(0.01, 2.0, 200))
    X = np.array(F(x0=x0)["xf"])
    E = ca.Function("E", [ca.vertcat(model.q, model.qdot)], [eom.T + eom.Pi + Pi_spring, eom.T])
    E0, T0 = (float(v) for v in E(x0))
    drift = max(abs(float(E(X[:, i])[0]) - E0) for i in range(X.shape[1]))
    print(f"\n{hubs}: energy drift over 2 s: {drift:.3g} J = {drift / abs(E0):.3g} of T + Pi, {drift / T0:.3g} of T0")
    assert drift < 1e-6 * abs(E0)
    assert drift < 1e-6 * T0  # also against the disturbance's own energy
    assert np.ptp(X[n + model.index("z")]) > 0.01  # it did move


@pytest.mark.parametrize("hubs", ["hub masses", "massless hubs"])
def test_rest_state_stays_at_rest(paper, hubs):
    robot, ground = paper
    if hubs == "massless hubs":
        robot = massless_hubs(robot)
    model = build_robot(robot, ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    Q_spring, _ = return_spring(model)
    rest = static_equilibrium(model, Q_extra=Q_spring)
    x0 = np.concatenate([rest["q_rest"], np.zeros(model.n)])
    F = integrator(model, model.eom(Q_spring).ode(), np.linspace(0.01, 1.0, 100), abstol=1e-14)
    X = np.array(F(x0=x0)["xf"])
    assert np.abs(X[model.n:]).max() < 1e-9


# --- momentum balance of a firing impulse -------------------------------------------------------


def _pulse(t, peak, duration):
    """Smooth force pulse peak * sin^2(pi t / duration) on [0, duration]; impulse peak * duration / 2."""
    s = ca.fmin(ca.fmax(t / duration, 0), 1)
    return peak * ca.sin(math.pi * s) ** 2


@pytest.mark.parametrize("variant", ["all free, hub masses", "paper: rigid mount, massless hubs"])
@pytest.mark.parametrize("which", ["gun", "carrier"])
def test_momentum_balance_of_an_axial_impulse(paper, which, variant):
    robot, ground = paper
    robot = all_free(robot) if variant.startswith("all free") else massless_hubs(robot)
    ground = dc.replace(ground, k_x_N_m=0.0, c_x_N_s_m=0.0, k_y_N_m=0.0, c_y_N_s_m=0.0)
    model = build_robot(robot, ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    Q_spring, _ = return_spring(model)
    rest = static_equilibrium(model, Q_extra=Q_spring)
    t = ca.SX.sym("t")
    peak, duration = 5e3, 2e-3
    force = _pulse(t, peak, duration)
    if which == "gun":
        Q = Q_spring + model.generalized_force(force, 0)
        external_x = -force * model.barrel_direction[0]  # world x of the force on the gun body
    else:
        Q = Q_spring + model.generalized_force(0, force)
        external_x = ca.SX(0)  # an internal pair
    ode = model.eom(Q).ode()
    F = integrator(model, ode, [0.02], t=t, quad=external_x, max_step=2e-5)
    x0 = np.concatenate([rest["q_rest"], np.zeros(model.n)])
    out = F(x0=x0)
    p_x = ca.Function("p", [ca.vertcat(model.q, model.qdot)], [model.linear_momentum[0]])
    change = float(p_x(out["xf"])) - float(p_x(x0))
    impulse = peak * duration / 2
    print(f"\n{which} pulse: impulse {impulse:.4g} N s, x-momentum change {change:.10g} N s, "
          f"external x impulse {float(out['qf']):.10g} N s")
    if which == "gun":
        received = float(out["qf"])
        assert received == pytest.approx(-impulse * math.cos(15 * DEG) ** 2, rel=0.05)
        assert change == pytest.approx(received, rel=5e-3)
    else:
        assert abs(change) < 1e-6 * impulse


# --- paper baseline (NOTES item 7) --------------------------------------------------------------


@pytest.mark.parametrize("angles_deg", [(0, 0), (15, 15)])
def test_paper_baseline_stands_and_rings_in_range(paper, angles_deg):
    robot, ground = paper
    az, el = angles_deg
    model = build_robot(robot, ground, azimuth_rad=az * DEG, elevation_rad=el * DEG)
    rest = static_equilibrium(model)
    modes = linear_modes(model, rest)
    print(f"\npaper baseline, azimuth {az} deg, elevation {el} deg (Table 1 stiffness in kN/m, kN/m^1.5; "
          f"ground dashpots in kN s/m, suspension dampers in N s/m):")
    print(describe_rest(rest, modes))
    mean = robot.bodies.total_mass() * robot.gravity_m_s2 / 4
    assert all(load > 0.5 * mean for load in rest["wheel_loads"].values())
    assert max(rest["wheel_deflections"].values()) < 0.02
    assert max(rest["sinkages"].values()) < 0.02
    assert 7e-3 < rest["wheel_deflections"]["front_left"] < 9e-3  # NOTES 7: about 8 mm
    assert all(1e-4 < dl < 5e-4 for dl in rest["suspension_compressions"].values())  # NOTES 7: 0.2-0.4 mm
    for label in ("z", "pitch"):
        assert 1.0 < modes.frequencies_hz[modes.mode(label)] < 40.0
    assert 5.0 < modes.frequencies_hz[modes.mode("z")] < 9.0  # NOTES 7: bounce near 7 Hz
    assert all(0 < z < 2 for z in modes.damping_ratios[1:])  # damped, not absurdly


def test_hub_masses_are_carved_out_of_the_platform(paper):
    """With its hubs held at their free length the hub-mass robot is Table 2's robot: its mass
    matrix in the shared coordinates equals the massless-hub model's, so platform plus hubs has
    body 1's mass, first and second moments (counting the hubs' moments twice put the centre of
    mass 15 mm low and raised the platform's inertia by 60-80 %)."""
    robot, ground = paper
    aim = dict(azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    with_hubs, bare = build_robot(robot, ground, **aim), build_robot(massless_hubs(robot), ground, **aim)
    shared = [c for c in bare.coordinates if c in with_hubs.coordinates]
    assert set(HUBS) <= set(with_hubs.coordinates) and not set(HUBS) & set(bare.coordinates)
    mass = {}
    for name, model in (("hubs", with_hubs), ("bare", bare)):
        M = ca.Function("M", [model.q], [ca.hessian(model.T, model.qdot)[0]])(np.zeros(model.n))
        keep = [model.index(c) for c in shared]
        mass[name] = np.asarray(M)[np.ix_(keep, keep)]
    np.testing.assert_allclose(mass["hubs"], mass["bare"], rtol=1e-12, atol=1e-12)


def test_platform_plus_hubs_is_table_2s_body_1_about_o1(paper):
    """Issue 17's acceptance: the carved-out platform (designopt.model.robot.sprung_platform)
    plus its hubs as point masses at their stations has Table 2's mass, first moment and inertia
    tensor about O1, to 1e-12 (parallel-axis theorem both ways)."""
    from designopt.model.robot import UNITS, hub_positions, sprung_platform
    robot, _ = paper
    table = robot.bodies.platform

    def about_o1(mass, r, inertia_cg):
        r = np.asarray(r, dtype=float).ravel()
        return np.asarray(inertia_cg, dtype=float) + mass * (r @ r * np.eye(3) - np.outer(r, r))
    m_p, cg_p, J_p = (np.asarray(ca.evalf(v), dtype=float) for v in sprung_platform(robot))
    m_p = m_p.item()
    units = {"front_left": robot.suspension.front, "front_right": robot.suspension.front,
             "rear": robot.suspension.rear}
    at = hub_positions(robot.geometry)
    hubs = [(units[u].hub_mass_kg, np.asarray(ca.evalf(at[u]), dtype=float).ravel()) for u in UNITS]
    assert all(m > 0 for m, _ in hubs)   # the paper config's hubs are real masses
    mass = m_p + sum(m for m, _ in hubs)
    first = m_p * cg_p.ravel() + sum(m * r for m, r in hubs)
    inertia = about_o1(m_p, cg_p, J_p) + sum(about_o1(m, r, np.zeros((3, 3))) for m, r in hubs)
    cg = np.array(table.cg_m)
    table_inertia = about_o1(table.mass_kg, cg, np.diag([table.Jx_kg_m2, table.Jy_kg_m2, table.Jz_kg_m2]))
    assert mass == pytest.approx(table.mass_kg, rel=1e-12)
    np.testing.assert_allclose(first, table.mass_kg * cg, rtol=1e-12, atol=1e-12 * table.mass_kg)
    np.testing.assert_allclose(inertia, table_inertia, rtol=1e-12, atol=1e-12 * np.max(table_inertia))
    assert m_p < table.mass_kg - 10   # the 13 kg of hubs left the platform


def test_massless_and_massive_hubs_agree_in_stiffness(paper):
    """Light hubs (10 g a wheel) give the same statics and rigid-body frequencies as the massless split."""
    robot, ground = paper
    s = robot.suspension
    light = dc.replace(robot, suspension=dc.replace(s, front=dc.replace(s.front, hub_mass_kg=0.01),
                                                    rear=dc.replace(s.rear, hub_mass_kg=0.02)))
    results = []
    for variant in (light, massless_hubs(robot)):
        model = build_robot(variant, ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
        rest = static_equilibrium(model)
        results.append((rest, linear_modes(model, rest)))
    (rest_h, modes_h), (rest_m, modes_m) = results
    for name in ("z", "pitch", "roll"):
        assert rest_h["q"][name] == pytest.approx(rest_m["q"][name], rel=2e-3, abs=1e-7)
        assert modes_h.frequencies_hz[modes_h.mode(name)] == pytest.approx(modes_m.frequencies_hz[modes_m.mode(name)],
                                                                           rel=2e-3)
    for w in rest_h["wheel_loads"]:
        assert rest_h["wheel_loads"][w] == pytest.approx(rest_m["wheel_loads"][w], rel=1e-3)


def test_soil_ground_gives_a_standing_robot(paper):
    robot, _ = paper
    ground = bind(GroundParams, {"soil": "loose_sand", "contact_radius_m": 0.04}, file="test", path="ground")
    model = build_robot(robot, ground, azimuth_rad=0.0, elevation_rad=0.0)
    load = robot.bodies.total_mass() * robot.gravity_m_s2 / 4
    s = sup.SOIL_PRESETS["loose_sand"]
    linear = sup.footing_coefficients(s.youngs_modulus, s.poisson_ratio, s.density, 0.04).k_z
    assert model.ground.k_z == pytest.approx(sup.hertz_from_linear(linear, load))
    rest = static_equilibrium(model)
    # the ground's share of the sinkage under the mean load is the footing's own, F / k_z (secant rule)
    mean_sinkage = np.mean(list(rest["sinkages"].values()))
    assert mean_sinkage == pytest.approx(load / linear, rel=0.05)


def test_ground_config_errors():
    with pytest.raises(ConfigError, match="k_z_N_m1_5"):
        bind(GroundParams, {"soil": "loose_sand", "contact_radius_m": 0.04, "k_z_N_m1_5": 1e5}, file="t", path="ground")
    with pytest.raises(ConfigError, match="contact_radius_m"):
        bind(GroundParams, {"soil": "dense_sand"}, file="t", path="ground")
    with pytest.raises(ConfigError, match="soil"):
        bind(GroundParams, {"soil": "swamp", "contact_radius_m": 0.04}, file="t", path="ground")
    with pytest.raises(ConfigError, match="k_z_N_m1_5"):
        bind(GroundParams, {}, file="t", path="ground")


def test_robot_that_cannot_stand_raises(paper):
    robot, ground = paper
    s = robot.suspension
    soft = dc.replace(robot, suspension=dc.replace(s, front=dc.replace(s.front, stiffness_N_m=2e3)))
    with pytest.raises(ValueError, match="suspension unit 'front_left'.*beyond its travel"):
        static_equilibrium(build_robot(soft, ground, azimuth_rad=0.0, elevation_rad=0.0))
    mud = dc.replace(ground, k_z_N_m1_5=2e3)
    with pytest.raises(ValueError, match="sinks .* above the limit"):
        static_equilibrium(build_robot(robot, mud, azimuth_rad=0.0, elevation_rad=0.0))
    b = robot.bodies
    nose_heavy = dc.replace(robot, bodies=dc.replace(b, platform=dc.replace(b.platform, cg_m=(0.6, 0.0, 0.25))))
    with pytest.raises(ValueError, match="cannot stand"):
        static_equilibrium(build_robot(nose_heavy, ground, azimuth_rad=0.0, elevation_rad=0.0))


# --- reduced model: z only ------------------------------------------------------------------------


def test_bounce_only_matches_the_closed_form(paper):
    """x, roll, pitch and bolt locked (recoil rigid): one mass on three series corners."""
    robot, ground = paper
    robot = dc.replace(massless_hubs(robot), dofs=Dofs(locked=("x", "roll", "pitch", "bolt")))
    model = build_robot(robot, ground, azimuth_rad=15 * DEG, elevation_rad=15 * DEG)
    assert model.coordinates == ("z",)
    rest = static_equilibrium(model)
    modes = linear_modes(model, rest)

    m = robot.bodies.total_mass()
    W = m * robot.gravity_m_s2
    k_c = sup.series_hertz_coefficient(robot.tires.k_b, ground.k_z_N_m1_5)
    front, rear = robot.suspension.front, robot.suspension.rear

    def corner(d, k_tires, unit):
        """Hub balance k_v s = k delta^1.5, delta + s = d, solved independently (brentq)."""
        k_v = unit.stiffness_N_m * math.cos(math.radians(unit.inclination_deg)) ** 2
        delta = brentq(lambda x: k_tires * x ** 1.5 - k_v * (d - x), 0.0, d, xtol=1e-16, rtol=1e-15)
        tire_rate = 1.5 * k_tires * math.sqrt(delta)
        share = k_v / (k_v + tire_rate)  # d delta / d d
        damping = 2 * ground.c_z_N_s_m * (k_tires / k_c / 2) * share ** 2 \
            + unit.damping_N_s_m * math.cos(math.radians(unit.inclination_deg)) ** 2 * (1 - share) ** 2
        return k_tires * delta ** 1.5, 1 / (1 / tire_rate + 1 / k_v), damping

    def total(d):
        parts = [corner(d, k_c, front), corner(d, k_c, front), corner(d, 2 * k_c, rear)]
        return [sum(p[i] for p in parts) for i in range(3)]

    d_rest = brentq(lambda d: total(d)[0] - W, 1e-6, 0.1, xtol=1e-16, rtol=1e-15)
    _, k, c = total(d_rest)
    assert rest["q"]["z"] == pytest.approx(-d_rest, rel=1e-9)
    assert modes.frequencies_hz[0] == pytest.approx(math.sqrt(k / m) / (2 * math.pi), rel=1e-7)
    assert modes.damping_ratios[0] == pytest.approx(c / (2 * math.sqrt(k * m)), rel=1e-6)
    (bounce,) = modes.damped  # one degree of freedom: the damped eigenproblem agrees
    assert bounce.damping_ratio == pytest.approx(c / (2 * math.sqrt(k * m)), rel=1e-6)


def test_bounce_with_hub_masses_matches_the_characteristic_equation(paper):
    """z and the three hubs free: the bounce eigenvalue solves the closed-form characteristic equation

    m_p lambda^2 + sum_i Z_s (Z_g + m_h lambda^2) / (Z_s + Z_g + m_h lambda^2) = 0, with
    Z_s = (k + c lambda) cos^2(phi) the unit and Z_g = k_tan + c_z lambda the tire-ground element.
    """
    robot, ground = paper
    robot = dc.replace(robot, dofs=Dofs(locked=("x", "roll", "pitch", "bolt")))
    model = build_robot(robot, ground, azimuth_rad=0.0, elevation_rad=0.0)
    assert model.coordinates == ("z", *HUBS)
    rest = static_equilibrium(model)
    modes = linear_modes(model, rest)
    g = robot.gravity_m_s2
    front, rear = robot.suspension.front, robot.suspension.rear
    m_hubs = {"front_left": front.hub_mass_kg, "front_right": front.hub_mass_kg, "rear": rear.hub_mass_kg}
    m_platform = robot.bodies.total_mass() - sum(m_hubs.values())
    k_c = sup.series_hertz_coefficient(robot.tires.k_b, ground.k_z_N_m1_5)
    loads, deflections = rest["wheel_loads"], rest["wheel_deflections"]
    assert sum(loads.values()) == pytest.approx(robot.bodies.total_mass() * g, rel=1e-10)
    corners = []
    for unit, spec, wheels in (("front_left", front, ["front_left"]), ("front_right", front, ["front_right"]),
                               ("rear", rear, ["rear_left", "rear_right"])):
        cos2 = math.cos(math.radians(spec.inclination_deg)) ** 2
        # hub balance: the tires carry the unit's force and the hub's weight
        unit_force = rest["suspension_forces"][unit] * math.sqrt(cos2)
        assert sum(loads[w] for w in wheels) == pytest.approx(unit_force + m_hubs[unit] * g, rel=1e-9)
        k_tan = sum(1.5 * k_c * math.sqrt(deflections[w]) for w in wheels)
        corners.append((spec.stiffness_N_m * cos2, spec.damping_N_s_m * cos2, k_tan,
                        len(wheels) * ground.c_z_N_s_m, m_hubs[unit]))

    def characteristic(lam):
        total = m_platform * lam ** 2
        for k_v, c_v, k_tan, c_g, m_h in corners:
            Zs, Zg = k_v + c_v * lam, k_tan + c_g * lam + m_h * lam ** 2
            total += Zs * Zg / (Zs + Zg)
        return total

    bounce = [d for d in modes.damped if d.label == "z"]
    assert len(bounce) == 1 and bounce[0].damped_frequency_hz > 0
    lam = bounce[0].eigenvalue
    assert abs(characteristic(lam)) < 1e-9 * m_platform * abs(lam) ** 2
    print(f"\nbounce with hub masses: {bounce[0].natural_frequency_hz:.3f} Hz, zeta {bounce[0].damping_ratio:.3f}")


@pytest.mark.parametrize("translation_of", ["centre_of_mass", "turret_axis_at_ground"])
def test_body1_centre_of_mass_moves_by_its_lever_arm_in_a_small_pitch(paper, translation_of):
    """x_cg = x_ref + h pitch to first order (h: the centre of mass above O1, cg_m[2] of Table 2's
    body 1): the two points the coordinates can follow (robot.dofs.translation_of), by hand."""
    robot, ground = paper
    robot = dc.replace(robot, dofs=dc.replace(robot.dofs, translation_of=translation_of))
    m = build_robot(robot, ground, azimuth_rad=0.0, elevation_rad=0.0)
    h = robot.bodies.platform.cg_m[2]
    points = ca.Function("points", [m.q], [ca.vertcat(m.signals["body1_cg_x"], m.signals["turret_ground_x"],
                                                      m.signals["body1_cg_z"], m.signals["turret_ground_z"])])
    q = np.zeros(m.n)
    q[m.index("x")], q[m.index("pitch")] = 2e-4, 1e-4
    cg_x, o1_x, cg_z, o1_z = np.array(points(q)).ravel()
    assert cg_x - o1_x == pytest.approx(h * 1e-4, rel=1e-7)          # first order in pitch
    assert (cg_x if translation_of == "centre_of_mass" else o1_x) == pytest.approx(2e-4, rel=1e-12)
    assert cg_z - o1_z == pytest.approx(h * (math.cos(1e-4) - 1), abs=1e-15)   # second order


@pytest.mark.slow
@pytest.mark.interpreted
def test_both_reference_points_give_the_same_motion_of_the_centre_of_mass(tmp_path):
    """The coordinates are a choice of point, not of physics: with every translation free (y too:
    a locked y holds a different point in each convention, the centre of mass or O1, and moves the
    peaks by 0.1 %), simulating the single shot in either convention gives the same displacement of
    body 1's centre of mass (its peak from rest, to the integration tolerance), while the turret
    axis at ground level moves several times less."""
    from designopt.config import load_config
    from designopt.simulation.robot_run import simulate
    single = Path(__file__).resolve().parents[1] / "configs" / "paper_single_15deg.yaml"
    peaks = {}
    for point in ("centre_of_mass", "turret_axis_at_ground"):
        cfg, _ = load_config(single, ["simulation.duration_s=0.08", f"robot.dofs.translation_of={point}",
                                      "robot.dofs.lateral=true"])
        run = simulate(cfg)
        sig = dict(zip(run.model.signal_names, run.signals))
        peaks[point] = {name: float(np.max(np.abs(sig[name] - sig[name][0]))) for name in ("body1_cg_x", "turret_ground_x")}
    assert peaks["centre_of_mass"]["body1_cg_x"] == pytest.approx(peaks["turret_axis_at_ground"]["body1_cg_x"], rel=1e-5)
    assert peaks["centre_of_mass"]["turret_ground_x"] == pytest.approx(
        peaks["turret_axis_at_ground"]["turret_ground_x"], rel=1e-5)
    assert peaks["centre_of_mass"]["body1_cg_x"] > 2 * peaks["centre_of_mass"]["turret_ground_x"]


def test_check_damps_the_bolt_mode_by_the_mechanism_active_at_rest():
    """`check`'s linearization includes the carrier mechanism's velocity terms at rest (issue 17):
    the carrier sits in its front-stop contact, so the contact's Hunt-Crossley damping
    k d^n 8 (1 - e) / (5 e v_ref), the friction's smoothed rate friction_N / friction_speed and a
    driven part's resistance act on the bolt mode. Its modal damping ratio then equals
    C_bb / (2 omega M_bb) of that damping on the reduced mass M(X) at rest (the mode is the carrier
    on its stop; 2 %). Without the contact's damping and the friction only a driven part's
    resistance is left: zeta 0.02 against 0.16. The earlier linearization (the mechanism's force
    with its velocities zeroed, the carrier's mass alone) gave 582 Hz and 2e-3."""
    from designopt.config import load_config
    from designopt.model import mechanism as mm
    from designopt.schema import replace_path
    from designopt.simulation.robot_run import check_report
    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "paper_single_15deg.yaml")[0]

    def bolt_mode(cfg):
        report = check_report(cfg)
        bolt = next(m for m in report["modes"] if m["label"] == "bolt")
        mech = cfg.weapon.mechanism
        stop = mech.front_stop
        depth = -report["rest"]["q"]["bolt"]   # the carrier's travel at rest: into the front stop
        assert depth > 0
        v = ca.SX.sym("v")   # friction and the resistance of a part engaged from X = 0: their rate at V = 0
        resist = float(ca.Function("r", [v], [ca.jacobian(mm.resisting_force(-depth, v, mech), v)])(0))
        assert resist >= mech.friction_N / mech.friction_speed_m_s
        c = (stop.stiffness * depth ** stop.exponent * 8 * (1 - stop.restitution) / (5 * stop.restitution)
             / stop.reference_speed_m_s + resist)
        mass = float(ca.evalf(mm.reduced_mass(-depth, mech)))   # the carrier with the parts engaged at rest
        expected = c / (2 * 2 * math.pi * bolt["frequency_Hz"] * mass)
        return bolt["damping_ratio"], expected, report

    zeta, expected, report = bolt_mode(cfg)
    assert zeta == pytest.approx(expected, rel=2e-2)
    assert "front-stop contact (stiffness and its Hunt-Crossley damping)" in report["linearized_elements"]
    bare = replace_path(replace_path(cfg, "weapon.mechanism.front_stop.restitution", 1.0),
                        "weapon.mechanism.friction_N", 0.0)
    zeta_bare, expected_bare, _ = bolt_mode(bare)
    # the mode is not the carrier alone (pitch and z 2-3 % of its shape): the robot's own dampers add 2 %
    assert zeta_bare == pytest.approx(expected_bare, rel=5e-2)
    assert zeta_bare < zeta / 5
