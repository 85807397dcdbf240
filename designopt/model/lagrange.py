"""Symbolic Lagrange equations of the second kind for a system of rigid bodies (eqs. 1-11).

The caller describes the system by energies and forces written as CasADi SX expressions of
the generalized coordinates ``q`` (a purely symbolic column); this module differentiates
them. No equation of motion is written by hand anywhere in ``designopt``.

Locked degrees of freedom are handled by the caller: build the world positions from a
coordinate map in which locked coordinates are constants, and put only the free ones in
``q``. For example, a pitching, heaving bar with x and roll locked::

    import casadi as ca
    from designopt.model import kinematics as kin
    from designopt.model.lagrange import (RigidBody, kinetic_energy, gravity_potential,
                                          lagrange_equations)

    free = {"z": ca.SX.sym("z"), "pitch": ca.SX.sym("pitch")}
    locked = {"x": 0.0, "roll": 0.0}
    coord = {**locked, **free}
    q = ca.vertcat(*free.values())
    qdot = ca.SX.sym("qdot", q.numel())
    bar = RigidBody("bar", mass=10.0, inertia=ca.diag(ca.DM([0.1, 0.5, 0.5])),
                    position=ca.vertcat(coord["x"], 0, coord["z"]),
                    rotation=kin.rot_y(coord["pitch"]) @ kin.rot_x(coord["roll"]))
    eom = lagrange_equations(kinetic_energy([bar], q, qdot), gravity_potential([bar]),
                             0, None, q, qdot)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import casadi as ca
import numpy as np

from designopt.model.kinematics import angular_velocity_body, angular_velocity_world, point_velocity

__all__ = [
    "RigidBody",
    "EquationsOfMotion",
    "kinetic_energy",
    "gravity_potential",
    "spring_potential",
    "rayleigh_dissipation",
    "generalized_force",
    "generalized_moment",
    "lagrange_equations",
]


@dataclass(frozen=True)
class RigidBody:
    """One rigid body k of eq. (2).

    mass:     kg (a number or an SX expression, e.g. a design parameter)
    inertia:  3x3 inertia tensor about the centre of mass, in body axes, kg m^2 (``I_k``)
    position: 3x1 centre of mass in the world frame as a function of q, m (``R_k``)
    rotation: 3x3 body-to-world rotation as a function of q (``A_0^k``)
    """

    name: str
    mass: float | ca.SX
    inertia: ca.SX | np.ndarray
    position: ca.SX
    rotation: ca.SX

    @classmethod
    def point_mass(cls, name: str, mass, position) -> "RigidBody":
        """A body whose rotational kinetic energy is neglected."""
        return cls(name, mass, ca.SX.zeros(3, 3), ca.SX(position), ca.SX.eye(3))


def kinetic_energy(bodies: Iterable[RigidBody], q, qdot) -> ca.SX:
    """Eq. (2): ``T = 1/2 sum_k (Rdot_k^T m_k Rdot_k + w_k^T A_k I_k A_k^T w_k)``, w_k in world axes.

    ``A_k^T w_k`` is the body-axes angular velocity, so the rotational term is evaluated as
    ``w_body^T I_k w_body``: the same quantity with a smaller expression graph.
    """
    T = ca.SX(0)
    for body in bodies:
        velocity = point_velocity(ca.SX(body.position), q, qdot)
        omega_body = angular_velocity_body(ca.SX(body.rotation), q, qdot)
        T += 0.5 * (body.mass * ca.dot(velocity, velocity) + ca.bilin(ca.SX(body.inertia), omega_body, omega_body))
    return T


def gravity_potential(bodies: Iterable[RigidBody], g: float = 9.81, up: Sequence[float] = (0, 0, 1)) -> ca.SX:
    """Eq. (3): ``Pi_1 = sum_i g m_i z_i`` with ``z_i`` the height of the centre of mass along ``up``."""
    up = ca.DM(up)
    Pi = ca.SX(0)
    for body in bodies:
        Pi += g * body.mass * ca.dot(up, ca.SX(body.position))
    return Pi


def spring_potential(k, dl) -> ca.SX:
    """Eq. (4): ``Pi_2 = 1/2 sum_j k_j dl_j^2``; ``k`` is a scalar or a column matching ``dl``."""
    dl = ca.SX(dl)
    return 0.5 * ca.sum1(k * dl**2)


def rayleigh_dissipation(c, dl, q, qdot) -> ca.SX:
    """Eq. (6) as corrected in NOTES item 2: ``D = 1/2 sum_j c_j (d/dt dl_j)^2``.

    ``d/dt dl = (d dl/dq) qdot``, so ``dl(q)`` is the deformation itself (not its rate) and may
    be any nonlinear function of q; ``c`` is a scalar or a column matching ``dl``.
    """
    deformation_rate = point_velocity(ca.SX(dl), q, qdot)
    return 0.5 * ca.sum1(c * deformation_rate**2)


def generalized_force(force_world, point_world, q) -> ca.SX:
    """Eqs. (7), (9): ``Q = (dR/dq)^T F`` for a force F (world axes) acting at the point R(q)."""
    return ca.jacobian(ca.SX(point_world), q).T @ ca.SX(force_world)


def generalized_moment(moment_world, rotation, q, qdot) -> ca.SX:
    """Eqs. (8), (10): ``Q = (dw/dqdot)^T M`` for a moment M (world axes) acting on a body.

    The paper's ``d theta_k / d q_j`` is read as the partial angular velocity ``dw/dqdot_j``:
    a finite rotation has no angle vector to differentiate, but ``delta W = M . w dt`` for any
    motion, and w is linear in qdot, so the result depends on q only. An internal moment
    between two bodies is applied to each with opposite signs.
    """
    omega = angular_velocity_world(ca.SX(rotation), q, qdot)
    return ca.jacobian(omega, qdot).T @ ca.SX(moment_world)


@dataclass(frozen=True)
class EquationsOfMotion:
    """Eq. (11), ``M(q) qddot + C(q, qdot) qdot + K(q) + dD/dqdot = Q``, as SX expressions.

    q, qdot:       generalized coordinates and velocities (purely symbolic columns)
    M:             mass matrix, ``d^2 T / d qdot^2``
    C_times_qdot:  inertial (Coriolis, centripetal) terms, ``d/dq(dT/dqdot) qdot - dT/dq``
    K:             potential forces, ``dPi/dq``
    damping:       dissipative forces, ``dD/dqdot``
    Q:             non-potential, non-dissipative generalized forces (eqs. 9, 10)
    T, Pi:         kinetic and potential energy
    """

    q: ca.SX
    qdot: ca.SX
    M: ca.SX
    C_times_qdot: ca.SX
    K: ca.SX
    damping: ca.SX
    Q: ca.SX
    T: ca.SX
    Pi: ca.SX

    @property
    def bias(self) -> ca.SX:
        """Everything on the left side of eq. (1) except ``M qddot``."""
        return self.C_times_qdot + self.K + self.damping

    @property
    def energy(self) -> ca.SX:
        """Mechanical energy ``T + Pi``."""
        return self.T + self.Pi

    @property
    def state(self) -> ca.SX:
        """First-order state ``[q; qdot]``."""
        return ca.vertcat(self.q, self.qdot)

    def qddot(self) -> ca.SX:
        """Explicit accelerations ``M^-1 (Q - bias)``, solved symbolically."""
        return ca.solve(self.M, self.Q - self.bias)

    def ode(self) -> ca.SX:
        """Right-hand side of ``d/dt [q; qdot]``."""
        return ca.vertcat(self.qdot, self.qddot())

    def residual(self, qddot) -> ca.SX:
        """Implicit form ``M qddot + bias - Q`` (zero on the motion), for DAE or collocation."""
        return self.M @ qddot + self.bias - self.Q


def lagrange_equations(T, Pi, D, Q, q, qdot) -> EquationsOfMotion:
    """Eq. (1): ``d/dt(dT/dqdot) - dT/dq + dPi/dq + dD/dqdot = Q``, formed symbolically.

    With ``p = dT/dqdot``, ``d/dt p = M qddot + (dp/dq) qdot`` where ``M = dp/dqdot``, which
    splits eq. (1) into the terms of eq. (11). ``Pi`` is eq. (5), gravity (3) plus springs (4);
    ``D`` is eq. (6); ``Q`` sums eqs. (9) and (10). ``Pi`` and ``D`` may be 0 and ``Q`` None or 0
    when absent. T, Pi, D and Q must not depend on time through anything but q and qdot
    (Q may depend on other symbols, e.g. time or inputs, which stay free).
    """
    if not (q.is_symbolic() and qdot.is_symbolic()):
        raise ValueError("q and qdot must be purely symbolic columns (ca.SX.sym)")
    if q.shape != qdot.shape or q.size2() != 1:
        raise ValueError(f"q {q.shape} and qdot {qdot.shape} must be columns of equal length")
    T, Pi, D = ca.SX(T), ca.SX(Pi), ca.SX(D)
    for name, scalar in (("T", T), ("Pi", Pi), ("D", D)):
        if not scalar.is_scalar():
            raise ValueError(f"{name} must be a scalar, got shape {scalar.shape}")
    n = q.numel()
    Q = ca.SX.zeros(n) if Q is None or (np.isscalar(Q) and Q == 0) else ca.SX(Q)
    if Q.shape != (n, 1):
        raise ValueError(f"Q has shape {Q.shape}, expected ({n}, 1)")

    momentum = ca.gradient(T, qdot)
    return EquationsOfMotion(
        q=q,
        qdot=qdot,
        M=ca.hessian(T, qdot)[0],
        C_times_qdot=ca.jacobian(momentum, q) @ qdot - ca.gradient(T, q),
        K=ca.gradient(Pi, q),
        damping=ca.gradient(D, qdot),
        Q=Q,
        T=T,
        Pi=Pi,
    )
