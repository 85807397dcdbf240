"""Gas system of the short-stroke piston (paper eqs. 29-30): port, gas chamber and piston force.

The paper solves "the gas chamber thermodynamic equations of [26]" simultaneously with interior
ballistics and gives no data. The model stated here:

* The gas port sits at a stated travel ``port_travel_m`` from the projectile's seated base; it opens
  when the projectile base passes it. Upstream of it the bore pressure is the Lagrange parabola
  at the port (``ballistics.local_pressure``) while the projectile is in the bore, and decays by
  Bravin's law afterwards (the port pressure at exit times the same exp(-b t) as the breech).
* The port is an isentropic orifice with discharge coefficient C_d, flowing either way
  (the gas returns to the bore once the bore pressure has dropped below the chamber's).
* The gas chamber is a variable volume V = V_0 + S_b x_p behind the piston (x_p: piston travel,
  equal to the carrier travel until the piston reaches the end of its short stroke). Its gas is a
  Noble-Abel gas with the powder's k and covolume; its state is the gas mass m and internal
  energy U, with dU/dt = h_in mdot_in - h_out mdot_out - p dV/dt (first law, adiabatic walls).
* At the end of the piston stroke the chamber vents to the atmosphere through ``vent_area_m2``.
* The force on the piston is (p_b - p_atm) S_b (eq. 29, gauge pressure); it drives the carrier
  while the piston is in its stroke.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from designopt.schema import param


@dataclass(frozen=True, kw_only=True)
class GasSystem:
    port_travel_m: float = param(unit="m", doc="gas-port position: projectile travel at which the port opens", gt=0, le=20)
    port_diameter_m: float = param(unit="m", doc="gas-port bore diameter", gt=0, le=0.02)
    discharge_coefficient: float = param(unit="-", doc="port discharge coefficient C_d", gt=0, le=1.0)
    piston_area_m2: float = param(unit="m^2", doc="piston (gas chamber) cross-section S_b", gt=0, le=0.01)
    dead_volume_m3: float = param(unit="m^3", doc="gas-chamber volume V_0 with the piston home", gt=0, le=1e-3)
    piston_stroke_m: float = param(unit="m", doc="piston stroke; beyond it the piston stops and the chamber vents", gt=0, le=0.1)
    vent_area_m2: float = param(unit="m^2", doc="vent area open at the end of the piston stroke", gt=0, le=1e-3)
    smoothing_m: float = param(unit="m", doc="travel over which piston drive and vent switch (smooth switch)", gt=0, le=0.01)
    atmospheric_pressure_Pa: float = param(unit="Pa", doc="ambient pressure", default=101325.0, gt=0, le=2e5)

    @property
    def port_area_m2(self) -> float:
        return math.pi / 4 * self.port_diameter_m ** 2


def smooth_step(x, width):
    """C-infinity step from 0 (x << 0) to 1 (x >> 0) over about +-width (logistic)."""
    return 0.5 * (1 + ca.tanh(x / width))


def piston_engagement(carrier_travel, gs: GasSystem):
    """1 while the piston is within its stroke, 0 beyond (smooth)."""
    return smooth_step(gs.piston_stroke_m - carrier_travel, gs.smoothing_m)


def piston_travel(carrier_travel, gs: GasSystem):
    """Piston travel x_p: follows the carrier and stops at the end of its stroke (smooth minimum)."""
    return _softmin(carrier_travel, gs.piston_stroke_m, gs.smoothing_m)


def _softmin(a, b, w):
    # min(a, b) smoothed over width w; written to stay finite for large |a - b| / w
    d = (a - b) / w
    return b + w * ca.if_else(d > 0, -ca.log1p(ca.exp(-d)), d - ca.log1p(ca.exp(d)))


def chamber_volume(carrier_travel, gs: GasSystem):
    """V = V_0 + S_b x_p (m^3)."""
    return gs.dead_volume_m3 + gs.piston_area_m2 * ca.fmax(piston_travel(carrier_travel, gs), 0)


def chamber_pressure(mass, energy, volume, k, covolume):
    """Noble-Abel gas: p = (k - 1) U / (V - b m) (Pa)."""
    return (k - 1) * energy / (volume - covolume * mass)


def _flow_function(r, k):
    """Isentropic mass-flow function Psi(r), r = p_down / p_up in [0, 1], choked below r*.

    Linearised over the last 1 % before r = 1, where the exact Psi has an infinite slope that
    stalls implicit integrators (the usual regularisation in pneumatics).
    """
    r_crit = (2 / (k + 1)) ** (k / (k - 1))
    psi_choked = k ** 0.5 * (2 / (k + 1)) ** ((k + 1) / (2 * (k - 1)))
    r_lin = 0.99

    def subsonic(x):
        return ca.sqrt(2 * k / (k - 1) * ca.fmax(x ** (2 / k) - x ** ((k + 1) / k), 0))

    psi_lin = subsonic(r_lin) * (1 - r) / (1 - r_lin)
    return ca.if_else(r <= r_crit, psi_choked, ca.if_else(r < r_lin, subsonic(r), psi_lin))


def orifice_mass_flow(area, p_a, RT_a, p_b, RT_b, k):
    """Mass flow from side a to side b (kg/s, negative when b drives), isentropic orifice.

    mdot = A p_up / sqrt(R T_up) Psi(p_down / p_up), with A including the discharge coefficient.
    """
    a_up = p_a >= p_b
    p_up = ca.if_else(a_up, p_a, p_b)
    p_dn = ca.if_else(a_up, p_b, p_a)
    RT_up = ca.if_else(a_up, RT_a, RT_b)
    r = ca.fmin(ca.fmax(p_dn, 0) / ca.fmax(p_up, 1.0), 1.0)
    mdot = area * p_up / ca.sqrt(ca.fmax(RT_up, 1.0)) * _flow_function(r, k)
    return ca.if_else(a_up, mdot, -mdot)


def vent_opening(carrier_travel, gs: GasSystem):
    """Fraction of the vent area open (0 in the stroke, 1 beyond it)."""
    return smooth_step(carrier_travel - gs.piston_stroke_m, gs.smoothing_m)


def piston_force(p_chamber, carrier_travel, gs: GasSystem):
    """Rearward force of the gas on the piston and carrier, (p_b - p_atm) S_b (eq. 29), N."""
    return (p_chamber - gs.atmospheric_pressure_Pa) * gs.piston_area_m2 * piston_engagement(carrier_travel, gs)


def chamber_rates(mass, energy, carrier_travel, carrier_velocity, p_bore, RT_bore, port_open,
                  gs: GasSystem, k, covolume):
    """d(mass)/dt and d(energy)/dt of the gas chamber (first law), and its pressure.

    ``port_open`` is 1 once the projectile has passed the port (0 before); ``p_bore`` and
    ``RT_bore`` are the bore gas state at the port.
    """
    volume = chamber_volume(carrier_travel, gs)
    # floors keep the state of a nearly empty chamber finite during trial steps of the integrator
    p_c = chamber_pressure(mass, ca.fmax(energy, 0), volume, k, covolume)
    RT_c = (k - 1) * ca.fmax(energy, 0) / ca.fmax(mass, 1e-12)
    cp = k / (k - 1)
    mdot_port = port_open * orifice_mass_flow(gs.discharge_coefficient * gs.port_area_m2,
                                              p_bore, RT_bore, p_c, RT_c, k)
    mdot_vent = orifice_mass_flow(vent_opening(carrier_travel, gs) * gs.vent_area_m2,
                                  p_c, RT_c, gs.atmospheric_pressure_Pa, RT_c, k)
    h_port = cp * ca.if_else(mdot_port >= 0, RT_bore, RT_c)
    dV = gs.piston_area_m2 * carrier_velocity * piston_engagement(carrier_travel, gs)
    dmass = mdot_port - mdot_vent
    denergy = h_port * mdot_port - cp * RT_c * mdot_vent - p_c * dV
    return dmass, denergy, p_c
