"""Shot dispersion: where each round of a burst strikes a target plane (flat fire), and the group.

The paper stops at the muzzle: its stability criterion is the weapon's motion while the shot is
in the bore (Section 3). This module carries each round on to a target at range R along the line
of sight, so a design can be judged by the group it shoots. It is pure geometry on the state at
each projectile exit; every function takes plain numbers or CasADi SX/MX scalars and 3-vectors
(indexed ``v[0..2]``), so `designopt simulate` (numbers) and the design model (expressions with
an exact Jacobian) share one piece of code.

Frames and symbols (world axes of designopt.model.robot: X0 forward, Y0 left, Z0 up; SI units)

* ``m0``, ``e0``: the muzzle point and the unit barrel direction of the robot at rest (its static
  equilibrium). The line of sight is the rest bore line: the weapon is aimed (zeroed) from rest.
* Target plane: normal to ``e0`` at distance R from ``m0``. In it, ``h = (-e0_y, e0_x, 0) / cos(el0)``
  points horizontally to the left (the sense of a positive azimuth) and ``u = e0 x h`` up
  (``u_z = cos(el0)``, el0 the rest elevation).
* Round k at its exit (the end of phase ``bore_open``): the muzzle point ``m_k`` (moved with the
  robot and the recoil), the barrel direction ``e_k`` (its elevation and azimuth errors from
  ``e0`` are the design model's ``muzzle_*_error_rad``), the muzzle point's velocity ``w_k`` (m/s,
  world) and the projectile's velocity relative to the bore ``v0_k`` (m/s, the weapon model's
  ``projectile_velocity`` at the muzzle, eqs. 24-28).

Flat-fire model (stated assumption, not the paper's). The projectile leaves with the world
velocity ``V_k = v0_k e_k + w_k`` (the bore's direction plus the muzzle's own motion, the
"jump") and flies straight, without drag; gravity only bends it down. Its time of flight to the
plane and its offsets from the aim point are

    t_k  = (R - (m_k - m0) . e0) / (V_k . e0)
    H_k  = (m_k - m0 + V_k t_k) . h                                  horizontal, + left   [m]
    V_k' = (m_k - m0 + V_k t_k) . u - g u_z (t_k^2 - t_ref^2) / 2    vertical, + up       [m]

with ``t_ref = R / v_ref``, the flight time of the nominal round: one fired from the motionless
robot along the line of sight (m_k = m0, e_k = e0, w_k = 0) at the burst's mean bore exit velocity
``v_ref = (1/N) sum_k v0_k``. Its impact is the aim point: the sight is zeroed for it, so its own
drop g u_z t_ref^2 / 2 is not an error. The per-round drop difference from the nominal round IS
included: a round that leaves slower along the line of sight (the gun recoiling, w_k . e0 < 0, or
a lower v0_k) flies longer and drops more. Gravity's component along the line of sight
(g sin el0) is left out of the flight time.

To first order in the small errors this is the sum of three terms (what the tests check):

    H_k ~ (m_k - m0) . h + R (e_k . h) + R (w_k . h) / v0_k        displacement, angle, jump
    V_k'~ (m_k - m0) . u + R (e_k . u) + R (w_k . u) / v0_k - g u_z R^2 (1/(V_k.e0)^2 - 1/v_ref^2) / 2

and ``e_k . u = sin(del_el)`` at zero azimuth error, so a pure elevation error del_el puts the
round ``R tan(del_el)`` above the aim point, less the extra drop of its longer flight
(t_k = R / (v0 cos del_el)): exactly ``R tan(del_el) - g u_z R^2 tan(del_el)^2 / (2 v0^2)``
when v0_k = v_ref.

Group metrics over the N rounds (impact points P_k = (H_k, V_k'); definitions of the shooting
literature, e.g. riflestocks.tripod.com/calculate.html "maximum spread" and "average group
radius"; armsvault.com glossary "mean radius"):

* extreme spread ES = max_{i<j} |P_i - P_j| (for the NLP, an epigraph over the smooth squared
  pair distances ``pair_distances_sq``, never a max in the objective);
* mean radius MR = (1/N) sum_k |P_k - C|, C = (1/N) sum_k P_k, with |d| taken as
  sqrt(|d|^2 + a^2) - a, a = 1 nm (smooth where two rounds coincide, exactly 0 for a single
  round or a motionless robot, and within 1 nm of |d| per round);
* both also as angles at the target's range in NATO mils (1/6400 of a circle; 1 NATO mil =
  0.982 mrad; telemeter.wndsn.com "MIL vs. MRAD vs. NATO-MIL"): ES / R / (2 pi / 6400).

A single round has ES = MR = 0; its offset from the aim point is (H_0, V_0').

Muzzle pointing error (at the muzzle, before any flight): the angle theta_k between the barrel
directions at the round's exit and at rest, by the chord of the two unit vectors,

    hav(theta_k) = sin^2(theta_k / 2) = |e_k - e0|^2 / 4,    theta_k = 2 asin(sqrt(hav)),

exact for any angle and the same as the haversine formula
hav(theta) = hav(del_el) + cos(el0) cos(el0 + del_el) hav(del_az). The sum of squares
hypot(del_el, del_az) would overstate the azimuth part by 1 / cos(el0) (3.5 % at 15 deg). The
design model exports hav(theta_k), a smooth function of the state (no square root at theta = 0);
an epigraph theta_k <= t is written ``pointing_error_row`` in hav form.
"""
from __future__ import annotations

import math

import casadi as ca

#: one NATO mil, rad: 1/6400 of a circle (telemeter.wndsn.com, "MIL vs. MRAD vs. NATO-MIL")
NATO_MIL_RAD = 2 * math.pi / 6400
#: the smoothing length of the mean radius's distances, m (see the module docstring)
_SMOOTH_M = 1e-9


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def pointing_haversine(e, e0):
    """hav(theta) = |e - e0|^2 / 4 of the angle theta between unit barrel directions e and e0
    (module docstring: the muzzle pointing error)."""
    d = (e[0] - e0[0], e[1] - e0[1], e[2] - e0[2])
    return _dot(d, d) / 4


def pointing_error(hav):
    """The angle theta (rad) of its haversine hav = sin^2(theta / 2); numbers or CasADi."""
    return 2 * ca.asin(ca.sqrt(hav))


def pointing_error_row(hav, bound, norm):
    """(hav - sin^2(bound norm / 2)) / sin^2(norm / 2): <= 0 exactly when theta <= bound * norm
    (theta, norm in rad, bound norm < pi); scaled so that it is O(1) near the baseline norm."""
    return (hav - ca.sin(bound * norm / 2) ** 2) / ca.sin(norm / 2) ** 2


def sight_frame(e0):
    """(h, u): the target plane's unit axes, horizontal to the left and up, for a line of sight
    along the unit vector e0 (not vertical); u_z = cos(el0)."""
    c = ca.sqrt(e0[0] ** 2 + e0[1] ** 2)
    h = (-e0[1] / c, e0[0] / c, 0.0)
    u = (e0[1] * h[2] - e0[2] * h[1], e0[2] * h[0] - e0[0] * h[2], e0[0] * h[1] - e0[1] * h[0])
    return h, u


def impact_point(m0, e0, m, e, w, v0, range_m: float, gravity_m_s2: float, v_ref=None):
    """(H, V): one round's offsets from the aim point on the target plane, m (module docstring).

    m0, e0: rest muzzle point (m) and unit barrel direction; m, e: the same at the round's exit;
    w: the muzzle point's velocity at exit (m/s, world); v0: the projectile's velocity relative
    to the bore at exit (m/s); range_m: R; gravity_m_s2: g; v_ref: the nominal round's velocity
    (m/s) for which the sight is zeroed (None: v0).
    """
    h, u = sight_frame(e0)
    vel = [v0 * e[i] + w[i] for i in range(3)]
    dm = [m[i] - m0[i] for i in range(3)]
    t = (range_m - _dot(dm, e0)) / _dot(vel, e0)
    t_ref = range_m / (v0 if v_ref is None else v_ref)
    at = [dm[i] + vel[i] * t for i in range(3)]
    return _dot(at, h), _dot(at, u) - 0.5 * gravity_m_s2 * u[2] * (t ** 2 - t_ref ** 2)


def pair_distances_sq(points):
    """|P_i - P_j|^2 (m^2) for every pair i < j of impact points (H, V): ES^2 is their max."""
    return [(points[i][0] - points[j][0]) ** 2 + (points[i][1] - points[j][1]) ** 2
            for i in range(len(points)) for j in range(i + 1, len(points))]


def mean_radius(points):
    """MR (m): the mean smoothed distance of the impact points from their centre."""
    n = len(points)
    ch = sum(p[0] for p in points) / n
    cv = sum(p[1] for p in points) / n
    return sum(ca.sqrt((p[0] - ch) ** 2 + (p[1] - cv) ** 2 + _SMOOTH_M ** 2) - _SMOOTH_M for p in points) / n


def extreme_spread(points) -> float:
    """ES (m) of numeric impact points: the largest pair distance (0 for a single round)."""
    return max((math.sqrt(d) for d in pair_distances_sq(points)), default=0.0)


def to_mil(length_m, range_m: float):
    """A length on the target plane as the angle it subtends at the range, NATO mils."""
    return length_m / range_m / NATO_MIL_RAD


def group_summary(points, range_m: float) -> dict:
    """The group's metrics as `simulate` and the design problem report them (numeric points)."""
    spread, radius = extreme_spread(points), float(mean_radius(points))
    return {"dispersion_range_m": float(range_m),
            "dispersion_impact_horizontal_m": [float(p[0]) for p in points],
            "dispersion_impact_vertical_m": [float(p[1]) for p in points],
            "dispersion_extreme_spread_mm": 1e3 * spread, "dispersion_mean_radius_mm": 1e3 * radius,
            "dispersion_extreme_spread_mil": to_mil(spread, range_m),
            "dispersion_mean_radius_mil": to_mil(radius, range_m)}


def muzzle_kinematics(rm, p=None) -> ca.Function:
    """(q, qdot[, p]) -> (m, e, w) of a designopt.model.robot.RobotModel: the muzzle point (m,
    world), the unit barrel direction and the muzzle point's velocity w = (d m / d q) qdot (m/s).
    ``p``: the parameter symbols of a symbolic model (the geometry may be among them)."""
    w = ca.jtimes(rm.muzzle_position, rm.q, rm.qdot)
    extra, names = ([p], ["p"]) if p is not None else ([], [])
    return ca.Function("muzzle_kinematics", [rm.q, rm.qdot, *extra], [rm.muzzle_position, rm.barrel_direction, w],
                       ["q", "qdot", *names], ["m", "e", "w"])


def burst_impacts(kinematics: ca.Function, q_rest, exits, range_m: float, gravity_m_s2: float, p=None) -> list:
    """[(H_k, V_k)] of the rounds whose exit states ``exits`` = [(q, qdot, v0)] are given (numbers
    or CasADi expressions), the line of sight from the rest coordinates ``q_rest``, the sight
    zeroed for the burst's mean v0. ``p``: the parameters of a kinematics built with them."""
    extra = [] if p is None else [p]
    m0, e0, _ = kinematics(q_rest, ca.DM.zeros(kinematics.size1_in(1)), *extra)
    v_ref = sum(v0 for _, _, v0 in exits) / len(exits)
    out = []
    for q, qdot, v0 in exits:
        m, e, w = kinematics(q, qdot, *extra)
        out.append(impact_point(m0, e0, m, e, w, v0, range_m, gravity_m_s2, v_ref))
    return out
