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

import math
from dataclasses import dataclass, field
from typing import Literal, Optional

import casadi as ca
import numpy as np

from designopt.errors import CannotStand
from designopt.model import kinematics as kin
from designopt.model import supports as sup
from designopt.model.lagrange import EquationsOfMotion, RigidBody
from designopt.model.lagrange import generalized_force as point_force
from designopt.model.lagrange import gravity_potential, kinetic_energy, lagrange_equations, rayleigh_dissipation
from designopt.schema import param, section_field

__all__ = [
    "Body",
    "Bodies",
    "Geometry",
    "SuspensionUnit",
    "Suspension",
    "Tires",
    "Mount",
    "Dofs",
    "RobotParams",
    "GroundParams",
    "GroundCoefficients",
    "RobotModel",
    "LinearModes",
    "DampedMode",
    "ALL_COORDINATES",
    "PAPER_COORDINATES",
    "WHEELS",
    "UNITS",
    "coordinates",
    "build_robot",
    "static_equilibrium",
    "linear_modes",
    "describe_rest",
]

#: every coordinate the model knows, in the order they appear in q
ALL_COORDINATES = ("x", "y", "z", "roll", "pitch", "yaw", "recoil", "bolt",
                   "front_left_hub", "front_right_hub", "rear_hub")
#: NOTES item 1: the paper's names of the coordinates of its 6-DOF model
PAPER_COORDINATES = {"x": "q1", "z": "q2", "roll": "q3", "pitch": "q4", "recoil": "q5", "bolt": "q6"}
WHEELS = ("front_left", "front_right", "rear_left", "rear_right")
#: suspension units (eq. 21: two front, one rear in the firing plane)
UNITS = ("front_left", "front_right", "rear")


# =========================================================================== parameters


# Ranges (ge/le) on the numbers below are plausibility envelopes, not design limits: a wheeled
# robot of tens to hundreds of kilograms (the paper's: 130 kg, wheelbase 0.72 m, track 0.62 m,
# wheel radius 0.125 m, Tables 1-2), every length within 3 m, every rate within 1e8 N/m and every
# damper within 1e5 N s/m (100x and 300x the paper's suspension), so that a value typed in mm,
# g or N/mm for m, kg or N/m is refused with the unit slip named (schema._unit_slip).
@dataclass(frozen=True, kw_only=True)
class Body:
    """Mass, principal inertia about the centre of mass (body axes) and centre of mass of a body."""

    mass_kg: float = param(unit="kg", doc="mass m_k (Table 2)", gt=0, le=2000)
    Jx_kg_m2: float = param(unit="kg m^2", doc="moment of inertia about the body's x axis (Table 2)", ge=0, le=2000)
    Jy_kg_m2: float = param(unit="kg m^2", doc="moment of inertia about the body's y axis (Table 2)", ge=0, le=2000)
    Jz_kg_m2: float = param(unit="kg m^2", doc="moment of inertia about the body's z axis (Table 2)", ge=0, le=2000)
    cg_m: tuple[float, ...] = param(unit="m", doc="centre of mass (x, y, z) in the body's reference frame (see Bodies)", ge=-3, le=3)

    def check(self) -> None:
        if len(self.cg_m) != 3:
            raise ValueError("cg_m", "a list of 3 numbers (x, y, z)")

    def inertia_inconsistency(self) -> Optional[str]:
        """A note when the principal moments break the triangle inequality (not a rigid body's).

        Not an error: Table 2's gun body (Jy 0.0127 > Jx + Jz = 0.0097 kg m^2) does, and it is
        kept as printed (NOTES item 8); the mass matrix stays positive definite.
        """
        J = (self.Jx_kg_m2, self.Jy_kg_m2, self.Jz_kg_m2)
        for i, axis in enumerate("xyz"):
            if J[i] > J[(i + 1) % 3] + J[(i + 2) % 3] * (1 + 1e-12):
                return (f"J{axis} = {J[i]:.4g} kg m^2 exceeds the sum of the other two principal moments "
                        f"({J[(i + 1) % 3] + J[(i + 2) % 3]:.4g}): no rigid body has these about its centre of mass")
        return None

    @property
    def inertia(self) -> np.ndarray:
        return np.diag([self.Jx_kg_m2, self.Jy_kg_m2, self.Jz_kg_m2])


@dataclass(frozen=True, kw_only=True)
class Bodies:
    """The five bodies of Table 2. Centres of mass: platform and yaw mechanism from O1 in their
    own axes; pitch mechanism, gun body (at recoil 0) and carrier (in battery) from the
    trunnion point in body-3 axes (x along the barrel to the muzzle, z up at zero elevation).

    NOTES item 8: Table 2 gives the 0.395 kg carrier Jx = 0.0088, Jy = 0.0089 kg m^2, more than
    the 3.16 kg gun body's Jx = 0.00042 and about 10x what a 0.4 kg, 0.15 m bar has
    (~0.0008 kg m^2); the rows may be about another point or mis-typed. The gun body's row
    itself breaks the triangle inequality (Jy = 0.0127 > Jx + Jz = 0.0097), which principal
    moments about a centre of mass cannot (:meth:`Body.inertia_inconsistency`). They are config
    values, kept as printed in configs/robot_paper.yaml; their effect on the robot's motion is
    small (the bodies are light and barely rotate relative to the platform).
    """

    def all(self) -> tuple[Body, ...]:
        return (self.platform, self.yaw_mechanism, self.pitch_mechanism, self.gun_body, self.bolt_carrier)

    platform: Body = section_field(doc="body 1, the robot platform (110 kg)")
    yaw_mechanism: Body = section_field(doc="body 2, the yaw (azimuth) mechanism")
    pitch_mechanism: Body = section_field(doc="body 3, the pitch (elevation) mechanism")
    gun_body: Body = section_field(doc="body 4, the gun body (receiver, barrel)")
    bolt_carrier: Body = section_field(doc="body 5, the bolt carrier")

    def total_mass(self) -> float:
        return sum(b.mass_kg for b in self.all())


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """Geometry the paper does not give (every value in the config is an assumption)."""

    front_axle_x_m: float = param(unit="m", doc="front wheel stations ahead of the turret axis", gt=0, le=3)
    rear_axle_x_m: float = param(unit="m", doc="rear wheel stations' x (negative: behind the turret axis)", ge=-3, lt=0)
    track_m: float = param(unit="m", doc="lateral distance between left and right contact points", gt=0, le=3)
    wheel_radius_m: float = param(unit="m", doc="wheel axle above its contact point (the rear beam pivots at this height)",
                                  ge=0.02, le=1)
    trunnion_m: tuple[float, ...] = param(unit="m", doc="trunnion point (x, y, z) from O1 in yaw-mechanism axes", ge=-3, le=3)
    bore_height_m: float = param(unit="m", doc="barrel axis above the trunnion axis (body-3 z)", ge=-1, le=1)
    breech_x_m: float = param(unit="m", doc="breech face on the barrel axis, ahead of the trunnion (body-3 x, recoil 0)", ge=-2, le=2)
    muzzle_x_m: float = param(unit="m", doc="muzzle on the barrel axis, ahead of the trunnion (body-3 x, recoil 0)", ge=-3, le=3)

    def check(self) -> None:
        if len(self.trunnion_m) != 3:
            raise ValueError("trunnion_m", "a list of 3 numbers (x, y, z)")
        if self.muzzle_x_m <= self.breech_x_m:
            raise ValueError("muzzle_x_m", f"a position ahead of breech_x_m = {self.breech_x_m}")


@dataclass(frozen=True, kw_only=True)
class SuspensionUnit:
    """A spring-damper unit of eq. (21), rates along its own axis."""

    stiffness_N_m: float = param(unit="N/m", doc="spring rate k along the unit's axis (k_t front, k_s rear)", gt=0, le=1e8)
    damping_N_s_m: float = param(unit="N s/m", doc="damper c along the unit's axis (c_t front, c_s rear)", ge=0, le=1e5)
    inclination_deg: float = param(unit="deg", doc="inclination from the vertical (phi_1 front, phi_2 rear)", ge=0, lt=80)
    travel_m: float = param(unit="m", doc="compression travel of the unit from its free length", gt=0, le=0.5)
    hub_mass_kg: Optional[float] = param(unit="kg", doc="unsprung mass on the unit (front: one wheel; rear: beam and both "
                                         "wheels); null: massless hub, no hub coordinate", default=None, gt=0, le=200)
    droop_stop_stiffness_N_m1_5: float = param(unit="N/m^1.5", doc="stop at full extension (with a hub mass)",
                                               default=1e8, gt=0, le=1e12)

    @property
    def inclination_rad(self) -> float:
        return self.inclination_deg * (math.pi / 180)   # not math.radians: the value may be a CasADi symbol

    @property
    def vertical_stiffness(self) -> float:
        return sup.suspension_vertical_stiffness(self.stiffness_N_m, self.inclination_rad)


@dataclass(frozen=True, kw_only=True)
class Suspension:
    front: SuspensionUnit = section_field(doc="each of the two front units, one per front wheel")
    rear: SuspensionUnit = section_field(doc="the single rear unit carrying the rear axle beam")


@dataclass(frozen=True, kw_only=True)
class Tires:
    """Tire (rubber band) Hertz coefficient k_b: given directly, or from eq. (20)."""

    hertz_coefficient_N_m1_5: Optional[float] = param(unit="N/m^1.5", doc="k_b given directly", default=None, gt=0, le=1e10)
    rubber_modulus_Pa: Optional[float] = param(unit="Pa", doc="eq. 20: rubber Young's modulus E", default=None, ge=1e5, le=1e10)
    band_width_m: Optional[float] = param(unit="m", doc="eq. 20: band width b", default=None, gt=0, le=1)
    radius_m: Optional[float] = param(unit="m", doc="eq. 20: wheel radius at the band r_l", default=None, ge=0.02, le=1)
    band_height_m: Optional[float] = param(unit="m", doc="eq. 20: band height h", default=None, gt=0, le=0.5)

    def check(self) -> None:
        eq20 = (self.rubber_modulus_Pa, self.band_width_m, self.radius_m, self.band_height_m)
        if self.hertz_coefficient_N_m1_5 is None and any(v is None for v in eq20):
            raise ValueError("hertz_coefficient_N_m1_5", "a number, or all of rubber_modulus_Pa, band_width_m, "
                             "radius_m and band_height_m (eq. 20)")
        if self.hertz_coefficient_N_m1_5 is not None and any(v is not None for v in eq20):
            raise ValueError("hertz_coefficient_N_m1_5", "null when the eq. 20 inputs are given (one source for k_b)")

    @property
    def k_b(self) -> float:
        if self.hertz_coefficient_N_m1_5 is not None:
            return self.hertz_coefficient_N_m1_5
        return sup.tire_hertz_coefficient(self.rubber_modulus_Pa, self.band_width_m, self.radius_m,
                                          self.band_height_m)


@dataclass(frozen=True, kw_only=True)
class Mount:
    """How the gun body sits in the pitch mechanism: rigid (recoil locked) or elastic."""

    mode: Literal["rigid", "elastic"] = param(doc="rigid: recoil locked (the paper's experiment); elastic: "
                                              "spring-damper with travel stops", default="rigid")
    stiffness_N_m: Optional[float] = param(unit="N/m", doc="mount spring k_m (elastic)", default=None, gt=0, le=2e7)
    damping_N_s_m: float = param(unit="N s/m", doc="mount damper c_m (elastic)", default=0.0, ge=0, le=1e5)
    travel_m: Optional[float] = param(unit="m", doc="free travel to either stop (elastic)", default=None, gt=0, le=0.2)
    stop_stiffness_N_m1_5: float = param(unit="N/m^1.5", doc="Hertz stiffness of the travel stops", default=1e9, gt=0, le=1e12)

    def check(self) -> None:
        if self.mode == "elastic":
            for name in ("stiffness_N_m", "travel_m"):
                if getattr(self, name) is None:
                    raise ValueError(name, "a number when mode is 'elastic'")


@dataclass(frozen=True, kw_only=True)
class Dofs:
    lateral: bool = param(doc="free the platform's y translation (locked in the paper, NOTES 9)", default=False)
    yaw: bool = param(doc="free the platform's yaw rotation (locked in the paper, NOTES 9)", default=False)
    locked: tuple[str, ...] = param(doc="other coordinates held at 0 (reduced models), e.g. [x, roll]",
                                    default=(), choices=("x", "z", "roll", "pitch", "recoil", "bolt", "front_left_hub",
                                                         "front_right_hub", "rear_hub"))
    translation_of: Literal["centre_of_mass", "turret_axis_at_ground"] = param(
        doc="the point of body 1 whose displacement the coordinates x, y, z are: centre_of_mass, Table 2's body 1 "
            "(bodies.platform.cg_m, hubs included), as the paper's q1, q2 (Section 2.1: the frame O1 sits at body "
            "1's centre of mass); turret_axis_at_ground: the platform frame's origin (designopt before 2026-12-18). "
            "Both points are in the outputs (signals body1_cg_* and turret_ground_*)", default="centre_of_mass")


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    bodies: Bodies = section_field(doc="masses, inertias and centres of mass (Table 2)")
    geometry: Geometry = section_field(doc="wheel stations, trunnion, barrel axis")
    suspension: Suspension = section_field(doc="suspension units (eq. 21, Table 1)")
    tires: Tires = section_field(doc="tire Hertz coefficient (eq. 20, Table 1 k_b)")
    mount: Mount = section_field(doc="gun mount in the pitch mechanism", default=Mount())
    dofs: Dofs = section_field(doc="which coordinates are free", default=Dofs())
    gravity_m_s2: float = param(unit="m/s^2", doc="gravitational acceleration (eq. 22)", default=9.81, ge=1, le=30)

    def check(self) -> None:
        # the platform left once the hubs are carved out must be a rigid body: positive mass, and
        # principal moments that are positive and obey the triangle inequality (I1 + I2 >= I3)
        mass, _, inertia = sprung_platform(self)
        mass = float(ca.evalf(mass))
        moments = np.linalg.eigvalsh(np.array(ca.evalf(inertia)))
        hubs = ("the hub masses (suspension.*.hub_mass_kg) at the wheel stations (geometry.front_axle_x_m, "
                "rear_axle_x_m, track_m, wheel_radius_m)")
        if not mass > 0:
            raise ValueError("bodies.platform.mass_kg", f"more than {hubs} ({self.bodies.platform.mass_kg - mass:.4g} "
                                                        "kg): Table 2's platform includes its hubs")
        if not (moments[0] > 0 and moments[0] + moments[1] >= moments[2] * (1 - 1e-9)):
            raise ValueError("bodies.platform", f"an inertia (Jx, Jy, Jz) that still describes a rigid body once "
                                                f"{hubs} are carved out; left: principal moments "
                                                f"{', '.join(f'{m:.4g}' for m in moments)} kg m^2")


@dataclass(frozen=True)
class GroundCoefficients:
    """The ground's per-contact coefficients in the form the model uses (SI)."""

    k_z: float  # N/m^1.5, Hertz coefficient of the ground (series with the tire, eq. 19)
    c_z: float  # N s/m
    k_x: float  # N/m
    c_x: float  # N s/m
    k_y: float  # N/m
    c_y: float  # N s/m
    source: str


@dataclass(frozen=True, kw_only=True)
class GroundParams:
    """Ground under each wheel: coefficients given directly (Table 1) or from a soil (eqs. 12-15).

    From a soil (``soil`` preset and/or ``youngs_modulus_Pa``, ``poisson_ratio``,
    ``density_kg_m3``, which override the preset's values) and the tire's equivalent contact
    radius, eqs. 12-15 give k_z, c_z, k_x = k_y, c_x = c_y; the footing's linear k_z becomes the
    Hertz coefficient with the same secant stiffness at the mean static wheel load
    (``supports.hertz_from_linear``).
    """

    k_z_N_m1_5: Optional[float] = param(unit="N/m^1.5", doc="ground Hertz coefficient k_z (Table 1)", default=None, gt=0, le=1e10)
    c_z_N_s_m: Optional[float] = param(unit="N s/m", doc="ground vertical damping c_z", default=None, ge=0, le=1e6)
    k_x_N_m: Optional[float] = param(unit="N/m", doc="ground horizontal stiffness k_x per contact", default=None, ge=0, le=1e9)
    c_x_N_s_m: Optional[float] = param(unit="N s/m", doc="ground horizontal damping c_x per contact", default=None, ge=0, le=1e6)
    k_y_N_m: Optional[float] = param(unit="N/m", doc="lateral stiffness k_y (default k_x)", default=None, ge=0, le=1e9)
    c_y_N_s_m: Optional[float] = param(unit="N s/m", doc="lateral damping c_y (default c_x)", default=None, ge=0, le=1e6)
    soil: Optional[str] = param(doc="soil preset (supports.SOIL_PRESETS)", default=None, choices=tuple(sup.SOIL_PRESETS))
    youngs_modulus_Pa: Optional[float] = param(unit="Pa", doc="soil Young's modulus E", default=None, ge=1e4, le=1e11)
    poisson_ratio: Optional[float] = param(unit="-", doc="soil Poisson's ratio nu", default=None, ge=0, lt=0.5)
    density_kg_m3: Optional[float] = param(unit="kg/m^3", doc="soil density rho", default=None, ge=100, le=5000)
    contact_radius_m: Optional[float] = param(unit="m", doc="equivalent radius r0 of a tire's contact area", default=None, gt=0, le=1)
    contact_gate_width_m: float = param(unit="m", doc="deflection over which a contact's damping and shear fade in",
                                        default=1e-3, gt=0, le=0.01)
    max_static_sinkage_m: float = param(unit="m", doc="largest ground sinkage accepted at rest", default=0.05, gt=0, le=0.5)

    def _soil_given(self) -> bool:
        return any(v is not None for v in (self.soil, self.youngs_modulus_Pa, self.poisson_ratio, self.density_kg_m3,
                                           self.contact_radius_m))

    def check(self) -> None:
        direct = ("k_z_N_m1_5", "c_z_N_s_m", "k_x_N_m", "c_x_N_s_m")
        if self._soil_given():
            for name in direct + ("k_y_N_m", "c_y_N_s_m"):
                if getattr(self, name) is not None:
                    raise ValueError(name, "null when the ground comes from soil properties (one source)")
            if self.contact_radius_m is None:
                raise ValueError("contact_radius_m", "a number: the footing formulas (eqs. 12-15) need r0")
            if self.soil is None:
                for name in ("youngs_modulus_Pa", "poisson_ratio", "density_kg_m3"):
                    if getattr(self, name) is None:
                        raise ValueError(name, "a number, or a `soil` preset")
        else:
            for name in direct:
                if getattr(self, name) is None:
                    raise ValueError(name, "a number, or soil properties (soil / youngs_modulus_Pa ...)")

    def coefficients(self, reference_wheel_load_N: float) -> GroundCoefficients:
        """Resolve to per-contact coefficients; the wheel load is used by the soil route only."""
        if not self._soil_given():
            k_x, c_x = self.k_x_N_m, self.c_x_N_s_m
            return GroundCoefficients(
                k_z=self.k_z_N_m1_5, c_z=self.c_z_N_s_m, k_x=k_x, c_x=c_x,
                k_y=k_x if self.k_y_N_m is None else self.k_y_N_m,
                c_y=c_x if self.c_y_N_s_m is None else self.c_y_N_s_m, source="given")
        preset = sup.SOIL_PRESETS[self.soil] if self.soil is not None else None
        E = self.youngs_modulus_Pa if self.youngs_modulus_Pa is not None else preset.youngs_modulus
        nu = self.poisson_ratio if self.poisson_ratio is not None else preset.poisson_ratio
        rho = self.density_kg_m3 if self.density_kg_m3 is not None else preset.density
        f = sup.footing_coefficients(E, nu, rho, self.contact_radius_m)
        return GroundCoefficients(
            k_z=sup.hertz_from_linear(f.k_z, reference_wheel_load_N), c_z=f.c_z, k_x=f.k_x, c_x=f.c_x,
            k_y=f.k_x, c_y=f.c_x,
            source=f"soil {self.soil or 'custom'}: E={E:.4g} Pa, nu={nu}, rho={rho} kg/m^3, r0={self.contact_radius_m} m "
                   f"(eqs. 12-15; k_z {f.k_z:.4g} N/m linear -> Hertz at {reference_wheel_load_N:.4g} N)")


def coordinates(robot: RobotParams) -> list[str]:
    """Names of the free coordinates, in the order of q."""
    locked = set(robot.dofs.locked)
    if not robot.dofs.lateral:
        locked.add("y")
    if not robot.dofs.yaw:
        locked.add("yaw")
    if robot.mount.mode == "rigid":
        locked.add("recoil")
    if robot.suspension.front.hub_mass_kg is None:
        locked.update(("front_left_hub", "front_right_hub"))
    if robot.suspension.rear.hub_mass_kg is None:
        locked.add("rear_hub")
    return [name for name in ALL_COORDINATES if name not in locked]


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


def _steiner(r) -> ca.SX:
    """Inertia of a unit point mass at r about the origin: |r|^2 E - r r^T (kg m^2 per kg)."""
    return ca.dot(r, r) * ca.SX.eye(3) - r @ r.T


def carve_out_point_masses(mass, cg, inertia, points):
    """(mass, centre of mass, inertia about it) of a rigid body with point masses taken out.

    ``mass`` (kg), ``cg`` (3x1, m) and ``inertia`` (3x3 about cg, kg m^2) describe the body with
    the points included; ``points`` lists (m_i, r_i) in the same axes. Mass, first moment
    m c - sum m_i r_i and second moment about the origin (parallel-axis theorem, I_O = I_c +
    m (|c|^2 E - c c^T)) are each reduced by the points', so that the remainder plus the points
    is exactly the given body (eq. 2's T of the pair equals the body's for a common motion).
    """
    if not points:
        return mass, cg, inertia
    rest_mass = mass - sum(m for m, _ in points)
    first = mass * cg - sum((m * r for m, r in points), ca.SX.zeros(3))
    rest_cg = first / rest_mass
    about_origin = inertia + mass * _steiner(cg) - sum((m * _steiner(r) for m, r in points), ca.SX.zeros(3, 3))
    return rest_mass, rest_cg, about_origin - rest_mass * _steiner(rest_cg)


def hub_positions(geo: Geometry) -> dict:
    """Where each hub sits in platform axes at the unit's free length (s = 0)."""
    half, r_w = geo.track_m / 2, geo.wheel_radius_m
    return {"front_left": ca.vertcat(geo.front_axle_x_m, half, r_w),
            "front_right": ca.vertcat(geo.front_axle_x_m, -half, r_w),
            "rear": ca.vertcat(geo.rear_axle_x_m, 0, r_w)}


def sprung_platform(robot: RobotParams):
    """(mass, cg, inertia about cg) of body 1 without its hubs. Table 2's platform includes its
    wheels: the unsprung hub masses are carved out of its mass, first and second moments, so that
    platform plus hubs is Table 2's body 1 (issue 17)."""
    b, units = robot.bodies, {"front_left": robot.suspension.front, "front_right": robot.suspension.front,
                              "rear": robot.suspension.rear}
    at = hub_positions(robot.geometry)
    return carve_out_point_masses(
        b.platform.mass_kg, ca.vertcat(*b.platform.cg_m),
        ca.diag(ca.vertcat(b.platform.Jx_kg_m2, b.platform.Jy_kg_m2, b.platform.Jz_kg_m2)),
        [(units[u].hub_mass_kg, at[u]) for u in UNITS if units[u].hub_mass_kg is not None])


def _number_or_symbol(value):
    return value if isinstance(value, ca.SX) else float(value)


def build_robot(robot: RobotParams, ground: GroundParams, *, azimuth_rad: float, elevation_rad: float,
                sym=ca.SX) -> RobotModel:
    """The robot-weapon model at a constant azimuth and elevation (rad), as SX expressions."""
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


# =========================================================================== rest state


def _at_rest(expr, model: RobotModel) -> ca.SX:
    return ca.substitute(ca.SX(expr), model.qdot, ca.SX.zeros(model.n))


def static_equilibrium(model: RobotModel, *, Q_extra=None, fixed: Optional[dict] = None, q_guess=None,
                       tol: float = 1e-11, max_iter: int = 200) -> dict:
    """Rest state under gravity: solve ``dPi/dq = Q_supports + Q_extra`` at qdot = 0.

    ``Q_extra``: extra generalized forces of q (qdot is set to 0), e.g. the weapon's return
    spring on ``bolt``. ``fixed``: coordinates held at given values, their equations dropped;
    by default, when no ``Q_extra`` is given, ``bolt`` is held at 0 (the carrier in battery:
    the robot model has no force on it, its axial weight is taken by the weapon's spring and
    front stop, which are internal to the gun). Levenberg-Marquardt on the residual, from the
    tires just touching and a uniform first guess of the sinkage; converged when the residual
    is below ``tol`` times the weight.

    Returns a dict: ``q_rest`` (array, order of ``model.coordinates``), ``q`` (name -> value),
    ``wheel_loads``, ``wheel_deflections`` (tire + ground), ``tire_deflections``, ``sinkages``
    (ground part), ``suspension_compressions``, ``suspension_forces`` (dicts by name),
    ``residual_norm``, ``iterations``. Raises CannotStand (a ValueError) when the robot cannot stand: no
    equilibrium found (e.g. centre of mass outside the supports), a wheel without load, a
    suspension unit or the gun mount beyond its travel, or a sinkage above
    ``max_static_sinkage_m``.
    """
    names = model.coordinates
    n = model.n
    if fixed is None:
        fixed = {"bolt": 0.0} if ("bolt" in names and Q_extra is None) else {}
    for name in fixed:
        model.index(name)
    eom = model.eom(Q_extra)
    residual = _at_rest(eom.K + eom.damping - eom.Q, model)
    if ca.symvar(residual) and not set(s.name() for s in ca.symvar(residual)) <= set(names):
        extra = sorted(set(s.name() for s in ca.symvar(residual)) - set(names))
        raise ValueError(f"Q_extra depends on symbols other than q ({', '.join(extra)}); give it as a function of q only")
    free = [i for i, name in enumerate(names) if name not in fixed]
    f = ca.Function("static", [model.q], [residual, ca.jacobian(residual, model.q)])

    robot = model.robot
    weight = robot.bodies.total_mass() * robot.gravity_m_s2
    q = np.zeros(n) if q_guess is None else np.array(q_guess, dtype=float).ravel()
    for name, value in fixed.items():
        q[model.index(name)] = value
    if q_guess is None:
        # first guess: every wheel carries a quarter of the weight, pitch and roll 0
        load = weight / 4
        units = {"front_left_hub": robot.suspension.front, "front_right_hub": robot.suspension.front,
                 "rear_hub": robot.suspension.rear}
        travel = {name: share * load / unit.vertical_stiffness
                  for (name, unit), share in zip(units.items(), (1, 1, 2))}
        for name, value in travel.items():
            if name in names and name not in fixed:
                q[model.index(name)] = value
        if "z" in names:
            q[model.index("z")] = -((load / model.k_c) ** (2 / 3) + travel["front_left_hub"])

    def evaluate(x):
        r, J = f(x)
        return np.array(r).ravel()[free], np.array(J)[np.ix_(free, free)]

    r, J = evaluate(q)
    cost = float(r @ r)
    mu, iterations = 1e-6, 0
    for iterations in range(1, max_iter + 1):
        if np.sqrt(cost) < tol * weight:
            break
        A, grad = J.T @ J, J.T @ r
        scale = np.maximum(np.diag(A), 1e-12 * max(np.max(np.diag(A)), 1.0))
        step = np.linalg.solve(A + mu * np.diag(scale), -grad)
        trial = q.copy()
        trial[free] += step
        r_new, J_new = evaluate(trial)
        cost_new = float(r_new @ r_new)
        if np.isfinite(cost_new) and cost_new < cost:
            q, r, J, cost = trial, r_new, J_new, cost_new
            mu = max(mu / 10, 1e-15)
        else:
            mu *= 10
            if mu > 1e12:
                break
    residual_norm = float(np.sqrt(cost))
    if residual_norm >= max(tol * weight, 1e-9 * weight):
        worst = names[free[int(np.argmax(np.abs(r)))]]
        raise CannotStand(
            f"the robot cannot stand: no static equilibrium found (residual {residual_norm:.3g} N or N m, worst in "
            f"'{worst}', after {iterations} iterations); check that the centre of mass lies inside the wheel base "
            f"and that the ground and suspension can carry the weight")

    rest = _rest_report(model, q)
    rest.update(residual_norm=residual_norm, iterations=iterations)
    _check_rest(model, rest)
    return rest


def _rest_report(model: RobotModel, q) -> dict:
    zeros = np.zeros(model.n)
    values = ca.Function("rest", [model.q, model.qdot],
                         [model.wheel_load, model.wheel_deflection, model.suspension_compression,
                          model.suspension_force])(q, zeros)
    loads, deflections, compressions, forces = (np.array(v).ravel() for v in values)
    k_b, k_z = model.robot.tires.k_b, model.ground.k_z
    tire = {w: float((max(loads[i], 0) / k_b) ** (2 / 3)) for i, w in enumerate(WHEELS)}
    ground = {w: float((max(loads[i], 0) / k_z) ** (2 / 3)) for i, w in enumerate(WHEELS)}
    return {
        "coordinates": model.coordinates,
        "q_rest": np.array(q, dtype=float),
        "q": {name: float(q[i]) for i, name in enumerate(model.coordinates)},
        "wheel_loads": {w: float(loads[i]) for i, w in enumerate(WHEELS)},
        "wheel_deflections": {w: float(deflections[i]) for i, w in enumerate(WHEELS)},
        "tire_deflections": tire,
        "sinkages": ground,
        "suspension_compressions": {u: float(compressions[i]) for i, u in enumerate(UNITS)},
        "suspension_forces": {u: float(forces[i]) for i, u in enumerate(UNITS)},
    }


def _check_rest(model: RobotModel, rest: dict) -> None:
    robot = model.robot
    mean_load = robot.bodies.total_mass() * robot.gravity_m_s2 / 4
    for w, load in rest["wheel_loads"].items():
        if load < 1e-3 * mean_load:
            raise CannotStand(f"the robot cannot stand on all wheels: wheel '{w}' carries no load at rest ({load:.3g} N; "
                             f"a quarter of the weight is {mean_load:.3g} N)")
    units = {"front_left": robot.suspension.front, "front_right": robot.suspension.front, "rear": robot.suspension.rear}
    for u, dl in rest["suspension_compressions"].items():
        if dl > units[u].travel_m:
            raise CannotStand(f"suspension unit '{u}' is compressed {dl:.4g} m at rest, beyond its travel "
                             f"{units[u].travel_m:.4g} m (spring too soft for the load)")
    limit = model.ground_params.max_static_sinkage_m
    for w, s in rest["sinkages"].items():
        if s > limit:
            raise CannotStand(f"wheel '{w}' sinks {s:.4g} m into the ground at rest, above the limit "
                             f"max_static_sinkage_m = {limit:.4g} m (ground too soft)")
    if "recoil" in rest["q"] and robot.mount.mode == "elastic":
        r = rest["q"]["recoil"]
        if abs(r) > robot.mount.travel_m:
            raise CannotStand(f"the gun mount deflects {r:.4g} m at rest, beyond its travel {robot.mount.travel_m:.4g} m")


# =========================================================================== linear modes


@dataclass(frozen=True)
class DampedMode:
    """One eigenvalue of the damped state matrix (an oscillatory pair counted once).

    label: the undamped mode it resembles most (mass-weighted MAC); natural_frequency_hz:
    |lambda| / 2 pi; damping_ratio: -Re(lambda) / |lambda| for a pair, 1 for a real (overdamped,
    non-oscillating) eigenvalue, -1 for an unstable one; damped_frequency_hz: Im(lambda) / 2 pi.
    """

    label: str
    eigenvalue: complex
    natural_frequency_hz: float
    damping_ratio: float
    damped_frequency_hz: float


@dataclass(frozen=True)
class LinearModes:
    """Small oscillations about a rest state, ``M x'' + C x' + K x = 0``.

    frequencies_hz: undamped natural frequencies sqrt(eig(K, M)) / 2 pi, ascending (0 for a
    coordinate without stiffness, e.g. a free carrier); shapes: mass-normalised mode shapes
    (columns, order of ``coordinates``); labels: the coordinate holding the largest share of
    each mode's kinetic energy; damping_ratios: classical modal damping ratios
    ``phi_i^T C phi_i / (2 omega_i)`` (> 1: that mode alone would be overdamped; NaN at zero
    frequency). damped: the damped eigenproblem's eigenvalues, the exact picture when the
    damping couples modes (as the ground dashpots do to pitch and x). M, K, C are kept.
    """

    coordinates: tuple[str, ...]
    frequencies_hz: np.ndarray
    shapes: np.ndarray
    labels: tuple[str, ...]
    damping_ratios: np.ndarray
    damped: tuple[DampedMode, ...]
    eigenvalues: np.ndarray
    M: np.ndarray
    K: np.ndarray
    C: np.ndarray

    def mode(self, label: str) -> int:
        """Index of the lowest mode labelled ``label`` (e.g. 'z' for bounce, 'pitch')."""
        for i, name in enumerate(self.labels):
            if name == label:
                return i
        raise KeyError(f"no mode dominated by {label!r}; labels: {', '.join(self.labels)}")


def linear_modes(model: RobotModel, q_rest, *, Q_extra=None, T_extra=0) -> LinearModes:
    """Natural frequencies (Hz), mode shapes and modal damping ratios at a rest state.

    ``M`` is the mass matrix; ``K = d(bias - Q)/dq`` and ``C = d(bias - Q)/dqdot`` at rest,
    with ``bias`` of eq. (11) and Q the support forces plus ``Q_extra`` (its stiffness counts,
    e.g. a return spring on ``bolt``); ``T_extra`` kinetic energy beyond the bodies' (the driven
    parts'). ``q_rest`` is an array or the dict of :func:`static_equilibrium`.
    """
    if isinstance(q_rest, dict):
        q_rest = q_rest["q_rest"]
    q0 = np.asarray(q_rest, dtype=float).ravel()
    eom = model.eom(Q_extra, T_extra=T_extra)
    force = eom.bias - eom.Q
    f = ca.Function("lin", [model.q, model.qdot], [eom.M, ca.jacobian(force, model.q), ca.jacobian(force, model.qdot)])
    M, K, C = (np.array(v) for v in f(q0, np.zeros(model.n)))
    K = 0.5 * (K + K.T)
    n = model.n
    # generalized symmetric eigenproblem K phi = w^2 M phi through the Cholesky factor of M (numpy
    # only); shapes come out mass-normalised, phi^T M phi = I
    L = np.linalg.cholesky(0.5 * (M + M.T))
    L_inv = np.linalg.inv(L)
    w2, y = np.linalg.eigh(L_inv @ K @ L_inv.T)
    shapes = L_inv.T @ y
    w2 = np.clip(w2, 0, None)
    omega = np.sqrt(w2)
    energy = shapes * (M @ shapes)  # column i: each coordinate's share of mode i's kinetic energy
    labels = tuple(model.coordinates[int(np.argmax(energy[:, i]))] for i in range(n))

    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, vec = np.linalg.eig(A)
    disp = vec[:n, :]
    # mass-weighted MAC (the coordinates mix m and rad): mac[i, j] = |phi_i^T M psi_j|^2 / psi_j^H M psi_j
    # for the mass-normalised phi_i; they are M-orthonormal, so each column sums to 1
    norms = np.real(np.einsum("ij,ik,kj->j", disp.conj(), M, disp))
    mac = np.abs(shapes.T @ M @ disp) ** 2 / np.maximum(norms, 1e-300)
    eigen_labels = tuple(labels[int(np.argmax(mac[:, j]))] for j in range(2 * n))

    modal = np.einsum("ji,jk,ki->i", shapes, C, shapes)  # phi_i^T C phi_i of mass-normalised shapes
    scale = max(omega.max(), 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.where(omega > 1e-6 * scale, modal / (2 * omega), np.nan)

    damped = []
    for j in np.argsort(np.abs(lam)):
        if lam[j].imag < -1e-9 * abs(lam[j]):
            continue  # the conjugate of a listed pair
        magnitude = abs(lam[j])
        oscillatory = lam[j].imag > 1e-9 * magnitude
        if magnitude == 0:
            ratio = float("nan")
        elif oscillatory:
            ratio = -lam[j].real / magnitude
        else:
            ratio = float(np.sign(-lam[j].real))  # 1: decays without oscillating; -1: grows
        damped.append(DampedMode(label=eigen_labels[j], eigenvalue=complex(lam[j]),
                                 natural_frequency_hz=magnitude / (2 * np.pi), damping_ratio=ratio,
                                 damped_frequency_hz=lam[j].imag / (2 * np.pi) if oscillatory else 0.0))
    return LinearModes(coordinates=model.coordinates, frequencies_hz=omega / (2 * np.pi), shapes=shapes, labels=labels,
                       damping_ratios=zeta, damped=tuple(damped), eigenvalues=lam, M=M, K=K, C=C)


#: the robot's elastic and dissipative elements in ``linear_modes`` (every one active at rest)
LINEARIZED = ("suspension springs and dampers", "tire Hertz springs in series with the ground (k_z)",
              "ground dashpot c_z and shear k_x, c_x (k_y, c_y with y or yaw free)", "droop stops (open at rest)",
              "geometric (preload) stiffness of gravity and the static loads", "gun mount spring and damper (elastic)")


def describe_rest(rest: dict, modes: Optional[LinearModes] = None) -> str:
    """A short text of the rest state and the modes, for a user to check a parameter set at once."""
    lines = ["rest state:"]
    lines.append("  q: " + ", ".join(f"{k} = {v:.6g}" for k, v in rest["q"].items()))
    for w in WHEELS:
        lines.append(f"  {w:12s} load {rest['wheel_loads'][w]:8.2f} N, deflection {1e3 * rest['wheel_deflections'][w]:7.3f} mm "
                     f"(tire {1e3 * rest['tire_deflections'][w]:6.3f}, ground sinkage {1e3 * rest['sinkages'][w]:6.3f})")
    for u in UNITS:
        lines.append(f"  unit {u:11s} compression {1e3 * rest['suspension_compressions'][u]:7.4f} mm, "
                     f"force {rest['suspension_forces'][u]:8.2f} N")
    if modes is not None:
        lines.append("undamped modes (modal damping ratio phi^T C phi / 2 omega):")
        for i, f in enumerate(modes.frequencies_hz):
            lines.append(f"  {modes.labels[i]:16s} f_n = {f:8.3f} Hz, zeta = {modes.damping_ratios[i]:.3g}")
        lines.append("damped eigenvalues (|lambda| / 2 pi, -Re / |lambda|; real ones do not oscillate):")
        for d in modes.damped:
            kind = f"f_d = {d.damped_frequency_hz:7.3f} Hz" if d.damped_frequency_hz else "real"
            lines.append(f"  like {d.label:16s} {d.natural_frequency_hz:8.3f} Hz, zeta = {d.damping_ratio:.3g}, {kind}")
    return "\n".join(lines)
