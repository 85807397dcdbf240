"""The robot's and the ground's parameter sets (config sections robot: and ground:, every value
with its unit, range and source) and the coordinates they free; the model is designopt.model.robot."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

import casadi as ca
import numpy as np

from designopt.model import supports as sup
from designopt.schema import param, section_field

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
# g or N/mm for m, kg or N/m is refused with the unit slip named (designopt.schema.binding._unit_slip).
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
