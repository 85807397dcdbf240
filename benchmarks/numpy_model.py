"""The coupled robot-weapon equations of designopt, written again in plain NumPy (no CasADi).

This is the "user would write it" peer of ``benchmarks/simulate.py``: the same five bodies and
three hub masses, kinematic chain, supports, interior ballistics, gas chamber, carrier and
driven parts as ``designopt.model.{robot, coupled, weapon, ballistics, gas_system, mechanism}``,
evaluated numerically at a state x. Only the *parameters* come from designopt (the YAML config
bound to its dataclasses, and two of their pure-Python helpers that resolve derived values:
``tires.k_b`` and ``ground.coefficients``); no designopt expression is evaluated here.

How the mechanics is written (Kane's form, Jacobians by hand):

* Every point of interest (the body centres of mass, the tire contact points, the rear beam's
  pivot, the breech) is ``P = r1 + R1 a(q) + Rb b`` with ``R1 = Rz(yaw) Ry(pitch) Rx(roll)`` the
  platform, ``Rb = Rz(yaw) Ry(pitch)`` the rear beam (level in roll), ``a`` affine in the
  sliding coordinates (recoil, bolt, hub travels) and ``b`` constant. Its Jacobian columns are
  unit vectors (x, y, z), ``dR1/dangle a + dRb/dangle b`` (angles) and ``R1 da/ds`` (slides), and
  its velocity-product acceleration ``Jdot qdot = R1dd a + 2 R1d adot + Rbdd b``, with the
  rotation derivatives formed from the elementary rotations' first and second derivatives.
* All five rigid bodies turn with the platform (the azimuth and elevation are constant), so
  their rotational inertia lumps into one constant tensor in platform axes; the platform's body
  angular velocity is ``omega = J_w qdot`` with ``J_w`` the usual roll/pitch/yaw rate matrix.
* ``M = sum m J^T J + J_w^T I J_w``, ``bias = sum m J^T (Jdot qdot) + J_w^T (I Jdot_w qdot +
  omega x I omega)``, plus the driven parts' reduced mass on the bolt (``M(X) - m_5`` and
  ``M'(X) V^2 / 2``), and ``qddot = solve(M, Q - bias)``. Mathematically this is the Lagrange
  form designopt derives symbolically; numerically it agrees to rounding.
* Forces as an engineer lists them: gravity, Hertz tire-ground contacts (with the gate and the
  clipped normal damper), the ground's horizontal springs and dampers (the gate's share of the
  spring energy included), suspension springs, droop stops and dampers, the gun mount (elastic
  mount), the gas force on the barrel at the breech and the carrier force on the bolt.

Supported: the hub-mass suspension form (``hub_mass_kg`` given for both units, as in
configs/robot_paper.yaml), rigid or elastic mount, optional y / yaw, locked coordinates,
automatic and fixed-interval fire, with or without the pre-start phase. The massless-hub form
(``hub_mass_kg: null``: the series split inside the expressions) is not transcribed and raises.
"""
from __future__ import annotations

import math

import numpy as np

#: weapon internal states, in designopt's order (designopt.model.weapon.WEAPON_STATES)
WEAPON_STATES = ("burnt_thickness", "projectile_velocity", "projectile_travel", "gas_mass", "gas_energy",
                 "exit_breech_pressure", "bravin_b", "exit_time", "exit_port_pressure", "exit_gas_RT",
                 "round_start_time", "battery_time")
N_W = len(WEAPON_STATES)
AMBIENT_RT = 287.0 * 293.0
ALL_COORDINATES = ("x", "y", "z", "roll", "pitch", "yaw", "recoil", "bolt",
                   "front_left_hub", "front_right_hub", "rear_hub")
SLIDES = ("recoil", "bolt", "front_left_hub", "front_right_hub", "rear_hub")
#: phase horizons for the event search (s), as in designopt.model.rigid_mount.MAX_DURATION
MAX_DURATION = {"pre_start": 2e-3, "bore_closed": 2e-3, "bore_open": 2e-3, "rearward": 0.06, "return": 0.15,
                "lock": 0.05}

_W = {name: i for i, name in enumerate(WEAPON_STATES)}


# ============================================================================ weapon (scalars)

def _smooth_step(x, width):
    return 0.5 * (1.0 + math.tanh(x / width))


def _smooth_step_slope(x, width):
    th = math.tanh(x / width)
    return 0.5 * (1.0 - th * th) / width


class Weapon:
    """Interior ballistics, after-effect, gas chamber and mechanism (ballistics.py, gas_system.py,
    mechanism.py, weapon.py), scalar math."""

    def __init__(self, weapon):
        self.ib, self.ae, self.gs, self.mech = weapon.ballistics, weapon.after_effect, weapon.gas_system, weapon.mechanism
        ib, gs = self.ib, self.gs
        self.phi = ib.secondary_work_phi1 + ib.charge_mass_kg / (3 * ib.projectile_mass_kg)
        self.k = ib.adiabatic_index
        k = self.k
        self.r_crit = (2 / (k + 1)) ** (k / (k - 1))
        self.psi_choked = math.sqrt(k) * (2 / (k + 1)) ** ((k + 1) / (2 * (k - 1)))
        self.r_lin = 0.99
        self.psi_at_lin = self._subsonic(self.r_lin)
        self.port_area = math.pi / 4 * gs.port_diameter_m ** 2
        self.parts = [(p.mass_kg * p.transmission_ratio ** 2 / p.efficiency, p.engaged_from_m, p.engaged_to_m,
                       p.resisting_force_N * p.transmission_ratio / p.efficiency, p.resists)
                      for p in self.mech.driven_parts]
        self.z_out = 1.0 if ib.second_phase_z_k is None else ib.second_phase_z_k

    # -- interior ballistics
    def form(self, z):
        ib = self.ib
        if z < 1:
            return ib.form_kappa * z * (1 + ib.form_lambda * z + ib.form_mu * z * z)
        if ib.second_phase_z_k is None or z >= ib.second_phase_z_k:
            return 1.0
        return ib.second_phase_chi * z * (1 + ib.second_phase_lambda * z)

    def free_volume(self, psi, l):
        ib = self.ib
        return (ib.chamber_volume_m3 - ib.charge_mass_kg / ib.propellant_density_kg_m3 * (1 - psi)
                - ib.covolume_m3_kg * ib.charge_mass_kg * psi + ib.bore_area_m2 * l)

    def mean_pressure(self, z, v, l):
        ib = self.ib
        psi = self.form(z)
        energy = (ib.propellant_force_J_kg * ib.charge_mass_kg * psi
                  - (self.k - 1) * self.phi * ib.projectile_mass_kg * v * v / 2)
        return energy / self.free_volume(psi, l)

    def base_pressure(self, p):
        ib = self.ib
        return p / (1 + ib.charge_mass_kg / (3 * ib.secondary_work_phi1 * ib.projectile_mass_kg))

    def breech_pressure(self, p):
        ib = self.ib
        return self.base_pressure(p) * (1 + ib.charge_mass_kg / (2 * ib.secondary_work_phi1 * ib.projectile_mass_kg))

    def local_pressure(self, x, p, l):
        ib = self.ib
        l0 = ib.chamber_volume_m3 / ib.bore_area_m2
        xi = (l0 + x) / (l0 + l)
        ratio = ib.charge_mass_kg / (2 * ib.secondary_work_phi1 * ib.projectile_mass_kg)
        return self.base_pressure(p) * (1 + ratio * (1 - xi * xi))

    def gas_RT(self, z, v, l):
        psi = self.form(z)
        return self.mean_pressure(z, v, l) * self.free_volume(psi, l) / (self.ib.charge_mass_kg * max(psi, 1e-12))

    def acceleration(self, p):
        return self.ib.bore_area_m2 * p / (self.phi * self.ib.projectile_mass_kg)

    def barrel_force_in_bore(self, p):
        ib = self.ib
        resistance = (ib.secondary_work_phi1 - 1) * ib.projectile_mass_kg * self.acceleration(p)
        return ib.bore_area_m2 * self.breech_pressure(p) - resistance

    def initial_z(self):
        ib = self.ib
        p = ib.ignition_pressure_Pa if ib.ignition_pressure_Pa is not None else ib.shot_start_pressure_Pa
        loading = ib.charge_mass_kg / ib.chamber_volume_m3
        rho = ib.propellant_density_kg_m3
        psi = (1 / loading - 1 / rho) / (ib.propellant_force_J_kg / p + ib.covolume_m3_kg - 1 / rho)
        z = psi / ib.form_kappa
        for _ in range(50):
            val = ib.form_kappa * z * (1 + ib.form_lambda * z + ib.form_mu * z ** 2) - psi
            step = val / (ib.form_kappa * (1 + 2 * ib.form_lambda * z + 3 * ib.form_mu * z ** 2))
            z -= step
            if abs(step) < 1e-15:
                break
        return z

    def initial_state(self):
        """w at ignition: grain at its start, projectile seated, gas chamber full of ambient air, and
        an ambient bore in the after-effect slots (0 gauge breech pressure, port at p_atm, air RT)."""
        gs = self.gs
        p_atm = gs.atmospheric_pressure_Pa
        w = np.zeros(N_W)
        w[0] = self.initial_z()
        w[3] = p_atm * gs.dead_volume_m3 / AMBIENT_RT
        w[4] = p_atm * (gs.dead_volume_m3 - self.ib.covolume_m3_kg * w[3]) / (self.k - 1)  # Noble-Abel at p_atm
        w[8] = p_atm
        w[9] = AMBIENT_RT
        return w

    # -- gas system
    def _subsonic(self, x):
        k = self.k
        return math.sqrt(2 * k / (k - 1) * max(x ** (2 / k) - x ** ((k + 1) / k), 0.0))

    def _flow(self, r):
        if r <= self.r_crit:
            return self.psi_choked
        if r < self.r_lin:
            return self._subsonic(r)
        return self.psi_at_lin * (1 - r) / (1 - self.r_lin)

    def orifice(self, area, p_a, RT_a, p_b, RT_b):
        if p_a >= p_b:
            p_up, p_dn, RT_up, sign = p_a, p_b, RT_a, 1.0
        else:
            p_up, p_dn, RT_up, sign = p_b, p_a, RT_b, -1.0
        r = min(max(p_dn, 0.0) / max(p_up, 1.0), 1.0)
        return sign * area * p_up / math.sqrt(max(RT_up, 1.0)) * self._flow(r)

    def _softmin(self, a, b, w):
        d = (a - b) / w
        if d > 0:
            return b - w * math.log1p(math.exp(-d))
        return b + w * (d - math.log1p(math.exp(d)))

    def chamber(self, m, U, X, V, p_bore, RT_bore, port_open):
        gs, k = self.gs, self.k
        engaged = _smooth_step(gs.piston_stroke_m - X, gs.smoothing_m)
        volume = gs.dead_volume_m3 + gs.piston_area_m2 * max(self._softmin(X, gs.piston_stroke_m, gs.smoothing_m), 0.0)
        Up = max(U, 0.0)
        p_c = (k - 1) * Up / (volume - self.ib.covolume_m3_kg * m)
        RT_c = (k - 1) * Up / max(m, 1e-12)
        cp = k / (k - 1)
        mdot_port = port_open * self.orifice(gs.discharge_coefficient * self.port_area, p_bore, RT_bore, p_c, RT_c) \
            if port_open else 0.0
        vent = _smooth_step(X - gs.piston_stroke_m, gs.smoothing_m) * gs.vent_area_m2
        mdot_vent = self.orifice(vent, p_c, RT_c, gs.atmospheric_pressure_Pa, RT_c)
        h_port = cp * (RT_bore if mdot_port >= 0 else RT_c)
        dV = gs.piston_area_m2 * V * engaged
        F_piston = (p_c - gs.atmospheric_pressure_Pa) * gs.piston_area_m2 * engaged
        return mdot_port - mdot_vent, h_port * mdot_port - cp * RT_c * mdot_vent - p_c * dV, p_c, F_piston

    # -- mechanism
    def reduced_mass(self, X):
        """(M(X), dM/dX) of the carrier with its driven parts."""
        w = self.mech.smoothing_m
        M, dM = self.mech.carrier_mass_kg, 0.0
        for m_red, a, b, _, _ in self.parts:
            s1, s2 = _smooth_step(X - a, w), _smooth_step(b - X, w)
            M += m_red * s1 * s2
            dM += m_red * (_smooth_step_slope(X - a, w) * s2 - s1 * _smooth_step_slope(b - X, w))
        return M, dM

    @staticmethod
    def _contact(depth, rate, c):
        d = max(depth, 0.0)
        damping = 1 + 8 * (1 - c.restitution) / (5 * c.restitution) * rate / c.reference_speed_m_s
        return max(c.stiffness * d ** c.exponent * damping, 0.0)

    def carrier_forces(self, X, V, F_piston):
        mech = self.mech
        spring = mech.spring_preload_N + mech.spring_rate_N_m * X
        buffer = self._contact(X - mech.buffer_travel_m, V, mech.rear_buffer)
        front = self._contact(-X, -V, mech.front_stop)
        direction = math.tanh(V / mech.friction_speed_m_s)
        stroke = {"both": 1.0, "rearward": 0.5 * (1 + direction), "forward": 0.5 * (1 - direction)}
        f = mech.friction_N
        w = mech.smoothing_m
        for _, a, b, F_res, resists in self.parts:
            f += F_res * _smooth_step(X - a, w) * _smooth_step(b - X, w) * stroke[resists]
        resist = f * direction
        return F_piston - spring - buffer + front - resist

    # -- one phase's rates
    def rates(self, phase, t, w, X, V):
        """(dw (12,), F_barrel, F_carrier) in ``phase`` (lock / wait / settle use the return rates)."""
        ib, gs = self.ib, self.gs
        z, v, l = w[0], w[1], w[2]
        dw = np.zeros(N_W)
        if phase in ("pre_start", "bore_closed", "bore_open"):
            p = self.mean_pressure(z, v, l)
            F_barrel = self.barrel_force_in_bore(p) if phase != "pre_start" else ib.bore_area_m2 * p
            p_port = self.local_pressure(gs.port_travel_m, p, l)
            RT_port = self.gas_RT(z, v, l)
            port_open = 1.0 if phase == "bore_open" else 0.0
            dw[0] = max(p, 0.0) ** ib.burn_exponent / ib.burn_coefficient if z < self.z_out else 0.0
            if phase != "pre_start":
                dw[1] = self.acceleration(p)
                dw[2] = v
        else:
            decay = math.exp(-w[6] * (t - w[7]))
            p_breech = w[5] * decay
            F_barrel = ib.bore_area_m2 * p_breech
            p_atm = gs.atmospheric_pressure_Pa
            p_port = p_atm + (w[8] - p_atm) * decay
            RT_port = max(w[9] * math.exp(-w[6] * (t - w[7]) * (self.k - 1) / self.k), AMBIENT_RT)
            port_open = 1.0
        dm, dU, _, F_piston = self.chamber(w[3], w[4], X, V, p_port, RT_port, port_open)
        dw[3], dw[4] = dm, dU
        return dw, F_barrel, self.carrier_forces(X, V, F_piston)

    def muzzle_transition(self, t, w):
        ib = self.ib
        z, v, l = w[0], w[1], w[2]
        p = self.mean_pressure(z, v, l)
        p00 = self.breech_pressure(p)
        out = w.copy()
        out[5] = p00
        out[6] = ib.bore_area_m2 * p00 / ((self.ae.gas_velocity_coefficient - 0.5) * ib.charge_mass_kg * v)
        out[7] = t
        out[8] = self.local_pressure(self.gs.port_travel_m, p, l)
        out[9] = self.gas_RT(z, v, l)
        return out

    def next_round_transition(self, t, w):
        """A fresh round: bore and after-effect slots as at ignition, gas chamber kept, start time set."""
        out = self.initial_state()
        out[3], out[4] = w[3], w[4]
        out[10] = t
        return out


# ============================================================================ rotations

def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return (np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]), np.array([[0.0, 0, 0], [0, -s, -c], [0, c, -s]]),
            np.array([[0.0, 0, 0], [0, -c, s], [0, -s, -c]]))


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return (np.array([[c, 0, s], [0.0, 1, 0], [-s, 0, c]]), np.array([[-s, 0, c], [0.0, 0, 0], [-c, 0, -s]]),
            np.array([[-c, 0, -s], [0.0, 0, 0], [s, 0, -c]]))


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return (np.array([[c, -s, 0], [s, c, 0], [0.0, 0, 1]]), np.array([[-s, -c, 0], [c, -s, 0], [0.0, 0, 0]]),
            np.array([[-c, s, 0], [-s, -c, 0], [0.0, 0, 0]]))


# ============================================================================ the coupled model

#: the overrides under which designopt's model is the one transcribed here: the driven parts'
#: energy relative to the gun only (the inertial cross term of designopt.model.mechanism.
#: driven_momentum_ratio is not transcribed), and x, y, z the displacement of the platform
#: frame's origin O1 (robot.dofs.translation_of)
TRANSCRIBED = ["weapon.mechanism.driven_parts_momentum=relative", "robot.dofs.translation_of=turret_axis_at_ground"]


class CoupledNumpy:
    """dx/dt, guards, armed conditions and transitions of designopt's coupled model, in NumPy.

    State x = [t, w (12), q (n), qdot (n), impulse_gas_x, impulse_ground_x], q the free
    coordinates in designopt's order.
    """

    def __init__(self, cfg, *, interval_s=None):
        robot, ground, weapon = cfg.robot, cfg.ground, cfg.weapon
        self.weapon = Weapon(weapon)
        self.duration_s = cfg.simulation.duration_s
        self.interval_s = interval_s
        front, rear = robot.suspension.front, robot.suspension.rear
        if front.hub_mass_kg is None or rear.hub_mass_kg is None:
            raise NotImplementedError("benchmarks/numpy_model.py transcribes the hub-mass suspension form only "
                                      "(hub_mass_kg given for the front and rear units)")
        if weapon.mechanism.driven_parts_momentum != "relative":
            raise NotImplementedError("benchmarks/numpy_model.py transcribes the driven parts' reduced mass relative "
                                      "to the gun only: run both models with "
                                      "weapon.mechanism.driven_parts_momentum=relative (TRANSCRIBED)")
        if robot.dofs.translation_of != "turret_axis_at_ground":
            raise NotImplementedError("benchmarks/numpy_model.py transcribes x, y, z as O1's displacement: run both "
                                      "models with robot.dofs.translation_of=turret_axis_at_ground (TRANSCRIBED)")
        # -- free coordinates (designopt.model.robot.coordinates)
        locked = set(robot.dofs.locked)
        if not robot.dofs.lateral:
            locked.add("y")
        if not robot.dofs.yaw:
            locked.add("yaw")
        if robot.mount.mode == "rigid":
            locked.add("recoil")
        self.coordinates = tuple(c for c in ALL_COORDINATES if c not in locked)
        self.n = len(self.coordinates)
        self.free = np.array([ALL_COORDINATES.index(c) for c in self.coordinates])
        self.states = (("t",) + WEAPON_STATES + self.coordinates + tuple(f"{c}_dot" for c in self.coordinates)
                       + ("impulse_gas_x", "impulse_ground_x"))
        self.i_q = 1 + N_W
        self.i_bolt = self.coordinates.index("bolt")
        self.horizontal_y = robot.dofs.lateral or robot.dofs.yaw
        self.mount = robot.mount if "recoil" in self.coordinates else None

        b, geo = robot.bodies, robot.geometry
        self.g = robot.gravity_m_s2
        total_mass = b.total_mass()
        coeff = ground.coefficients(total_mass * self.g / 4)
        self.k_x, self.c_x, self.k_y, self.c_y, self.c_z = coeff.k_x, coeff.c_x, coeff.k_y, coeff.c_y, coeff.c_z
        k_b, k_z = robot.tires.k_b, coeff.k_z
        self.k_c = k_b * k_z / (k_b ** (2 / 3) + k_z ** (2 / 3)) ** 1.5  # eq. 19 (NOTES 3)
        self.gate_width = ground.contact_gate_width_m
        self.m5 = weapon.mechanism.carrier_mass_kg

        az, el = math.radians(cfg.aim.azimuth_deg), math.radians(cfg.aim.elevation_deg)
        A2 = _rz(az)[0]
        A3 = A2 @ _ry(-el)[0]
        trun = A2 @ np.array(geo.trunnion_m, float)
        ex3 = A3[:, 0]
        ez = np.array([0.0, 0, 1])
        half, r_w, h = geo.track_m / 2, geo.wheel_radius_m, geo.bore_height_m
        xf, xr = geo.front_axle_x_m, geo.rear_axle_x_m
        hub_mass = {"front_left": front.hub_mass_kg, "front_right": front.hub_mass_kg, "rear": rear.hub_mass_kg}

        # points: (name, mass, a0 (R1 part), {slide: direction}, b (Rb part))
        cg = lambda body: np.array(body.cg_m, float)  # noqa: E731
        # Table 2's platform includes its wheels: the hubs' mass, first and second moments come out of it
        hubs_at = [(hub_mass["front_left"], np.array([xf, half, r_w])), (hub_mass["front_right"], np.array([xf, -half, r_w])),
                   (hub_mass["rear"], np.array([xr, 0.0, r_w]))]
        steiner = lambda r: r @ r * np.eye(3) - np.outer(r, r)  # noqa: E731
        m_plat = b.platform.mass_kg - sum(m for m, _ in hubs_at)
        cg_plat = (b.platform.mass_kg * cg(b.platform) - sum(m * r for m, r in hubs_at)) / m_plat
        I_plat = (np.diag([b.platform.Jx_kg_m2, b.platform.Jy_kg_m2, b.platform.Jz_kg_m2])
                  + b.platform.mass_kg * steiner(cg(b.platform)) - sum(m * steiner(r) for m, r in hubs_at)
                  - m_plat * steiner(cg_plat))
        pts = [
            ("platform", m_plat, cg_plat, {}, None),
            ("yaw_mechanism", b.yaw_mechanism.mass_kg, A2 @ cg(b.yaw_mechanism), {}, None),
            ("pitch_mechanism", b.pitch_mechanism.mass_kg, trun + A3 @ cg(b.pitch_mechanism), {}, None),
            ("gun_body", b.gun_body.mass_kg, trun + A3 @ cg(b.gun_body), {"recoil": -ex3}, None),
            ("bolt_carrier", b.bolt_carrier.mass_kg, trun + A3 @ cg(b.bolt_carrier), {"recoil": -ex3, "bolt": -ex3}, None),
            ("front_left_hub", hub_mass["front_left"], np.array([xf, half, r_w]), {"front_left_hub": ez}, None),
            ("front_right_hub", hub_mass["front_right"], np.array([xf, -half, r_w]), {"front_right_hub": ez}, None),
            ("rear_hub", hub_mass["rear"], np.array([xr, 0.0, r_w]), {"rear_hub": ez}, None),
            ("contact_front_left", 0.0, np.array([xf, half, 0.0]), {"front_left_hub": ez}, None),
            ("contact_front_right", 0.0, np.array([xf, -half, 0.0]), {"front_right_hub": ez}, None),
            ("contact_rear_left", 0.0, np.array([xr, 0.0, r_w]), {"rear_hub": ez}, np.array([0.0, half, -r_w])),
            ("contact_rear_right", 0.0, np.array([xr, 0.0, r_w]), {"rear_hub": ez}, np.array([0.0, -half, -r_w])),
            ("rear_mid", 0.0, np.array([xr, 0.0, r_w]), {"rear_hub": ez}, np.array([0.0, 0.0, -r_w])),
            ("breech", 0.0, trun + A3 @ np.array([geo.breech_x_m, 0.0, h]), {"recoil": -ex3}, None),
        ]
        self.point = {p[0]: i for i, p in enumerate(pts)}
        P = len(pts)
        self.n_bodies = 8
        self.mass = np.array([p[1] for p in pts[:8]])
        self.A0 = np.column_stack([p[2] for p in pts])
        self.D = np.zeros((len(SLIDES), 3, P))
        for j, p in enumerate(pts):
            for s, d in p[3].items():
                self.D[SLIDES.index(s), :, j] = d
        self.B = np.column_stack([p[4] if p[4] is not None else np.zeros(3) for p in pts])
        self.has_B = np.array([p[4] is not None for p in pts])
        self.slide_index = np.array([ALL_COORDINATES.index(s) for s in SLIDES])
        # rotational inertia of bodies 1-5 lumped in platform axes (they all turn with it)
        I = lambda body: np.diag([body.Jx_kg_m2, body.Jy_kg_m2, body.Jz_kg_m2])  # noqa: E731
        self.I_tot = (I_plat + A2 @ I(b.yaw_mechanism) @ A2.T
                      + A3 @ (I(b.pitch_mechanism) + I(b.gun_body) + I(b.bolt_carrier)) @ A3.T)
        self.ex3 = ex3
        self.A3 = A3
        # suspension units: (coordinate index in q_full, k, c, cos(phi), droop stop)
        self.units = [(ALL_COORDINATES.index(f"{u}_hub"), spec.stiffness_N_m, spec.damping_N_s_m,
                       math.cos(spec.inclination_rad), spec.droop_stop_stiffness_N_m1_5)
                      for u, spec in (("front_left", front), ("front_right", front), ("rear", rear))]
        self.wheels = [("contact_front_left", "contact_front_left"), ("contact_front_right", "contact_front_right"),
                       ("contact_rear_left", "rear_mid"), ("contact_rear_right", "rear_mid")]
        # ground anchors: the contact points at q = 0
        self.anchor = self.A0 + self.B
        self.order = (("pre_start",) if weapon.ballistics.ignition_pressure_Pa is not None else ()) + \
            ("bore_closed", "bore_open", "rearward", "return") + (("wait",) if interval_s is not None else ("lock",))
        self.max_duration = dict(MAX_DURATION, settle=1.02 * self.duration_s)  # as designopt (margin past the time guard)
        if interval_s is not None:
            self.max_duration["wait"] = interval_s

    # -------------------------------------------------------------------------- mechanics
    def _full(self, v):
        out = np.zeros(len(ALL_COORDINATES))
        out[self.free] = v
        return out

    def kinematics(self, q, qd):
        """Positions (3, P), Jacobians (3, P, n), Jdot qdot (3, P), J_w (3, n), omega, Jdot_w qdot."""
        qf, qdf = self._full(q), self._full(qd)
        roll, pitch, yaw = qf[3], qf[4], qf[5]
        rd, pd, yd = qdf[3], qdf[4], qdf[5]
        X, X1, X2 = _rx(roll)
        Y, Y1, Y2 = _ry(pitch)
        Z, Z1, Z2 = _rz(yaw)
        ZY = Z @ Y
        R1 = ZY @ X
        dR1 = (ZY @ X1, Z @ Y1 @ X, Z1 @ Y @ X)                       # d/droll, d/dpitch, d/dyaw
        Rb = ZY
        dRb = (None, Z @ Y1, Z1 @ Y)
        R1d = dR1[0] * rd + dR1[1] * pd + dR1[2] * yd
        R1dd = (ZY @ X2 * rd * rd + Z @ Y2 @ X * pd * pd + Z2 @ Y @ X * yd * yd
                + 2 * (Z @ Y1 @ X1 * pd * rd + Z1 @ Y @ X1 * yd * rd + Z1 @ Y1 @ X * yd * pd))
        Rbdd = Z @ Y2 * pd * pd + Z2 @ Y * yd * yd + 2 * Z1 @ Y1 * yd * pd
        s, sd = qf[self.slide_index], qdf[self.slide_index]
        A = self.A0 + np.tensordot(s, self.D, 1)
        Ad = np.tensordot(sd, self.D, 1)
        P = A.shape[1]
        pos = qf[:3, None] + R1 @ A + Rb @ self.B
        J = np.zeros((3, P, len(ALL_COORDINATES)))
        J[0, :, 0] = J[1, :, 1] = J[2, :, 2] = 1.0
        J[:, :, 3] = dR1[0] @ A
        J[:, :, 4] = dR1[1] @ A + dRb[1] @ self.B
        J[:, :, 5] = dR1[2] @ A + dRb[2] @ self.B
        J[:, :, self.slide_index] = np.einsum("ij,sjp->ips", R1, self.D)
        Jd_qd = R1dd @ A + 2 * R1d @ Ad + Rbdd @ self.B
        # platform body angular velocity: omega = ex roll' + X^T ey pitch' + X^T Y^T ez yaw'
        Jw = np.zeros((3, len(ALL_COORDINATES)))
        Jw[0, 3] = 1.0
        Jw[:, 4] = X[1, :]             # X^T ey
        YtZ = Y[2, :]                  # Y^T ez
        Jw[:, 5] = X.T @ YtZ
        omega = Jw @ qdf
        wdot_bias = X1[1, :] * rd * pd + (X1.T @ YtZ * rd + X.T @ Y1[2, :] * pd) * yd
        free = self.free
        return pos, J[:, :, free], Jd_qd, Jw[:, free], omega, wdot_bias, R1

    def forces(self, q, qd, F_barrel, F_carrier, kin=None):
        """(M, Q - bias, ground_x, e_x) at (q, qd) with the weapon's forces."""
        pos, J, Jd_qd, Jw, omega, wdot_bias, R1 = self.kinematics(q, qd) if kin is None else kin
        nb = self.n_bodies
        Jb = J[:, :nb, :]
        M = np.einsum("ipn,p,ipm->nm", Jb, self.mass, Jb) + Jw.T @ self.I_tot @ Jw
        bias = np.einsum("ipn,p,ip->n", Jb, self.mass, Jd_qd[:, :nb]) + \
            Jw.T @ (self.I_tot @ wdot_bias + np.cross(omega, self.I_tot @ omega))
        Q = -self.g * (self.mass @ Jb[2])
        # tire-ground contacts and the ground's horizontal springs and dampers
        kc, width = self.k_c, self.gate_width
        ground_x = 0.0
        for contact, corner in self.wheels:
            c, r = self.point[contact], self.point[corner]
            delta = -pos[2, r]
            grad = -J[2, r]
            dp = max(delta, 0.0)
            F_hertz = kc * dp ** 1.5
            xg = dp / width
            gate = math.tanh(xg * xg)
            dgate = (1 - gate * gate) * 2 * xg / width if delta > 0 else 0.0
            u = pos[:, c] - self.anchor[:, c]
            Jc = J[:, c]
            v = Jc @ qd
            damp_x = -gate * self.c_x * v[0]
            Q += (-F_hertz - 0.5 * self.k_x * u[0] ** 2 * dgate) * grad + (damp_x - gate * self.k_x * u[0]) * Jc[0]
            if self.horizontal_y:
                damp_y = -gate * self.c_y * v[1]
                Q += -0.5 * self.k_y * u[1] ** 2 * dgate * grad + (damp_y - gate * self.k_y * u[1]) * Jc[1]
            rate = grad @ qd
            normal_damping = max(self.c_z * gate * rate, -F_hertz)
            Q -= normal_damping * grad
            ground_x += damp_x - gate * self.k_x * u[0]
        # suspension units (springs from the free length, droop stops, dampers)
        qf, qdf = self._full(q), self._full(qd)
        Qf = np.zeros(len(ALL_COORDINATES))
        for i, k, c, cphi, k_droop in self.units:
            dl = qf[i] * cphi
            Qf[i] -= (k * max(dl, 0.0) - k_droop * max(-dl, 0.0) ** 1.5) * cphi + c * cphi * cphi * qdf[i]
        if self.mount is not None:
            m, r = self.mount, qf[6]
            Qf[6] -= (m.stiffness_N_m * r + m.stop_stiffness_N_m1_5 * (max(r - m.travel_m, 0.0) ** 1.5
                                                                      - max(-r - m.travel_m, 0.0) ** 1.5)
                      + m.damping_N_s_m * qdf[6])
        Q += Qf[self.free]
        # the weapon: gas force on the barrel at the breech, the carrier force on the bolt
        e = R1 @ self.ex3
        Q -= F_barrel * (e @ J[:, self.point["breech"]])
        b = self.i_bolt
        Q[b] += F_carrier
        # the driven parts' reduced mass on the bolt (Blagonravov)
        Mr, dMr = self.weapon.reduced_mass(q[b])
        M[b, b] += Mr - self.m5
        bias[b] += 0.5 * dMr * qd[b] ** 2
        return M, Q - bias, ground_x, e[0]

    def wheel_loads(self, x):
        """Normal ground force on each wheel at state x (N; front_left, front_right, rear_left,
        rear_right): the Hertz force plus the gated ground damping, clipped as in ``forces``."""
        n, iq = self.n, self.i_q
        qd = x[iq + n:iq + 2 * n]
        pos, J = self.kinematics(x[iq:iq + n], qd)[:2]
        out = np.empty(len(self.wheels))
        for k, (_, corner) in enumerate(self.wheels):
            r = self.point[corner]
            dp = max(-pos[2, r], 0.0)
            F_hertz = self.k_c * dp ** 1.5
            gate = math.tanh((dp / self.gate_width) ** 2)
            out[k] = F_hertz + max(self.c_z * gate * (-J[2, r] @ qd), -F_hertz)
        return out

    # -------------------------------------------------------------------------- phases
    def rhs(self, phase, x):
        n, iq = self.n, self.i_q
        t, w = x[0], x[1:1 + N_W]
        q, qd = x[iq:iq + n], x[iq + n:iq + 2 * n]
        rates_as = "return" if phase in ("lock", "wait", "settle") else phase
        dw, F_barrel, F_carrier = self.weapon.rates(rates_as, t, w, q[self.i_bolt], qd[self.i_bolt])
        M, f, ground_x, e_x = self.forces(q, qd, F_barrel, F_carrier)
        out = np.empty_like(x)
        out[0] = 1.0
        out[1:1 + N_W] = dw
        out[iq:iq + n] = qd
        out[iq + n:iq + 2 * n] = np.linalg.solve(M, f)
        out[-2] = -F_barrel * e_x
        out[-1] = ground_x
        return out

    def guard(self, phase, x):
        """(g, armed): the phase ends when g falls through 0 where armed > 0."""
        t, w = x[0], x[1:1 + N_W]
        X, V = x[self.i_q + self.i_bolt], x[self.i_q + self.n + self.i_bolt]
        wp = self.weapon
        if phase == "settle":
            return self.duration_s - t, 1.0
        if phase == "wait":
            return w[10] + self.interval_s - t, 1.0
        if phase == "pre_start":
            return wp.ib.shot_start_pressure_Pa - wp.mean_pressure(w[0], 0.0, 0.0), 1.0
        if phase == "bore_closed":
            return wp.gs.port_travel_m - w[2], 1.0
        if phase == "bore_open":
            return wp.ib.travel_to_muzzle_m - w[2], 1.0
        if phase == "rearward":
            return V, X - 0.5 * wp.gs.piston_stroke_m
        if phase == "return":
            return X, -V
        if phase == "lock":
            return w[11] + wp.mech.lock_time_s - t, 1.0
        raise ValueError(phase)

    def transition(self, phase, x):
        """State after the phase's event (a copy of x where the phase has no transition)."""
        out = x.copy()
        t, w = x[0], x[1:1 + N_W]
        if phase == "bore_open":
            out[1:1 + N_W] = self.weapon.muzzle_transition(t, w)
        elif phase == "return" and phase != self.order[-1]:
            out[1 + _W["battery_time"]] = t
        elif phase == self.order[-1]:
            out[1:1 + N_W] = self.weapon.next_round_transition(t, w)
        return out

    def schedule(self, rounds):
        return list(self.order) * rounds + ["settle"]

    # -------------------------------------------------------------------------- rest state
    def static_equilibrium(self, q_guess=None, tol=1e-11):
        """q at rest (gravity, supports, the return spring holding the carrier on its front stop):
        Newton's method with a central-difference Jacobian on Q(q, 0) = 0."""
        n = self.n
        zero = np.zeros(n)

        def residual(q):
            F_static = self.weapon.carrier_forces(q[self.i_bolt], 0.0, 0.0)
            _, f, _, _ = self.forces(q, zero, 0.0, F_static)
            return f
        if q_guess is None:
            q = np.zeros(n)
            q[self.coordinates.index("z")] = -0.008
        else:
            q = np.array(q_guess, float)
        weight = self.mass.sum() * self.g
        for _ in range(100):
            r = residual(q)
            if np.linalg.norm(r) < tol * weight:
                break
            h = 1e-8
            Jac = np.column_stack([(residual(q + h * e) - residual(q - h * e)) / (2 * h) for e in np.eye(n)])
            q = q - np.linalg.solve(Jac, r)
        return q

    def x0(self, q_rest=None):
        q_rest = self.static_equilibrium() if q_rest is None else q_rest
        return np.concatenate([[0.0], self.weapon.initial_state(), q_rest, np.zeros(self.n), [0.0, 0.0]])
