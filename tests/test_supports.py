"""Checks of the support force laws (paper eqs. 12-21, NOTES items 2-4, 7) against closed forms."""

import math

import casadi as ca
import numpy as np
import pytest

from designopt.model import supports as sup

G = 9.81
TOTAL_MASS = 110 + 5.73 + 3.85 + 3.16 + 0.395  # Table 2, kg


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def fn(expr_builder, n_in=1):
    symbols = [ca.SX.sym(f"a{i}") for i in range(n_in)]
    return ca.Function("f", symbols, [expr_builder(*symbols)])


# --- series Hertz law (eqs. 17-19, NOTES 3) -------------------------------------------------


def test_series_coefficient_adds_deflections(rng):
    for _ in range(5):
        k_b, k_z, F = 10 ** rng.uniform(4, 8), 10 ** rng.uniform(4, 8), rng.uniform(1, 1e3)
        k_c = sup.series_hertz_coefficient(k_b, k_z)
        assert (F / k_c) ** (2 / 3) == pytest.approx((F / k_b) ** (2 / 3) + (F / k_z) ** (2 / 3), rel=1e-12)
    # equal elements in series: the same force needs 2x the deflection, k_c = k / 2^1.5
    assert sup.series_hertz_coefficient(8.0, 8.0) == pytest.approx(8.0 / 2 ** 1.5)


def test_notes_item_7_units_reading():
    """Table 1 read as kN/m^1.5 gives about 8 mm of static deflection per wheel; read as N/m^1.5, 0.79 m."""
    load = TOTAL_MASS * G / 4
    k_c = sup.series_hertz_coefficient(19e6, 485e3)
    sinkage = (load / k_c) ** (2 / 3)
    assert 7.5e-3 < sinkage < 8.5e-3
    literal = (load / sup.series_hertz_coefficient(19e3, 485.0)) ** (2 / 3)
    assert literal == pytest.approx(0.79, abs=0.01)
    tire, ground = sup.deflection_shares(load, 19e6, 485e3)
    assert float(tire + ground) == pytest.approx(sinkage, rel=1e-12)


def test_hertz_potential_derives_the_force():
    k_c = 4.3e5
    force = fn(lambda d: ca.gradient(sup.hertz_potential(k_c, d), d))
    stiffness = fn(lambda d: ca.hessian(sup.hertz_potential(k_c, d), d)[0])
    for d in (1e-5, 3e-3, 0.02):
        assert float(force(d)) == pytest.approx(k_c * d ** 1.5, rel=1e-12)
    for d in (0.0, -1e-3):  # C2 at first touch, nothing off the ground
        assert float(force(d)) == 0 and float(stiffness(d)) == 0
        assert float(sup.hertz_force(k_c, d)) == 0


def test_contact_gate():
    w = 1e-3
    gate = fn(lambda d: sup.contact_gate(d, w))
    slope = fn(lambda d: ca.gradient(sup.contact_gate(d, w), d))
    assert float(gate(-1e-3)) == 0 and float(gate(0)) == 0 and float(slope(0)) == 0
    assert float(gate(3 * w)) > 1 - 1e-7
    values = [float(gate(d)) for d in np.linspace(0, 4 * w, 40)]
    assert all(b >= a for a, b in zip(values, values[1:]))


def test_normal_force_is_unilateral_and_its_damping_dissipates(rng):
    k_c, c_z, w = 4.3e5, 2.5e3, 1e-3
    force = fn(lambda d, v: sup.normal_force(k_c, c_z, d, v, w), 2)
    damping = fn(lambda d, v: sup.normal_damping_force(k_c, c_z, d, v, w), 2)
    for d, v in zip(rng.uniform(-5e-3, 2e-2, 400), rng.uniform(-3, 3, 400)):
        F, Fd = float(force(d, v)), float(damping(d, v))
        assert F >= 0  # never pulls, also while rebounding fast
        assert Fd * v >= 0  # the dashpot only removes energy
        if d <= 0:
            assert F == 0
    # vanishes smoothly at first touch: no force jump for an impacting wheel
    assert float(force(1e-9, -2.0)) < 1e-3 and float(force(1e-9, 2.0)) < 1e-3
    # in deep contact it is the plain law k delta^1.5 + c delta_dot
    assert float(force(8e-3, 0.01)) == pytest.approx(k_c * 8e-3 ** 1.5 + c_z * 0.01, rel=1e-6)


def test_horizontal_ground_element():
    k, c, u, v = 3e5, 1.25e3, 2e-3, 0.1
    assert float(sup.horizontal_ground_potential(k, u, 1.0)) == pytest.approx(0.5 * k * u ** 2)
    assert float(sup.horizontal_ground_potential(k, u, 0.0)) == 0  # lifted wheel: no shear
    assert float(sup.horizontal_ground_damping_force(c, v, 1.0)) == pytest.approx(-c * v)


# --- footing (eqs. 12-15, NOTES 4), tire (eq. 20), soils ------------------------------------


def test_footing_coefficients_closed_form():
    E, nu, rho, r0 = 26e6, 0.3, 1800.0, 0.05
    G_ = E / (2 * (1 + nu))
    f = sup.footing_coefficients(E, nu, rho, r0)
    assert sup.shear_modulus(E, nu) == pytest.approx(1e7)
    assert f.k_z == pytest.approx(4 * 1e7 * 0.05 / 0.7)
    assert f.c_z == pytest.approx(3.4 * 0.05 ** 2 * math.sqrt(rho * 1e7) / 0.7)
    assert f.k_x == pytest.approx(32 * 0.7 * 1e7 * 0.05 / (7 - 2.4))
    # Lysmer's analog: c = 0.85 r0 sqrt(rho/G) k_z vertically, 0.576 r0 sqrt(rho/G) k_x horizontally
    assert f.c_z == pytest.approx(0.85 * r0 * math.sqrt(rho / G_) * f.k_z)
    assert f.c_x == pytest.approx(0.576 * r0 * math.sqrt(rho / G_) * f.k_x, rel=2e-3)  # 18.4 is 0.576 x 32 rounded


def test_hertz_from_linear_keeps_the_static_sinkage():
    k_lin, F = 8.8e5, 302.0
    k_h = sup.hertz_from_linear(k_lin, F)
    assert (F / k_h) ** (2 / 3) == pytest.approx(F / k_lin, rel=1e-12)


def test_tire_coefficient_eq_20():
    k_b = sup.tire_hertz_coefficient(10e6, 0.08, 0.125, 0.03)
    assert k_b == pytest.approx(math.sqrt(32) * 10e6 * 0.08 * math.sqrt(0.125) / 0.09)
    assert 1.5e7 < k_b < 2.0e7  # the same order as Table 1's k_b read in kN/m^1.5 (NOTES 7)


def test_soil_presets_are_physical():
    for name, soil in sup.SOIL_PRESETS.items():
        assert 1e6 < soil.youngs_modulus < 1e9, name
        assert 0 < soil.poisson_ratio < 0.5, name
        assert 1200 < soil.density < 2500, name
        assert soil.source
    stiff = [sup.footing_coefficients(s.youngs_modulus, s.poisson_ratio, s.density, 0.04).k_z
             for s in (sup.SOIL_PRESETS["loose_sand"], sup.SOIL_PRESETS["dense_sand"], sup.SOIL_PRESETS["gravel"])]
    assert stiff == sorted(stiff)


# --- suspension (eq. 21, NOTES 2) and the massless hub ---------------------------------------


def test_suspension_unit():
    phi = math.radians(20)
    assert sup.suspension_compression(0.01, phi) == pytest.approx(0.01 * math.cos(phi))
    assert sup.suspension_vertical_stiffness(1e6, phi) == pytest.approx(1e6 * math.cos(phi) ** 2)
    assert sup.suspension_potential(1e6, 1e-3) == pytest.approx(0.5)
    assert sup.suspension_dissipation(300.0, 0.1) == pytest.approx(1.5)
    assert sup.suspension_force(1e6, 300.0, 1e-3, 0.1) == pytest.approx(1030.0)


@pytest.mark.parametrize("k_c, k_v", [(4.3e5, 1.1e6), (4.3e5, 2e4), (8.6e5, 1.4e6), (1e8, 1e3), (1e3, 1e8)])
def test_series_split_balances_the_hub(k_c, k_v):
    d = ca.SX.sym("d")
    delta, s = sup.series_split(d, k_c, k_v)
    energy = sup.hertz_potential(k_c, delta) + 0.5 * k_v * s ** 2
    f = ca.Function("f", [d], [delta, s, ca.gradient(energy, d), ca.hessian(energy, d)[0]])
    for value in np.geomspace(1e-7, 0.3, 25):
        dl, sl, force, stiffness = (float(v) for v in f(value))
        assert dl + sl == pytest.approx(value, rel=1e-13)
        F = k_c * dl ** 1.5
        assert k_v * sl == pytest.approx(F, rel=1e-10)  # massless hub: both springs carry F
        assert force == pytest.approx(F, rel=1e-9)  # the energy's gradient is the corner force
        tangent = 1 / (1 / (1.5 * k_c * dl ** 0.5) + 1 / k_v)  # series of the tangent rates
        assert stiffness == pytest.approx(tangent, rel=1e-7)
    for value in (0.0, -1e-3):  # in the air: nothing, and no NaN in the derivatives
        out = [float(v) for v in f(value)]
        assert out == [0.0, 0.0, 0.0, 0.0]
