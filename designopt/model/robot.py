"""The robot-weapon multibody model (paper Section 2): five rigid bodies on an elastic ground.

Bodies (Table 2): 1 platform, 2 yaw (azimuth) mechanism, 3 pitch (elevation) mechanism,
4 gun body, 5 bolt carrier. The weapon's internal physics (ballistics, gas system, return
spring, buffer) is not here: it enters through :meth:`RobotModel.generalized_force` as a
force on the gun body along the barrel and an internal carrier/gun force pair.

Frames and coordinates
----------------------
World O0 X0 Y0 Z0 (paper Section 2.1): origin where the turret axis meets the ground at rest
position, X0 forward, Z0 up, Y0 to the left. The platform frame O1 coincides with it at q = 0;
O1 is the platform's point on the turret axis at ground level, so the paper's rotations "about
X0 / Y0" (q3, q4) are rotations about axes through that point.

Free coordinates, named by meaning, in this order (NOTES item 1 gives the paper's q1..q6)::

    x       q1   platform translation along X0                       m
    y       -    platform translation along Y0 (dofs.lateral)         m
    z       q2   platform translation along Z0                       m
    roll    q3   platform rotation about X0 (right-handed)            rad
    pitch   q4   platform rotation about Y0 (right-handed)            rad
    yaw     -    platform rotation about Z0 (dofs.yaw)                rad
    recoil  q5   gun body along its barrel axis X3, positive rearward  m   (removed when mount is rigid)
    bolt    q6   carrier along X3 relative to the gun body, positive rearward, 0 in battery  m
    front_left_hub, front_right_hub, rear_hub   -   hub travels (only with hub masses)    m

``R1 = rot_z(yaw) rot_y(pitch) rot_x(roll)``; positive pitch is NOSE DOWN (right-handed about
Y0, which points left), positive roll lowers the right side. The paper's y and yaw are locked
(NOTES item 9); ``dofs.lateral`` / ``dofs.yaw`` free them, ``dofs.locked`` holds any others
at 0 (reduced models). The rest state is not q = 0: at q = 0 the tires just touch the ground
and the springs are at their free lengths; z, pitch (and x, recoil) at rest come from
:func:`static_equilibrium`.

Chain: body 2 = body 1 turned by the constant azimuth alpha about the platform's z axis (the
turret axis, through O1): ``R2 = R1 rot_z(alpha)``. Body 3 = body 2 turned by the constant
elevation phi about the trunnion axis (parallel to body 2's y axis, through the trunnion point
given in body-2 axes), positive phi raising the muzzle: ``R3 = R2 rot_y(-phi)``. Bodies 4
and 5 keep R3 and translate along its x axis (the barrel axis, pointing to the muzzle) by
``-recoil`` and ``-(recoil + bolt)``. Body centres of mass are given in these frames
(platform and yaw mechanism from O1, the rest from the trunnion).

Supports (the modelling choice for NOTES item 10 and eqs. 16-21)
-----------------------------------------------------------------
Four wheels: front left/right at ``(front_axle_x, +-track/2)``, rear left/right at
``(rear_axle_x, +-track/2)`` in platform axes. Each front wheel hangs on its own suspension
unit (k_t, c_t, inclined phi_1); the two rear wheels are carried by a rear axle beam, massless
and rigid, pivoting freely in roll on a hub that the single rear unit (k_s, c_s, phi_2) in the
firing plane supports. A free roll pivot makes the two rear tires share the beam's load
equally, so the beam stays level (its roll relative to the platform is -roll) and both rear
tires have the same deflection: the rear corner is the front one with twice the tire
coefficient. Roll stiffness therefore comes from the front units only (a three-point support).

Each unit's hub (a front wheel; the rear beam's pivot) is guided along the platform's z axis;
the unit, inclined at phi from the vertical, shortens by ``cos(phi)`` times the hub's travel
(eq. 21's cos phi factors; the guide carries the off-axis components). A corner is the series
chain platform -- unit -- hub -- tire/ground -- ground. Two forms, chosen per unit by
``suspension.<front|rear>.hub_mass_kg``:

* **Hub mass** (option (a) of the design brief; used by configs/robot_paper.yaml): the hub
  is a point mass with its travel as a coordinate (``front_left_hub``, ``front_right_hub``,
  ``rear_hub``: m, positive compressing the unit, 0 at the unit's free length), its mass moved
  out of the platform's Table 2 mass (which includes the wheels). 6 + 3 DOF with the recoil
  free, 5 + 3 with the rigid mount. Exact for springs and dampers of any size, at the cost of
  stiff hub modes (80-110 Hz). A droop stop (Hertz, at the free length) keeps the unit from
  extending; a lifted wheel hangs on it.
* **Massless hub** (``hub_mass_kg: null``, the paper's 6 DOF): the hub sits where the two
  springs balance (:func:`designopt.model.supports.series_split`, Newton steps inside the
  expression), so each corner is one series element of the platform's coordinates, as close as
  the paper's separate F_w (eq. 16) and F_a (eq. 21) come to a consistent series coupling.
  Springs are exact (with the dampers at 0 the model conserves T + Pi exactly). The dampers are
  approximate: the hub moves with the *elastic* split, so the unit's dashpot acts on ``d/dt dl``
  of that split (Rayleigh, eq. 6 with NOTES 2) and the ground's on ``d/dt delta``. That is
  exact for stiffness-proportional damping and good while ``c |lambda| << k`` for every dashpot
  against the spring it is in series with; otherwise it is wrong, e.g. with the paper's ground
  dashpots it gives a bounce damping ratio of 0.86 where the exact massless hub gives 0.97, and
  a unit whose damper is far stiffer than its spring (c omega >> k, it locks) is shown as
  dissipating ever more when it dissipates almost nothing. An exact massless hub needs a
  first-order state of its own (a DAE), which the Lagrange form here does not carry; a light
  hub mass is the exact alternative.

The tire's contact point is its lowest point in platform (rear: beam) axes at the hub's
position; the tire-ground element acts vertically (world) on it.

At each contact the ground also has horizontal springs k_x (and k_y when y or yaw is free)
acting on the contact point's displacement from its position at q = 0, and dashpots c_x, c_y,
all faded out by the smooth contact gate so a lifted wheel transmits nothing (see
``supports.horizontal_ground_potential``). The wheel's contact point is the tire's lowest
point in platform (rear: beam) axes; the hub's own travel is neglected in the horizontal
(massless form; a mm times a mrad) or included (hub-mass form).

Table 1's units (NOTES item 7) are the config's business: every value is SI there, and
configs/robot_paper.yaml states its reading and the rest state, frequencies and damping
ratios it gives (print them for any parameter set with :func:`describe_rest`).

Gun mount: ``mount.mode = rigid`` locks recoil (the paper's experiment); ``elastic`` adds a
spring-damper k_m, c_m on recoil from 0 and compliant stops at +-travel,
``2/5 k_stop max(|recoil| - travel, 0)^2.5``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

from designopt.model import kinematics as kin
from designopt.model import supports as sup
from designopt.model.lagrange import EquationsOfMotion, RigidBody
from designopt.model.lagrange import generalized_force as point_force
from designopt.model.lagrange import gravity_potential, kinetic_energy, lagrange_equations, rayleigh_dissipation
from designopt.model.robot_params import (ALL_COORDINATES, PAPER_COORDINATES, UNITS, WHEELS, Bodies, Body, Dofs,
                                          Geometry, GroundCoefficients, GroundParams, Mount, RobotParams, Suspension,
                                          SuspensionUnit, Tires, carve_out_point_masses, coordinates, hub_positions,
                                          sprung_platform)

#: the model's names; the parameter sets (designopt.model.robot_params) are re-exported, the rest
#: state and the modes are designopt.model.robot_rest
__all__ = ["RobotModel", "build_robot", "hub_positions", "sprung_platform", "carve_out_point_masses",
           "Body", "Bodies", "Geometry", "SuspensionUnit", "Suspension", "Tires", "Mount", "Dofs", "RobotParams", "GroundParams", "GroundCoefficients", "ALL_COORDINATES", "PAPER_COORDINATES", "WHEELS", "UNITS", "coordinates"]


# =========================================================================== the model


@dataclass(frozen=True, eq=False)
class RobotModel:
    """Expressions of the robot-weapon system in its free coordinates q and velocities qdot.

    T, Pi, D: kinetic energy (eq. 2), potential energy (eqs. 3-5; tires, units, ground
    springs, mount) and Rayleigh function (eq. 6) of the supports; ``Q_supports``: the
    remaining support forces (ground dashpots, clipped and gated; they need no potential).
    ``signals``: named expressions of (q, qdot), e.g. wheel loads, for output.
    """

    robot: RobotParams
    ground_params: GroundParams
    ground: GroundCoefficients
    azimuth_rad: float        # or an SX symbol (a model whose values are inputs, coupled.build's values)
    elevation_rad: float
    coordinates: tuple[str, ...]
    q: ca.SX
    qdot: ca.SX
    bodies: tuple[RigidBody, ...]
    T: ca.SX
    Pi: ca.SX
    D: ca.SX
    Q_supports: ca.SX
    k_c: float  # N/m^1.5, series tire-ground coefficient (eq. 19)
    muzzle_position: ca.SX  # 3x1, world
    barrel_direction: ca.SX  # 3x1 unit vector along the barrel axis, towards the muzzle (world)
    breech_point: ca.SX  # 3x1, where the breech force acts (on the barrel axis, body 4)
    carrier_point: ca.SX  # 3x1, carrier's point on the barrel axis (body 5)
    gun_point_jacobian_at_carrier: ca.SX  # d/dq of the body-4 material point coincident with carrier_point
    wheel_deflection: ca.SX  # 4x1, combined tire + ground deflection delta of each wheel (m; < 0: clearance, hub form)
    wheel_load: ca.SX  # 4x1, normal ground force on each wheel (N, >= 0)
    wheel_shear: ca.SX  # 4x2, horizontal ground force (x, y) on each wheel (N, world axes)
    suspension_compression: ca.SX  # 3x1, compression dl of each unit from its free length (m)
    suspension_force: ca.SX  # 3x1, force along each unit's axis (N, pushing apart)
    signals: dict = field(repr=False)
    #: named world points (3x1 expressions of q, m) of the kinematic chain, for drawing the robot
    #: (designopt.io.animation): contacts, hubs, wheel centres, the chassis box, turret, barrel, carrier
    points: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return len(self.coordinates)

    def index(self, name: str) -> int:
        try:
            return self.coordinates.index(name)
        except ValueError:
            raise KeyError(f"coordinate {name!r} is not free in this model; free: {', '.join(self.coordinates)}") from None

    @property
    def linear_momentum(self) -> ca.SX:
        """Total linear momentum ``sum_k m_k dR_k/dt`` of all bodies (the five, and hubs), world axes, 3x1."""
        p = ca.SX.zeros(3)
        for body in self.bodies:
            p += body.mass * kin.point_velocity(ca.SX(body.position), self.q, self.qdot)
        return p

    def generalized_force(self, F_gun_axial, F_carrier_axial) -> ca.SX:
        """Q (eq. 9) of the weapon's forces, both positive rearward (in the recoil direction).

        ``F_gun_axial`` acts on the gun body along the barrel axis (the breech force S p of
        eq. 24, or any resultant the weapon transmits to its receiver along the bore).
        ``F_carrier_axial`` acts on the carrier along the axis, with its reaction on the gun
        body at the same point: an internal pair, so it does work only on ``bolt``.
        """
        e = self.barrel_direction
        Q = point_force(-F_gun_axial * e, self.breech_point, self.q)
        if "bolt" in self.coordinates:
            f = -F_carrier_axial * e
            J_carrier = ca.jacobian(self.carrier_point, self.q)
            Q += (J_carrier - self.gun_point_jacobian_at_carrier).T @ f
        return Q

    def eom(self, Q_extra=None, *, T_extra=0, Pi_extra=0, D_extra=0) -> EquationsOfMotion:
        """Eq. (11) from the Lagrange builder, with extra generalized forces and energies.

        ``Q_extra`` (n x 1, e.g. from :meth:`generalized_force`) may depend on q, qdot and other
        symbols (time, weapon states); ``T_extra``, ``Pi_extra``, ``D_extra`` let a caller add
        energy terms of q, qdot (e.g. reduced masses of driven parts on ``bolt``).
        """
        Q = self.Q_supports if Q_extra is None else self.Q_supports + Q_extra
        return lagrange_equations(self.T + T_extra, self.Pi + Pi_extra, self.D + D_extra, Q, self.q, self.qdot)

    def function(self, name: str, exprs: dict) -> ca.Function:
        """A ``ca.Function`` (q, qdot) -> named outputs, e.g. ``model.function('s', model.signals)``."""
        return ca.Function(name, [self.q, self.qdot], list(exprs.values()), ["q", "qdot"], list(exprs))


def _number_or_symbol(value):
    return value if isinstance(value, ca.SX) else float(value)


def build_robot(robot: RobotParams, ground: GroundParams, *, azimuth_rad: float, elevation_rad: float,
                sym=ca.SX) -> RobotModel:
    """The robot-weapon model at a constant azimuth and elevation (rad), as SX expressions.

    Long: the kinematic chain, then T, Pi, D and Q in the order of the paper's derivation, each block
    on the expressions of those before it (a split would pass them around by the dozen)."""
    if sym is not ca.SX:
        raise TypeError("build_robot supports sym=ca.SX only (the Lagrange builder works on SX)")
    names = coordinates(robot)
    free = {name: ca.SX.sym(name) for name in names}
    q = ca.vertcat(*free.values())
    qdot = ca.vertcat(*(ca.SX.sym(f"{name}_dot") for name in names))
    c = {name: free.get(name, 0.0) for name in ALL_COORDINATES}

    b, geo, g = robot.bodies, robot.geometry, robot.gravity_m_s2
    total_mass = b.total_mass()
    coeff = ground.coefficients(total_mass * g / 4)
    width = ground.contact_gate_width_m

    # --- kinematic chain ---------------------------------------------------------------
    R1 = kin.rot_z(c["yaw"]) @ kin.rot_y(c["pitch"]) @ kin.rot_x(c["roll"])
    # r1: the platform frame's origin O1 (turret axis, ground level: every station is given from
    # it). x, y, z are the displacement of body 1's centre of mass (paper Section 2.1, q1 and q2)
    # unless dofs.translation_of says O1: then r1 + R1 cg1 = cg1 + (x, y, z)
    translation, cg1 = ca.vertcat(c["x"], c["y"], c["z"]), ca.vertcat(*b.platform.cg_m)
    r1 = translation + (cg1 - R1 @ cg1 if robot.dofs.translation_of == "centre_of_mass" else 0)
    R2 = R1 @ kin.rot_z(azimuth_rad)
    R3 = R2 @ kin.rot_y(-elevation_rad)
    trunnion = r1 + R2 @ ca.vertcat(*geo.trunnion_m)

    def on_barrel(x_along, shift):
        """Point of bodies 3-5 at body-3 coordinates (x_along - shift, 0, bore height)."""
        return trunnion + R3 @ ca.vertcat(x_along - shift, 0, geo.bore_height_m)

    def cg_in_3(body: Body, shift):
        return trunnion + R3 @ (ca.vertcat(*body.cg_m) - ca.vertcat(shift, 0, 0))

    front, rear = robot.suspension.front, robot.suspension.rear
    units = {"front_left": front, "front_right": front, "rear": rear}
    hub_mass = {u: units[u].hub_mass_kg for u in UNITS if units[u].hub_mass_kg is not None}
    half, r_w = geo.track_m / 2, geo.wheel_radius_m
    hub_at = hub_positions(geo)
    platform_mass, platform_cg, platform_inertia = sprung_platform(robot)

    recoil, bolt = c["recoil"], c["bolt"]
    bodies = [
        RigidBody("platform", platform_mass, platform_inertia, r1 + R1 @ platform_cg, R1),
        RigidBody("yaw_mechanism", b.yaw_mechanism.mass_kg, b.yaw_mechanism.inertia,
                  r1 + R2 @ ca.vertcat(*b.yaw_mechanism.cg_m), R2),
        RigidBody("pitch_mechanism", b.pitch_mechanism.mass_kg, b.pitch_mechanism.inertia,
                  cg_in_3(b.pitch_mechanism, 0.0), R3),
        RigidBody("gun_body", b.gun_body.mass_kg, b.gun_body.inertia, cg_in_3(b.gun_body, recoil), R3),
        RigidBody("bolt_carrier", b.bolt_carrier.mass_kg, b.bolt_carrier.inertia,
                  cg_in_3(b.bolt_carrier, recoil + bolt), R3),
    ]
    barrel_direction = R3[:, 0]
    muzzle = on_barrel(geo.muzzle_x_m, recoil)
    breech = on_barrel(geo.breech_x_m, recoil)
    carrier_x = b.bolt_carrier.cg_m[0]
    carrier_point = on_barrel(carrier_x, recoil + bolt)
    xi = ca.SX.sym("xi")  # body-4 material coordinate of the point coincident with the carrier's
    J_gun_at_carrier = ca.substitute(ca.jacobian(on_barrel(xi, recoil), q), xi, carrier_x - bolt)

    # --- supports ------------------------------------------------------------------------
    # Each unit's hub: with a hub mass, its travel s along the platform's z axis is a coordinate;
    # massless, s = 0 here and the split below finds it. Contact points at the unit's free length.
    guide = R1[:, 2]
    travel = {u: c[f"{u}_hub"] for u in UNITS}
    R_beam = kin.rot_z(c["yaw"]) @ kin.rot_y(c["pitch"])  # the rear beam stays level in roll
    front_hub = {side: r1 + R1 @ hub_at[f"front_{side}"] + travel[f"front_{side}"] * guide for side in ("left", "right")}
    rear_hub = r1 + R1 @ hub_at["rear"] + travel["rear"] * guide  # the beam's pivot
    rear_mid = rear_hub - R_beam @ ca.vertcat(0, 0, r_w)
    contacts = {
        "front_left": front_hub["left"] - R1 @ ca.vertcat(0, 0, r_w),
        "front_right": front_hub["right"] - R1 @ ca.vertcat(0, 0, r_w),
        "rear_left": rear_mid + R_beam @ ca.vertcat(0, half, 0),
        "rear_right": rear_mid + R_beam @ ca.vertcat(0, -half, 0),
    }
    hubs = {"front_left": front_hub["left"], "front_right": front_hub["right"], "rear": rear_hub}
    k_c = sup.series_hertz_coefficient(robot.tires.k_b, coeff.k_z)
    corner, Pi_units = {}, ca.SX(0)  # unit -> (deflection of its tires, unit compression)
    for unit, approach, k_tires in (("front_left", -contacts["front_left"][2], k_c),
                                    ("front_right", -contacts["front_right"][2], k_c),
                                    ("rear", -rear_mid[2], 2 * k_c)):
        spec = units[unit]
        if unit in hub_mass:
            # the unit is at its free length at s = 0 and a droop stop keeps it from extending
            bodies.append(RigidBody.point_mass(f"{unit}_hub", hub_mass[unit], hubs[unit]))
            dl_unit = sup.suspension_compression(travel[unit], spec.inclination_rad)
            Pi_units += sup.suspension_potential(spec.stiffness_N_m, ca.fmax(dl_unit, 0))
            Pi_units += 0.4 * spec.droop_stop_stiffness_N_m1_5 * sup.positive_power(-dl_unit, 2.5)
            corner[unit] = (approach, dl_unit)
        else:
            delta_unit, s_unit = sup.series_split(approach, k_tires, spec.vertical_stiffness)
            dl_unit = sup.suspension_compression(s_unit, spec.inclination_rad)
            Pi_units += sup.suspension_potential(spec.stiffness_N_m, dl_unit)
            corner[unit] = (delta_unit, dl_unit)
    bodies = tuple(bodies)
    delta = {"front_left": corner["front_left"][0], "front_right": corner["front_right"][0],
             "rear_left": corner["rear"][0], "rear_right": corner["rear"][0]}
    dl = ca.vertcat(*(corner[u][1] for u in UNITS))
    # vertcat, not DM: stiffness and damping may be design variables (CasADi symbols)
    k_units = ca.vertcat(*(units[u].stiffness_N_m for u in UNITS))
    c_units = ca.vertcat(*(units[u].damping_N_s_m for u in UNITS))

    horizontal_y = robot.dofs.lateral or robot.dofs.yaw  # paper: rigid sideways (NOTES 9)
    # contact points at q = 0; expressions (not numbers) so that the geometry may be symbolic
    anchors = {w: ca.substitute(p, q, ca.DM.zeros(len(names))) for w, p in contacts.items()}

    Pi = gravity_potential(bodies, g)
    Pi += sum(sup.hertz_potential(k_c, delta[w]) for w in WHEELS)
    Pi += Pi_units
    D = rayleigh_dissipation(c_units, dl, q, qdot)
    Q = ca.SX.zeros(len(names))
    loads, shears = [], []
    for w in WHEELS:
        gate = sup.contact_gate(delta[w], width)
        u = contacts[w] - anchors[w]
        Pi += sup.horizontal_ground_potential(coeff.k_x, u[0], gate)
        J_p = ca.jacobian(contacts[w], q)
        v = J_p @ qdot
        damping = ca.vertcat(sup.horizontal_ground_damping_force(coeff.c_x, v[0], gate), 0, 0)
        shear_x = damping[0] - gate * coeff.k_x * u[0]
        shear_y = ca.SX(0)
        if horizontal_y:
            Pi += sup.horizontal_ground_potential(coeff.k_y, u[1], gate)
            damping[1] = sup.horizontal_ground_damping_force(coeff.c_y, v[1], gate)
            shear_y = damping[1] - gate * coeff.k_y * u[1]
        grad_delta = ca.gradient(delta[w], q)
        rate = ca.dot(grad_delta, qdot)
        normal_damping = sup.normal_damping_force(k_c, coeff.c_z, delta[w], rate, width)
        Q += J_p.T @ damping - normal_damping * grad_delta
        loads.append(sup.hertz_force(k_c, delta[w]) + normal_damping)
        shears.append(ca.horzcat(shear_x, shear_y))

    dl_rate = ca.jacobian(dl, q) @ qdot
    stops = ca.vertcat(*(units[u].droop_stop_stiffness_N_m1_5 * sup.positive_power(-dl[i], 1.5) for i, u in enumerate(UNITS)))
    unit_force = k_units * ca.fmax(dl, 0) - stops + c_units * dl_rate

    if "recoil" in names:
        m = robot.mount
        Pi += 0.5 * m.stiffness_N_m * recoil ** 2
        Pi += 0.4 * m.stop_stiffness_N_m1_5 * (sup.positive_power(recoil - m.travel_m, 2.5)
                                                + sup.positive_power(-recoil - m.travel_m, 2.5))
        D += 0.5 * m.damping_N_s_m * qdot[names.index("recoil")] ** 2

    T = kinetic_energy(bodies, q, qdot)
    wheel_deflection = ca.vertcat(*(delta[w] for w in WHEELS))
    wheel_load = ca.vertcat(*loads)
    wheel_shear = ca.vertcat(*shears)
    signals = {
        **{f"{w}_deflection": delta[w] for w in WHEELS},
        **{f"{w}_load": loads[i] for i, w in enumerate(WHEELS)},
        **{f"{w}_shear_x": shears[i][0] for i, w in enumerate(WHEELS)},
        **{f"{w}_shear_y": shears[i][1] for i, w in enumerate(WHEELS)},
        **{f"{u}_compression": dl[i] for i, u in enumerate(UNITS)},
        **{f"{u}_force": unit_force[i] for i, u in enumerate(UNITS)},
        "muzzle_x": muzzle[0], "muzzle_y": muzzle[1], "muzzle_z": muzzle[2],
        # displacements of body 1's centre of mass and of the frame origin O1 (either is x, y, z)
        **{f"body1_cg_{a}": (r1 + R1 @ cg1 - cg1)[i] for i, a in enumerate("xyz")},
        **{f"turret_ground_{a}": r1[i] for i, a in enumerate("xyz")},
        "barrel_x": barrel_direction[0], "barrel_y": barrel_direction[1], "barrel_z": barrel_direction[2],
    }
    return RobotModel(
        robot=robot, ground_params=ground, ground=coeff, azimuth_rad=_number_or_symbol(azimuth_rad), elevation_rad=_number_or_symbol(elevation_rad),
        coordinates=tuple(names), q=q, qdot=qdot, bodies=bodies, T=T, Pi=Pi, D=D, Q_supports=Q, k_c=k_c,
        muzzle_position=muzzle, barrel_direction=barrel_direction, breech_point=breech, carrier_point=carrier_point,
        gun_point_jacobian_at_carrier=J_gun_at_carrier, wheel_deflection=wheel_deflection, wheel_load=wheel_load,
        wheel_shear=wheel_shear, suspension_compression=dl, suspension_force=unit_force, signals=signals,
        points=_drawing_points(geo, b.platform, r1, R1, R_beam, contacts, hubs, trunnion, breech, muzzle,
                               carrier_point),
    )


def _drawing_points(geo: Geometry, platform: Body, r1, R1, R_beam, contacts, hubs, trunnion, breech, muzzle,
                    carrier) -> dict:
    """World points of the robot for a drawing. The chassis is drawn as a box between the axles
    from the axle height up to as far above the platform's centre of mass (an assumption: the
    paper gives no body shape), the turret as a post from the deck to the trunnion."""
    r_w, half = geo.wheel_radius_m, geo.track_m / 2
    deck = ca.fmax(2 * platform.cg_m[2] - r_w, r_w)   # (values may be symbols: a compiled model's inputs)
    corners = {f"chassis_{fb}_{side}_{level}": r1 + R1 @ ca.vertcat(x, y, z)
               for fb, x in (("front", geo.front_axle_x_m), ("rear", geo.rear_axle_x_m))
               for side, y in (("left", half), ("right", -half))
               for level, z in (("low", r_w), ("deck", deck))}
    wheels = {f"{w}_wheel": contacts[w] + (R1 if w.startswith("front") else R_beam) @ ca.vertcat(0, 0, r_w)
              for w in contacts}
    return {**{f"{w}_contact": p for w, p in contacts.items()}, **{f"{u}_hub": p for u, p in hubs.items()},
            **wheels, **corners, "turret_base": r1 + R1 @ ca.vertcat(0, 0, deck), "trunnion": trunnion,
            "breech": breech, "muzzle": muzzle, "carrier": carrier}
