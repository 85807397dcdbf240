"""Textbook checks of the symbolic Lagrange builder (eqs. 1-11) and the kinematics helpers.

Each case builds a system only from bodies, energies and forces, lets the builder derive the
equations of motion, and compares them at random states with the closed-form equations.
"""

import casadi as ca
import numpy as np
import pytest

from designopt.model import kinematics as kin
from designopt.model.lagrange import (RigidBody, generalized_force, generalized_moment, gravity_potential,
                                      kinetic_energy, lagrange_equations, rayleigh_dissipation, spring_potential)

G = 9.81
N_SAMPLES = 5
# A full, non-diagonal inertia tensor (positive definite, satisfies the triangle inequalities).
INERTIA = np.array([[0.30, 0.02, -0.04], [0.02, 0.50, 0.03], [-0.04, 0.03, 0.40]])


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


def evaluate(expr, symbols, values):
    """Numeric value of ``expr`` at ``symbols = values``, as a 2-D numpy array."""
    return ca.Function("f", list(symbols), [expr])(*values).full()


def euler_zyx(phi, theta, psi):
    """Body-to-world rotation for yaw psi, then pitch theta, then roll phi."""
    return kin.rot_z(psi) @ kin.rot_y(theta) @ kin.rot_x(phi)


# --- kinematics -------------------------------------------------------------------------


def test_rotations_are_proper_and_right_handed(rng):
    a = ca.SX.sym("a")
    e_x, e_y, e_z = (ca.DM.eye(3)[:, i] for i in range(3))
    for value in rng.uniform(-np.pi, np.pi, N_SAMPLES):
        c, s = np.cos(value), np.sin(value)
        for rot in (kin.rot_x, kin.rot_y, kin.rot_z):
            R = evaluate(rot(a), [a], [value])
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
            assert np.linalg.det(R) == pytest.approx(1.0)
        # A positive angle turns the next axis towards the one after it (x -> y -> z -> x).
        np.testing.assert_allclose(evaluate(kin.rot_x(a) @ e_y, [a], [value]).ravel(), [0, c, s], atol=1e-14)
        np.testing.assert_allclose(evaluate(kin.rot_y(a) @ e_z, [a], [value]).ravel(), [s, 0, c], atol=1e-14)
        np.testing.assert_allclose(evaluate(kin.rot_z(a) @ e_x, [a], [value]).ravel(), [c, s, 0], atol=1e-14)


def test_angular_velocity_of_euler_angles(rng):
    """Body rates of z-y-x Euler angles: p = phi' - psi' s_theta, q = ..., r = ... (textbook)."""
    angles = ca.SX.sym("angles", 3)
    rates = ca.SX.sym("rates", 3)
    R = euler_zyx(*ca.vertsplit(angles))
    omega_body = kin.angular_velocity_body(R, angles, rates)
    omega_world = kin.angular_velocity_world(R, angles, rates)
    for _ in range(N_SAMPLES):
        (phi, theta, psi), (dphi, dtheta, dpsi) = rng.uniform(-1.3, 1.3, 3), rng.normal(size=3)
        expected_body = [
            dphi - dpsi * np.sin(theta),
            dtheta * np.cos(phi) + dpsi * np.cos(theta) * np.sin(phi),
            -dtheta * np.sin(phi) + dpsi * np.cos(theta) * np.cos(phi),
        ]
        values = [[phi, theta, psi], [dphi, dtheta, dpsi]]
        np.testing.assert_allclose(evaluate(omega_body, [angles, rates], values).ravel(), expected_body, atol=1e-13)
        R_num = evaluate(R, [angles], [values[0]])
        np.testing.assert_allclose(
            evaluate(omega_world, [angles, rates], values).ravel(), R_num @ expected_body, atol=1e-13
        )


# --- 1. mass, spring, damper ------------------------------------------------------------


def test_mass_spring_damper(rng):
    """m x'' + c x' + k x = F, with symbolic m, k, c, F (design parameters stay free)."""
    x, x_rate = ca.SX.sym("x"), ca.SX.sym("x_rate")
    m, k, c, F = (ca.SX.sym(name) for name in ("m", "k", "c", "F"))
    cart = RigidBody.point_mass("cart", m, ca.vertcat(x, 0, 0))
    eom = lagrange_equations(
        T=kinetic_energy([cart], x, x_rate),
        Pi=spring_potential(k, x) + gravity_potential([cart]),
        D=rayleigh_dissipation(c, x, x, x_rate),
        Q=generalized_force(ca.vertcat(F, 0, 0), cart.position, x),
        q=x,
        qdot=x_rate,
    )
    symbols = [x, x_rate, m, k, c, F]
    for _ in range(N_SAMPLES):
        xv, vv = rng.normal(size=2)
        mv, kv, cv, Fv = rng.uniform(0.5, 5.0, 4)
        values = [xv, vv, mv, kv, cv, Fv]
        assert evaluate(eom.M, symbols, values).item() == pytest.approx(mv)
        assert evaluate(eom.bias, symbols, values).item() == pytest.approx(cv * vv + kv * xv)
        assert evaluate(eom.Q, symbols, values).item() == pytest.approx(Fv)
        assert evaluate(eom.qddot(), symbols, values).item() == pytest.approx((Fv - cv * vv - kv * xv) / mv)
        qddot = ca.SX.sym("qddot")
        residual = evaluate(eom.residual(qddot), symbols + [qddot], values + [(Fv - cv * vv - kv * xv) / mv])
        assert residual.item() == pytest.approx(0.0, abs=1e-12)


# --- 2. compound pendulum ---------------------------------------------------------------


def pendulum(mass=2.0, com_distance=0.4):
    """Rigid body pivoting about the world y axis at the origin, hanging along -z at rest."""
    theta, theta_rate = ca.SX.sym("theta"), ca.SX.sym("theta_rate")
    R = kin.rot_y(theta)
    body = RigidBody("pendulum", mass, INERTIA, R @ ca.DM([0, 0, -com_distance]), R)
    return theta, theta_rate, body


def test_compound_pendulum(rng):
    """(J_c + m l^2) theta'' + m g l sin(theta) = 0; only I_yy of the full tensor enters."""
    m, l = 2.0, 0.4
    theta, theta_rate, body = pendulum(m, l)
    eom = lagrange_equations(
        kinetic_energy([body], theta, theta_rate), gravity_potential([body], g=G), 0, None, theta, theta_rate
    )
    J_pivot = INERTIA[1, 1] + m * l**2
    for th, rate in zip(rng.uniform(-3, 3, N_SAMPLES), rng.normal(size=N_SAMPLES)):
        values = [th, rate]
        assert evaluate(eom.M, [theta, theta_rate], values).item() == pytest.approx(J_pivot)
        assert evaluate(eom.K, [theta], [th]).item() == pytest.approx(m * G * l * np.sin(th))
        assert evaluate(eom.C_times_qdot, [theta, theta_rate], values).item() == pytest.approx(0.0, abs=1e-12)
        assert evaluate(eom.qddot(), [theta, theta_rate], values).item() == pytest.approx(
            -m * G * l * np.sin(th) / J_pivot
        )
        assert evaluate(eom.energy, [theta, theta_rate], values).item() == pytest.approx(
            0.5 * J_pivot * rate**2 - m * G * l * np.cos(th)
        )


# --- 3. bar on two vertical springs -----------------------------------------------------


def test_bar_on_two_springs(rng):
    """Heave z and pitch theta of a bar on springs k1 (front, at +a) and k2 (rear, at -b)."""
    m, J, k1, k2, a, b = 12.0, 0.8, 3.0e4, 5.0e4, 0.6, 0.4
    z, theta = ca.SX.sym("z"), ca.SX.sym("theta")
    q, qdot = ca.vertcat(z, theta), ca.SX.sym("qdot", 2)
    R = kin.rot_y(theta)
    inertia = np.diag([0.3, J, 0.9])
    inertia[0, 2] = inertia[2, 0] = 0.05  # products of inertia off the pitch axis do not enter
    bar = RigidBody("bar", m, inertia, ca.vertcat(0, 0, z), R)
    front = bar.position + R @ ca.DM([a, 0, 0])
    rear = bar.position + R @ ca.DM([-b, 0, 0])
    # Springs stay vertical and are unstretched at z = theta = 0; dl is the height of the mount.
    dl = ca.vertcat(front[2], rear[2])
    eom = lagrange_equations(
        kinetic_energy([bar], q, qdot),
        spring_potential(ca.DM([k1, k2]), dl) + gravity_potential([bar], g=G),
        0,
        None,
        q,
        qdot,
    )
    stiffness_at_rest = evaluate(ca.jacobian(eom.K, q), [q], [[0, 0]])
    np.testing.assert_allclose(
        stiffness_at_rest, [[k1 + k2, -k1 * a + k2 * b], [-k1 * a + k2 * b, k1 * a**2 + k2 * b**2]], rtol=1e-14
    )
    for _ in range(N_SAMPLES):
        zv, th = rng.uniform(-0.05, 0.05), rng.uniform(-1.2, 1.2)  # large angles included
        rates = rng.normal(size=2)
        values = [[zv, th], rates]
        np.testing.assert_allclose(evaluate(eom.M, [q, qdot], values), np.diag([m, J]), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(evaluate(eom.C_times_qdot, [q, qdot], values).ravel(), 0, atol=1e-12)
        dl1, dl2 = zv - a * np.sin(th), zv + b * np.sin(th)
        expected_K = [k1 * dl1 + k2 * dl2 + m * G, (-k1 * dl1 * a + k2 * dl2 * b) * np.cos(th)]
        np.testing.assert_allclose(evaluate(eom.K, [q], [values[0]]).ravel(), expected_K, rtol=1e-12)


# --- 4. free rigid body -----------------------------------------------------------------


def free_body():
    position, angles = ca.SX.sym("position", 3), ca.SX.sym("angles", 3)
    q = ca.vertcat(position, angles)
    qdot = ca.SX.sym("qdot", 6)
    body = RigidBody("body", 7.5, INERTIA, position, euler_zyx(*ca.vertsplit(angles)))
    return q, qdot, body


def random_state(rng):
    """A state away from the z-y-x gimbal lock at theta = +-pi/2."""
    q0 = np.concatenate([rng.normal(size=3), rng.uniform(-1.0, 1.0, 3)])
    return q0, 0.5 * rng.normal(size=6)


def test_free_body_mass_matrix_and_euler_equations(rng):
    """M is symmetric positive definite; the EOM reproduce Euler's I w' + w x I w = 0 and r'' = 0."""
    q, qdot, body = free_body()
    eom = lagrange_equations(kinetic_energy([body], q, qdot), 0, 0, None, q, qdot)
    qddot = eom.qddot()
    omega = kin.angular_velocity_body(body.rotation, q, qdot)
    omega_rate = ca.jacobian(omega, q) @ qdot + ca.jacobian(omega, qdot) @ qddot
    euler_residual = INERTIA @ omega_rate + ca.cross(omega, INERTIA @ omega)
    for _ in range(N_SAMPLES):
        values = random_state(rng)
        M = evaluate(eom.M, [q], [values[0]])
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 0
        np.testing.assert_allclose(evaluate(qddot[:3], [q, qdot], values).ravel(), 0, atol=1e-13)
        np.testing.assert_allclose(evaluate(euler_residual, [q, qdot], values).ravel(), 0, atol=1e-13)


def test_free_body_conserves_energy_and_angular_momentum(rng):
    q, qdot, body = free_body()
    eom = lagrange_equations(kinetic_energy([body], q, qdot), 0, 0, None, q, qdot)
    A = body.rotation
    velocity = kin.point_velocity(body.position, q, qdot)
    angular_momentum_world = A @ INERTIA @ A.T @ kin.angular_velocity_world(A, q, qdot) + body.mass * ca.cross(
        body.position, velocity
    )
    invariants = ca.Function("invariants", [eom.state], [eom.energy, angular_momentum_world])
    t_out = np.linspace(0.0, 2.0, 41)[1:]
    simulate = ca.integrator(
        "simulate", "cvodes", {"x": eom.state, "ode": eom.ode()}, 0.0, t_out, {"reltol": 1e-10, "abstol": 1e-12}
    )
    x0 = np.concatenate(random_state(rng))
    trajectory = simulate(x0=x0)["xf"].full()
    assert np.abs(trajectory[3:6]).max() < 1.45  # stayed clear of the gimbal lock
    E0, H0 = (v.full().ravel() for v in invariants(x0))
    for x in trajectory.T:
        E, H = (v.full().ravel() for v in invariants(x))
        assert abs(E - E0) / E0 < 1e-8
        np.testing.assert_allclose(H, H0, rtol=0, atol=1e-8 * np.linalg.norm(H0))


# --- 5. slider on a rotating arm --------------------------------------------------------


def test_slider_on_rotating_arm(rng):
    """Coriolis and centripetal terms of a mass sliding on an arm turning about the vertical:

    (J_arm + m_a d^2 + J_s + m_s r^2) phi'' + 2 m_s r r' phi' = tau
    m_s r'' - m_s r phi'^2 + k (r - r0) = F
    """
    m_arm, d, m_s, k, r0 = 3.0, 0.25, 1.5, 200.0, 0.3
    inertia_arm = INERTIA
    inertia_slider = np.array([[0.01, 0.0, 0.002], [0.0, 0.02, 0.0], [0.002, 0.0, 0.015]])
    phi, r = ca.SX.sym("phi"), ca.SX.sym("r")
    tau, F = ca.SX.sym("tau"), ca.SX.sym("F")
    q, qdot = ca.vertcat(phi, r), ca.SX.sym("qdot", 2)
    R = kin.rot_z(phi)
    arm = RigidBody("arm", m_arm, inertia_arm, R @ ca.DM([d, 0, 0]), R)
    slider = RigidBody("slider", m_s, inertia_slider, R @ ca.vertcat(r, 0, 0), R)
    bodies = [arm, slider]
    eom = lagrange_equations(
        kinetic_energy(bodies, q, qdot),
        spring_potential(k, r - r0) + gravity_potential(bodies, g=G),
        0,
        generalized_moment(ca.vertcat(0, 0, tau), arm.rotation, q, qdot)
        + generalized_force(R @ ca.vertcat(F, 0, 0), slider.position, q),
        q,
        qdot,
    )
    symbols = [q, qdot, tau, F]
    for _ in range(N_SAMPLES):
        (phv, rv), (dphi, dr) = [rng.uniform(-3, 3), rng.uniform(0.1, 0.6)], rng.normal(size=2)
        tv, Fv = rng.normal(size=2)
        values = [[phv, rv], [dphi, dr], tv, Fv]
        J_total = inertia_arm[2, 2] + m_arm * d**2 + inertia_slider[2, 2] + m_s * rv**2
        M_expected = np.diag([J_total, m_s])
        C_expected = [2 * m_s * rv * dr * dphi, -m_s * rv * dphi**2]
        K_expected = [0, k * (rv - r0)]
        np.testing.assert_allclose(evaluate(eom.M, symbols, values), M_expected, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(evaluate(eom.C_times_qdot, symbols, values).ravel(), C_expected, atol=1e-12)
        np.testing.assert_allclose(evaluate(eom.K, symbols, values).ravel(), K_expected, atol=1e-12)
        np.testing.assert_allclose(evaluate(eom.Q, symbols, values).ravel(), [tv, Fv], atol=1e-14)
        qddot_expected = (np.array([tv, Fv]) - C_expected - K_expected) / np.diag(M_expected)
        np.testing.assert_allclose(evaluate(eom.qddot(), symbols, values).ravel(), qddot_expected, rtol=1e-12)


# --- 6. generalized forces and moments --------------------------------------------------


def test_generalized_force_and_moment_on_pendulum(rng):
    """A horizontal force +F x at the tip (length L below the pivot) gives Q = -F L cos(theta):
    rot_y swings the tip towards -x. A torque about +y gives Q = torque."""
    L = 0.7
    theta, theta_rate, body = pendulum()
    F, torque = ca.SX.sym("F"), ca.SX.sym("torque")
    tip = body.rotation @ ca.DM([0, 0, -L])
    Q_force = generalized_force(ca.vertcat(F, 0, 0), tip, theta)
    Q_moment = generalized_moment(ca.vertcat(0, torque, 0), body.rotation, theta, theta_rate)
    for th, Fv, tv in rng.uniform(-3, 3, (N_SAMPLES, 3)):
        assert evaluate(Q_force, [theta, F], [th, Fv]).item() == pytest.approx(-Fv * L * np.cos(th))
        assert evaluate(Q_moment, [theta, theta_rate, torque], [th, 0.0, tv]).item() == pytest.approx(tv)


def test_generalized_moment_on_euler_angles(rng):
    """dw/dqdot for z-y-x angles: roll about the body x axis, pitch about the once-turned y axis,
    yaw about world z; and a force off the centre of mass equals a force plus a moment."""
    q, qdot, body = free_body()
    angles = q[3:]
    phi, theta, psi = ca.vertsplit(angles)
    A = body.rotation
    moment, force = ca.SX.sym("moment", 3), ca.SX.sym("force", 3)
    Q_moment = generalized_moment(moment, A, q, qdot)
    axes = ca.horzcat(A[:, 0], kin.rot_z(psi)[:, 1], ca.DM([0, 0, 1]))
    expected = ca.vertcat(ca.DM.zeros(3), axes.T @ moment)
    offset_body = ca.DM([0.2, -0.1, 0.35])
    point = body.position + A @ offset_body
    Q_offset = generalized_force(force, point, q)
    Q_equivalent = generalized_force(force, body.position, q) + generalized_moment(
        ca.cross(A @ offset_body, force), A, q, qdot
    )
    for _ in range(N_SAMPLES):
        q0, _ = random_state(rng)
        values = [q0, rng.normal(size=3), rng.normal(size=3)]
        symbols = [q, moment, force]
        np.testing.assert_allclose(
            evaluate(Q_moment, symbols, values), evaluate(expected, symbols, values), atol=1e-14
        )
        np.testing.assert_allclose(
            evaluate(Q_offset, symbols, values), evaluate(Q_equivalent, symbols, values), atol=1e-14
        )


# --- 7. Rayleigh dissipation ------------------------------------------------------------


def test_rayleigh_dissipation_nonlinear_deformation(rng):
    """Eq. (6) with NOTES item 2: dD/dqdot = J^T diag(c) J qdot, J = d dl/dq, for nonlinear dl(q)."""
    q, qdot = ca.SX.sym("q", 2), ca.SX.sym("qdot", 2)
    x, y = ca.vertsplit(q)
    dl = ca.vertcat(ca.sqrt(x**2 + y**2) - 0.5, x * y + ca.sin(x))
    c = np.array([3.0, 0.7])
    damping = ca.gradient(rayleigh_dissipation(ca.DM(c), dl, q, qdot), qdot)
    damping_scalar_c = ca.gradient(rayleigh_dissipation(2.0, dl[0], q, qdot), qdot)
    J = ca.jacobian(dl, q)
    for _ in range(N_SAMPLES):
        values = [rng.uniform(0.2, 1.5, 2), rng.normal(size=2)]
        J_num = evaluate(J, [q], [values[0]])
        np.testing.assert_allclose(
            evaluate(damping, [q, qdot], values).ravel(), J_num.T @ np.diag(c) @ J_num @ values[1], rtol=1e-13
        )
        np.testing.assert_allclose(
            evaluate(damping_scalar_c, [q, qdot], values).ravel(),
            2.0 * J_num[0] * (J_num[0] @ values[1]),
            rtol=1e-13,
        )


def test_lagrange_equations_rejects_non_symbolic_coordinates():
    x = ca.SX.sym("x")
    with pytest.raises(ValueError, match="purely symbolic"):
        lagrange_equations(0.5 * x**2, 0, 0, None, 2 * x, x)
