"""Automatic mechanism of the BREN 2: bolt carrier (body 5) with its driven parts, return spring and stops.

Coordinate: ``travel`` X (m) of the carrier relative to the receiver along the barrel axis,
positive rearward, 0 in battery; ``velocity`` V = dX/dt.

* Reduced mass (paper Section 2.1): the carrier (0.395 kg) drives other parts through cams and
  levers; each part i enters as a reduced mass m_i' = m_i K_i^2 / eta_i over the travel window in
  which it is driven (transmission ratio K_i, efficiency eta_i), switched smoothly over
  ``smoothing_m``. With T = M(X) V^2 / 2 Lagrange's equation gives Blagonravov's equation of the
  automatic mechanism, M(X) dV/dt + M'(X) V^2 / 2 = F(X, V).
* Return spring F_PP = P0 + k0 X (eq. 31 as corrected in NOTES item 5), pushing the carrier forward.
* The rear buffer (end of the rearward stroke, F_RZP of eq. 32) and the front stop (return to
  battery, F_RPP of eq. 33) are compliant contacts (NOTES item 6) with Hunt-Crossley hysteresis
  damping in the form of Flores et al. (Multibody Syst. Dyn. 25, 2011, 357-375), valid for low
  restitution too: F = k d^n (1 + 8 (1 - e) / (5 e) * d_dot / v_ref), clipped at zero so a
  contact never pulls; e is the coefficient of restitution at impact speed v_ref.
* Guide friction mu_F, smoothed Coulomb: -F_f tanh(V / v_f).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca

from designopt.model.gas_system import smooth_step
from designopt.schema import param, section_field


@dataclass(frozen=True, kw_only=True)
class DrivenPart:
    name: str = param(doc="what the part is (bolt, hammer, ...)")
    mass_kg: float = param(unit="kg", doc="mass m_i of the part (or inertia J_i / r_i^2 for a rotating part)", gt=0, le=10)
    transmission_ratio: float = param(unit="-", doc="K_i = (part velocity) / (carrier velocity)", gt=0, le=10)
    efficiency: float = param(unit="-", doc="transmission efficiency eta_i", gt=0, le=1)
    engaged_from_m: float = param(unit="m", doc="carrier travel at which the part starts being driven", ge=0, le=1)
    engaged_to_m: float = param(unit="m", doc="carrier travel at which it stops being driven", gt=0, le=1)
    resisting_force_N: float = param(unit="N", doc="force the part opposes to the motion (e.g. hammer spring), reduced by K_i / eta_i",
                                     default=0.0, ge=0, le=1e4)
    motion: Literal["translation", "rotation"] = param(
        doc="translation: the part slides along the bore with K_i times the carrier's velocity (it carries linear "
            "momentum); rotation: it turns (mass_kg = J_i / r_i^2), energy but no linear momentum", default="translation")
    resists: Literal["rearward", "forward", "both"] = param(
        doc="stroke on which the force acts: rearward (hammer cocking), forward (feeding a round), both",
        default="both")

    def check(self) -> None:
        if self.engaged_to_m <= self.engaged_from_m:
            raise ValueError("engaged_to_m", f"a travel greater than engaged_from_m = {self.engaged_from_m}")


@dataclass(frozen=True, kw_only=True)
class Contact:
    stiffness: float = param(unit="N/m^n", doc="contact stiffness k in F = k d^n", gt=0, le=1e14)
    exponent: float = param(unit="-", doc="contact exponent n (1.5 Hertz, 1 linear)", default=1.5, ge=1, le=3)
    restitution: float = param(unit="-", doc="coefficient of restitution e at the reference speed", gt=0, le=1)
    reference_speed_m_s: float = param(unit="m/s", doc="impact speed v_ref at which e holds", gt=0, le=100)


@dataclass(frozen=True, kw_only=True)
class Mechanism:
    carrier_mass_kg: float = param(unit="kg", doc="bolt-carrier mass m_5 (paper: 0.395 kg)", gt=0, le=20)
    driven_parts: tuple[DrivenPart, ...] = section_field(doc="parts driven by the carrier (reduced masses)", default=())
    spring_preload_N: float = param(unit="N", doc="return-spring force in battery P0 (eq. 31)", ge=0, le=1e4)
    spring_rate_N_m: float = param(unit="N/m", doc="return-spring rate k0 (eq. 31)", ge=0, le=1e5)
    buffer_travel_m: float = param(unit="m", doc="carrier travel at which it meets the rear buffer", gt=0, le=1)
    rear_buffer: Contact = section_field(doc="rear buffer contact (F_RZP)")
    front_stop: Contact = section_field(doc="front stop / battery contact (F_RPP)")
    friction_N: float = param(unit="N", doc="guide (Coulomb) friction force on the carrier", default=0.0, ge=0, le=1e3)
    friction_speed_m_s: float = param(unit="m/s", doc="speed over which friction is smoothed", default=0.05, gt=0, le=10)
    smoothing_m: float = param(unit="m", doc="travel over which a driven part engages", default=5e-4, gt=0, le=0.01)
    driven_parts_momentum: Literal["inertial", "relative"] = param(
        doc="inertial: the driven parts move with the robot in the inertial frame (their momentum's cross term "
            "with the gun's motion, driven_momentum_ratio); relative: only their kinetic energy relative to the "
            "gun (Blagonravov's reduced mass alone, the paper's Section 2.1 form: on a moving robot the parts "
            "neither feel nor pass on its motion). Both give the same cycle on a rigid mount",
        default="inertial")
    lock_time_s: float = param(unit="s", doc="automatic fire: from the carrier in battery to the next ignition "
                                             "(locking, hammer fall, primer)", gt=0, le=0.05)


def engagement(travel, part: DrivenPart, mech: Mechanism):
    """Smooth indicator (0..1) that ``part`` is being driven at carrier travel ``travel``."""
    w = mech.smoothing_m
    return smooth_step(travel - part.engaged_from_m, w) * smooth_step(part.engaged_to_m - travel, w)


def reduced_mass(travel, mech: Mechanism):
    """M(X) = m_5 + sum m_i K_i^2 / eta_i over the engaged parts (kg)."""
    m = mech.carrier_mass_kg
    for part in mech.driven_parts:
        m = m + part.mass_kg * part.transmission_ratio ** 2 / part.efficiency * engagement(travel, part, mech)
    return m


def driven_momentum_ratio(travel, mech: Mechanism):
    """sum m_i K_i over the engaged parts (kg): the driven parts' momentum relative to the gun per
    unit carrier velocity relative to the gun. Their kinetic energy in the inertial frame,
    1/2 sum m_i |v_G + K_i v_rel|^2 with v_G the gun's velocity and v_rel the carrier's relative
    to it, holds besides the reduced mass's 1/2 (M(X) - m_5) V^2 and the gun body's own share
    (the parts' mass is in body 4 of Table 2) the cross term v_G . v_rel sum m_i K_i, by which
    the parts carry the robot's motion and pass on theirs (designopt.model.coupled). The
    efficiency eta_i is a loss of the transmission, not a mass: momentum takes m_i K_i. A rotating
    part (``motion: rotation``) has energy but no linear momentum."""
    ratio = 0
    for part in mech.driven_parts:
        if part.motion == "translation":
            ratio = ratio + part.mass_kg * part.transmission_ratio * engagement(travel, part, mech)
    return ratio


def group_momentum_rate(travel, velocity, acceleration, mech: Mechanism):
    """d/dt [(m_5 + sum m_i K_i) V] (N): the rate of the carrier group's linear momentum along the
    bore, relative to the gun, at carrier travel X, velocity V and acceleration dV/dt; the sliding
    driven parts carry m_i K_i V while engaged (``driven_momentum_ratio``), a rotating part none.
    F_sum is the gas force on the barrel less this (designopt.model.weapon, issue 13 item 6), so
    over a closed cycle (the group at rest at both ends) its impulse is the barrel's."""
    x = ca.SX.sym("X")
    ratio = mech.carrier_mass_kg + driven_momentum_ratio(x, mech)
    slope = ca.substitute(ca.jacobian(ratio, x), x, travel) if mech.driven_parts else 0
    return ca.substitute(ratio, x, travel) * acceleration + slope * velocity ** 2


def return_spring_force(travel, mech: Mechanism):
    """F_PP = P0 + k0 X (eq. 31, NOTES item 5), N, pushing the carrier forward."""
    return mech.spring_preload_N + mech.spring_rate_N_m * travel


def contact_force(depth, depth_rate, c: Contact):
    """Compliant contact force (N, >= 0) for penetration ``depth`` (NOTES item 6; Flores 2011)."""
    d = ca.fmax(depth, 0)
    damping = 1 + 8 * (1 - c.restitution) / (5 * c.restitution) * depth_rate / c.reference_speed_m_s
    return ca.fmax(c.stiffness * d ** c.exponent * damping, 0)


def buffer_force(travel, velocity, mech: Mechanism):
    """F_RZP: rear buffer on the carrier, N, acting forward on the carrier."""
    return contact_force(travel - mech.buffer_travel_m, velocity, mech.rear_buffer)


def front_stop_force(travel, velocity, mech: Mechanism):
    """F_RPP: front stop on the carrier, N, acting rearward on the carrier."""
    return contact_force(-travel, -velocity, mech.front_stop)


def resisting_force(travel, velocity, mech: Mechanism):
    """Friction and the driven parts' reduced resisting forces, N, opposing the motion.

    A part's force F_i K_i / eta_i acts over its travel window, on the stroke it is stated for.
    """
    direction = ca.tanh(velocity / mech.friction_speed_m_s)
    stroke = {"both": 1.0, "rearward": 0.5 * (1 + direction), "forward": 0.5 * (1 - direction)}
    f = mech.friction_N
    for part in mech.driven_parts:
        f = f + (part.resisting_force_N * part.transmission_ratio / part.efficiency
                 * engagement(travel, part, mech) * stroke[part.resists])
    return f * direction


def carrier_force(travel, velocity, piston_force, mech: Mechanism):
    """Net rearward force on the carrier, N: piston - spring - buffer + front stop - resistances."""
    return (piston_force - return_spring_force(travel, mech) - buffer_force(travel, velocity, mech)
            + front_stop_force(travel, velocity, mech) - resisting_force(travel, velocity, mech))


def reduced_mass_slope(travel, mech: Mechanism):
    """dM/dX (kg/m), differentiated symbolically from ``reduced_mass`` (SX)."""
    x = ca.SX.sym("x")
    return ca.substitute(ca.jacobian(reduced_mass(x, mech), x), x, travel)


def blagonravov_acceleration(travel, velocity, force, mech: Mechanism):
    """dV/dt from M(X) dV/dt + M'(X) V^2 / 2 = F (Lagrange with T = M(X) V^2 / 2)."""
    return (force - 0.5 * reduced_mass_slope(travel, mech) * velocity ** 2) / reduced_mass(travel, mech)


def rest_travel(mech: Mechanism) -> float:
    """Carrier travel in battery under the spring preload (the front stop compressed, X < 0)."""
    c = mech.front_stop
    return -(mech.spring_preload_N / c.stiffness) ** (1 / c.exponent)
