"""3-D rigid-body kinematics as CasADi SX expressions.

Conventions used across ``designopt.model``:

* Rotations are active and right-handed. A rotation matrix ``A`` maps a vector given in
  body axes to the parent (world) frame, ``v_world = A @ v_body``; this is the transfer
  matrix ``A_0^k`` of the paper's eq. (2).
* Every quantity is an expression of the generalized coordinates ``q``; time derivatives
  follow from the chain rule, ``d/dt f(q) = (df/dq) qdot``, so ``q`` and ``qdot`` must be
  purely symbolic (``ca.SX.sym``) and expressions must not depend on time otherwise.
"""

from __future__ import annotations

import casadi as ca

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "unskew",
    "time_derivative",
    "point_velocity",
    "angular_velocity_world",
    "angular_velocity_body",
]


def rot_x(angle) -> ca.SX:
    """Rotation by ``angle`` [rad] about the x axis (roll)."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.SX(ca.blockcat([[1, 0, 0], [0, c, -s], [0, s, c]]))


def rot_y(angle) -> ca.SX:
    """Rotation by ``angle`` [rad] about the y axis (pitch); a positive angle turns +x towards -z."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.SX(ca.blockcat([[c, 0, s], [0, 1, 0], [-s, 0, c]]))


def rot_z(angle) -> ca.SX:
    """Rotation by ``angle`` [rad] about the z axis (yaw / azimuth)."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.SX(ca.blockcat([[c, -s, 0], [s, c, 0], [0, 0, 1]]))


def skew(v) -> ca.SX:
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``."""
    v = ca.SX(v)
    return ca.blockcat([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def unskew(W) -> ca.SX:
    """Vector of the skew-symmetric part of a 3x3 matrix (inverse of :func:`skew`)."""
    return 0.5 * ca.vertcat(W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1])


def time_derivative(expr, q, qdot) -> ca.SX:
    """``d/dt expr(q)`` of a vector or matrix expression, same shape as ``expr``."""
    expr = ca.SX(expr)
    rate = ca.jacobian(ca.vec(expr), q) @ qdot
    return ca.reshape(rate, expr.size1(), expr.size2())


def point_velocity(r, q, qdot) -> ca.SX:
    """Velocity of a point with world position ``r(q)``: ``(dr/dq) qdot`` (``Rdot_k`` of eq. 2)."""
    return ca.jacobian(r, q) @ qdot


def angular_velocity_world(R, q, qdot) -> ca.SX:
    """Angular velocity in world axes of a body with rotation ``R(q)`` (the ``omega_k`` of eq. 2).

    From ``skew(w) = Rdot R^T`` with ``Rdot = sum_j dR/dq_j qdot_j``. For an orthonormal ``R``
    the product is exactly skew-symmetric; taking its skew part costs little and keeps the
    result a proper axial vector.
    """
    R_rate = time_derivative(R, q, qdot)
    return unskew(R_rate @ R.T)


def angular_velocity_body(R, q, qdot) -> ca.SX:
    """Angular velocity in body axes, ``R^T w``, formed directly as ``skew(R^T w) = R^T Rdot``."""
    R_rate = time_derivative(R, q, qdot)
    return unskew(R.T @ R_rate)
