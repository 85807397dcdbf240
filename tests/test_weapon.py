"""Physics of the weapon model: ballistics, after-effect, gas system, carrier, and its derivatives."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.engine.hybrid import HybridSystem, Phase
from designopt.model import ballistics as ib
from designopt.model import rigid_mount as rm
from designopt.model.mechanism import driven_momentum_ratio
from designopt.schema import replace_path
from designopt.simulation.weapon_run import PAPER_VALUES, WeaponModel, energy_balance

ROOT = Path(__file__).resolve().parents[1]
I = rm.STATES.index


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "configs" / "bren2_ss109.yaml")[0]


@pytest.fixture(scope="module")
def run(cfg):
    model = WeaponModel.build(cfg)
    traj = model.simulate(1)
    return model, traj, model.numeric_metrics(traj, 1)[0]


def test_paper_values_reproduced(run):
    """Acceptance: p_max and v0 within 1 % of the paper's model, cycle, v_max, stroke within 2 %."""
    _, _, m = run
    for name, tol in [("p_max_Pa", 0.01), ("v_muzzle_m_s", 0.01), ("t_cycle_s", 0.02),
                      ("bolt_v_max_m_s", 0.02), ("bolt_stroke_m", 0.02)]:
        assert abs(m[name] / PAPER_VALUES[name] - 1) < tol, (name, m[name])


def test_energy_balance_in_bore(run):
    """Released energy = gas internal energy + work on the projectile (no heat loss), to 1e-6."""
    model, traj, _ = run
    assert abs(energy_balance(model, traj)) < 1e-6


def test_energy_balance_detects_a_wrong_momentum_equation(cfg):
    """The balance is not an identity: a projectile equation with the wrong phi breaks it."""
    ballistics = cfg.weapon.ballistics
    # a sham model: accelerate with phi_1 + 0.05 while Resal's equation keeps phi_1
    wrong = dataclasses.replace(ballistics, secondary_work_phi1=ballistics.secondary_work_phi1 + 0.05)
    z = ca.SX.sym("z"); v = ca.SX.sym("v"); l = ca.SX.sym("l"); w = ca.SX.sym("w")
    p = ib.mean_pressure(z, v, l, ballistics)
    rhs = ca.vertcat(ib.burn_rate(z, p, ballistics), ib.projectile_acceleration(p, wrong), v,
                     ballistics.bore_area_m2 * p * v)
    F = ca.integrator("F", "cvodes", {"x": ca.vertcat(z, v, l, w), "ode": rhs}, 0, 6.5e-4,
                      {"reltol": 1e-10, "abstol": 1e-12})
    x = np.asarray(F(x0=[ib.initial_z(ballistics), 0, 0, 0])["xf"]).ravel()
    released = float(ib.released_energy(x[0], ballistics))
    internal = float(ib.gas_internal_energy(x[0], x[1], x[2], ballistics))
    assert abs((internal + x[3] - released) / released) > 1e-3


def test_psi_is_exactly_one_when_burnt(cfg, run):
    ballistics = cfg.weapon.ballistics
    for z in (1.0, 1.0 + 1e-12, 1.3, 2.0):
        assert float(ib.form_function(z, ballistics)) == 1.0
    assert float(ib.form_function(1 - 1e-12, ballistics)) == pytest.approx(1.0, abs=1e-11)
    _, traj, _ = run
    z_exit = traj.x_ends()[I("burnt_thickness"), traj.phase_ends("bore_open")[0]]
    assert z_exit >= 1.0 and float(ib.form_function(z_exit, ballistics)) == 1.0
    # burning stops: z is frozen after burnout
    assert float(ib.burn_rate(1.0, 3e8, ballistics)) == 0.0


def test_no_motion_below_shot_start_pressure(cfg):
    """With an igniter, the projectile stays put until the mean pressure reaches p_0."""
    c = replace_path(cfg, "weapon.ballistics.ignition_pressure_Pa", 4e6)
    model = WeaponModel.build(c)
    traj = model.simulate(1)
    assert traj.segments[0].phase == "pre_start"
    pre = traj.phase_index == 0
    assert np.all(traj.x[I("projectile_velocity"), pre] == 0)
    assert np.all(traj.x[I("projectile_travel"), pre] == 0)
    p_at_start = float(ib.mean_pressure(traj.segments[1].x_start[I("burnt_thickness")], 0, 0, c.weapon.ballistics))
    assert p_at_start == pytest.approx(c.weapon.ballistics.shot_start_pressure_Pa, rel=1e-5)
    # pressure rises monotonically through the pre-start phase
    p = [float(ib.mean_pressure(zz, 0, 0, c.weapon.ballistics)) for zz in traj.x[I("burnt_thickness"), pre]]
    assert np.all(np.diff(p) > 0) and p[-2] < c.weapon.ballistics.shot_start_pressure_Pa


def test_constant_pressure_closed_form(cfg):
    """Under a constant pressure p_c: v = S p t / (phi q), l = v t / 2, z = z_0 + p^nu t / I_e.

    Shot exit at travel l_d: t = sqrt(2 l_d phi q / (S p_c)), v = sqrt(2 S p_c l_d / (phi q)).
    """
    b = cfg.weapon.ballistics
    p_c = 2.0e8
    x = ca.SX.sym("x", 4)  # t, z, v, l
    par = ca.SX.sym("p", 0)
    rhs = ca.vertcat(1, ib.burn_rate(x[1], p_c, b), ib.projectile_acceleration(p_c, b), x[2])
    phase = Phase("bore", ca.Function("f", [x, par], [rhs]),
                  ca.Function("g", [x, par], [b.travel_to_muzzle_m - x[3]]), 2e-3, 1e-5)
    sys_ = HybridSystem([phase], [], [1e-3, 1, 1e3, 0.1], 0, rtol=1e-10, atol=1e-12)
    traj = sys_.simulate([0, 0.01, 0, 0], [], ["bore"])
    phi = ib.phi(b)
    t_exit = np.sqrt(2 * b.travel_to_muzzle_m * phi * b.projectile_mass_kg / (b.bore_area_m2 * p_c))
    v_exit = np.sqrt(2 * b.bore_area_m2 * p_c * b.travel_to_muzzle_m / (phi * b.projectile_mass_kg))
    assert traj.x_final[0] == pytest.approx(t_exit, rel=1e-8)
    assert traj.x_final[2] == pytest.approx(v_exit, rel=1e-8)
    assert traj.x_final[1] == pytest.approx(0.01 + p_c * t_exit / b.burn_coefficient, rel=1e-8)


def test_recoil_impulse_is_projectile_and_gas_momentum(cfg, run):
    """In the bore the barrel receives q v0 + omega v0 / 2 (Lagrange's linear gas velocity);
    over the cycle the gas impulse is q v0 + beta omega v0 (beta: the gas-velocity coefficient,
    SAAMI 1.75), Bravin's b being chosen so (eq. 27 to infinity)."""
    model, traj, m = run
    b = cfg.weapon.ballistics
    beta = cfg.weapon.after_effect.gas_velocity_coefficient
    v0 = m["v_muzzle_m_s"]
    q, omega = b.projectile_mass_kg, b.charge_mass_kg
    assert m["impulse_in_bore_Ns"] == pytest.approx(q * v0 + 0.5 * omega * v0, rel=1e-6)
    i_total = traj.x_ends()[I("impulse_barrel"), -1]
    assert i_total == pytest.approx(q * v0 + beta * omega * v0, rel=1e-5)
    # the I_02 of eq. 27 (to tau) is the after-effect share less the tail beyond tau
    assert m["impulse_in_bore_Ns"] + m["impulse_after_effect_Ns"] == pytest.approx(i_total, rel=1e-3)
    # F_sum over the cycle (ignition to the next ignition) is the momentum the weapon gives its mount:
    # the barrel's impulse less the carrier group's momentum left at the cycle's end (in battery, the
    # carrier still rings in the front-stop contact: about -3 cm/s, 0.2 % of the impulse)
    x_end = traj.x_ends()[:, traj.phase_ends(model.mount.round_phases[-1])[0]]
    mech = cfg.weapon.mechanism   # (m_5 + sum m_i K_i) V: a part engaged from X = 0 still counts in battery
    group = float(mech.carrier_mass_kg + driven_momentum_ratio(x_end[I("carrier_travel")], mech)) \
        * x_end[I("carrier_velocity")]
    assert m["impulse_recoil_Ns"] == pytest.approx(i_total - group, rel=1e-6)
    assert m["impulse_recoil_Ns"] == pytest.approx(q * v0 + beta * omega * v0, rel=3e-3)


def test_halving_tolerances_changes_summary_by_less_than_0p1_percent(cfg, run):
    _, _, m = run
    tight = replace_path(replace_path(cfg, "integration.rtol", cfg.integration.rtol / 2),
                         "integration.atol", cfg.integration.atol / 2)
    model = WeaponModel.build(tight)
    m2 = model.numeric_metrics(model.simulate(1), 1)[0]
    for name, value in m.items():
        assert abs(m2[name] - value) <= 1e-3 * abs(value) + 1e-12, name


def test_metric_jacobian_matches_central_differences(cfg):
    """Event times and peaks are differentiated exactly: AD against central FD.

    h = 1 % of each parameter: smaller steps drown in the integrator's tolerance-level noise
    (at h = 1e-4 the FD of t_cycle scatters by 25 %), larger ones in curvature."""
    paths = ["weapon.ballistics.burn_coefficient", "weapon.gas_system.discharge_coefficient",
             "weapon.mechanism.spring_preload_N"]
    names = ["p_max_Pa", "v_muzzle_m_s", "t_cycle_s", "bolt_v_max_m_s", "bolt_stroke_m"]
    model = WeaponModel.build(cfg, paths)
    F = model.metric_function(names)
    theta = model.theta
    J = F.jacobian_at(theta)
    for j in range(len(paths)):
        h = 1e-2 * theta[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h; tm[j] -= h
        fd = (np.asarray(F(tp)).ravel() - np.asarray(F(tm)).ravel()) / (2 * h)
        # derivatives far below unit elasticity (|d ln out / d ln in| < 1e-4) only need to be small
        negligible = 1e-4 * np.abs(np.asarray(F(theta)).ravel()) / np.abs(theta[j])
        err = np.abs(J[:, j] - fd)
        assert np.all(err <= 2e-2 * np.abs(fd) + negligible), (paths[j], J[:, j], fd)


def test_burst_rounds_repeat(cfg):
    """In automatic fire every round starts in battery with a fresh cartridge: the rounds agree."""
    model = WeaponModel.build(cfg)
    per = model.numeric_metrics(model.simulate(3), 3)
    for r in per[1:]:
        assert r["v_muzzle_m_s"] == pytest.approx(per[0]["v_muzzle_m_s"], rel=1e-6)
        assert r["t_cycle_s"] == pytest.approx(per[0]["t_cycle_s"], rel=0.02)


def test_reduced_mass_slows_the_carrier(cfg):
    """A heavier driven part (larger m K^2 / eta) slows the carrier while it is driven and
    lengthens the cycle; Blagonravov's equation keeps the kinetic energy at engagement, so the
    stroke, set by energy, barely changes."""
    base = WeaponModel.build(cfg)
    tb = base.simulate(1)
    mb = base.numeric_metrics(tb, 1)[0]
    parts = cfg.weapon.mechanism.driven_parts
    heavy = replace_path(cfg, "weapon.mechanism.driven_parts[2].mass_kg", parts[2].mass_kg * 2)
    model = WeaponModel.build(heavy)
    th = model.simulate(1)
    mh = model.numeric_metrics(th, 1)[0]
    x_probe = 0.5 * (parts[2].engaged_from_m + cfg.weapon.mechanism.buffer_travel_m)

    def speed_at(traj):
        rearward = traj.phase_index == traj.phase_ends("rearward")[0]
        return np.interp(x_probe, traj.x[I("carrier_travel"), rearward], traj.x[I("carrier_velocity"), rearward])

    assert speed_at(th) < 0.97 * speed_at(tb)
    assert mh["t_cycle_s"] > 1.02 * mb["t_cycle_s"]
    assert mh["bolt_stroke_m"] == pytest.approx(mb["bolt_stroke_m"], rel=0.01)


@pytest.mark.slow
def test_collocation_agrees_with_cvodes_and_converges_with_the_mesh(cfg, run):
    """The second transcription (Radau IIA collocation on a fixed mesh) gives the same cycle, and
    doubling the mesh (halving every element) changes the summary by less than 0.5 %."""
    _, _, m_cvodes = run
    def metrics(c):
        model = WeaponModel.build(c)
        return model.numeric_metrics(model.simulate(1), 1)[0]

    coll = replace_path(cfg, "integration.method", "collocation")
    m1 = metrics(coll)
    m2 = metrics(replace_path(coll, "integration.max_step_scale", 0.5))
    for name in PAPER_VALUES:
        assert m1[name] == pytest.approx(m_cvodes[name], rel=1e-2), name
        assert m2[name] == pytest.approx(m1[name], rel=5e-3), name


def test_weapon_table_sets_the_paper_model_beside_what_the_paper_measured():
    """The calibration's targets are the paper's model values (so the model column reads ~0 %);
    the measured column gives the error against the test barrel, the manufacturer and the camera."""
    from designopt.cli.weapon_cmd import comparison_table
    from designopt.simulation.weapon_run import PAPER_MEASURED
    metrics = dict(PAPER_VALUES)
    rows = comparison_table(metrics, PAPER_VALUES, measured=PAPER_MEASURED)
    assert "measured" in rows[0]
    p_row = next(r for r in rows if r.startswith("p_max_Pa"))
    assert p_row.split()[3] == "0.000%" and float(p_row.split()[-1].rstrip("%")) == pytest.approx(
        100 * (347.11 / 350 - 1), abs=1e-3)
    assert PAPER_MEASURED["bolt_v_max_m_s"] == 6.45 and PAPER_MEASURED["v_muzzle_m_s"] == 870.0
