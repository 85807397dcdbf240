"""Force laws of the robot's supports: tire-ground contact, soil footing, suspension (eqs. 12-21).

Pure functions of CasADi expressions (or numbers) and parameters, SI units throughout. Each
states the paper equation it implements and, where the text is damaged or ambiguous, the
NOTES item (``shared/paper/NOTES.md``) whose reading it follows.

Sign conventions: a *deflection* ``delta`` is positive in compression (tire and ground pressed
together); a normal force is positive when it pushes the robot up, and is never negative.

Contents

* Tire-ground series Hertz law (eqs. 17-19, NOTES 3) with a unilateral, non-tensile damper.
* Ground horizontal spring-damper at a contact, faded out by the same contact gate.
* Soil footing coefficients (eqs. 12-15, NOTES 4) and the conversion of the footing's linear
  vertical stiffness to the Hertz coefficient the series law needs.
* Tire (rubber band) Hertz coefficient (eq. 20).
* Soil presets with their sources.
* Suspension unit (eq. 21, NOTES 2) and the massless wheel hub that puts it in series with the
  tire-ground element (:func:`series_split`).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = [
    "series_hertz_coefficient",
    "hertz_potential",
    "hertz_force",
    "contact_gate",
    "normal_damping_force",
    "normal_force",
    "horizontal_ground_potential",
    "horizontal_ground_damping_force",
    "shear_modulus",
    "FootingCoefficients",
    "footing_coefficients",
    "hertz_from_linear",
    "tire_hertz_coefficient",
    "Soil",
    "SOIL_PRESETS",
    "suspension_compression",
    "suspension_vertical_stiffness",
    "suspension_potential",
    "suspension_dissipation",
    "suspension_force",
    "series_split",
    "deflection_shares",
]


# --------------------------------------------------------------------------- tire-ground contact


def series_hertz_coefficient(k_tire, k_ground):
    """Eq. (19) as corrected in NOTES item 3: ``k_c = k_b k_z / (k_b^(2/3) + k_z^(2/3))^(3/2)``.

    Two Hertz elements F = k d^(3/2) in series share the force and add their deflections
    (eq. 17), ``d = (F/k_b)^(2/3) + (F/k_z)^(2/3)``, which is again a 3/2-power law with this
    coefficient (N/m^1.5).
    """
    return k_tire * k_ground / (k_tire ** (2.0 / 3.0) + k_ground ** (2.0 / 3.0)) ** 1.5


def deflection_shares(force, k_tire, k_ground):
    """Tire and ground parts of the series deflection under ``force`` (eq. 17): (delta_t, delta_g), m."""
    f = ca.fmax(force, 0)
    return (f / k_tire) ** (2.0 / 3.0), (f / k_ground) ** (2.0 / 3.0)


def positive_power(x, exponent):
    """``max(x, 0)^exponent``, with derivatives of every order finite where x <= 0.

    ``fmax(x, 0) ** e`` has NaN derivatives of order > e there (inf from 0^(e - k) times the zero
    slope of fmax): a stiffness matrix's own derivative, e.g. for natural-frequency sensitivities,
    would be NaN at every unloaded stop. ``if_else`` selects the branch instead of multiplying.
    """
    return ca.if_else(x > 0, ca.fmax(x, 0) ** exponent, 0)


def hertz_potential(k_c, delta):
    """Elastic energy of the series Hertz element, ``2/5 k_c max(delta, 0)^(5/2)`` (J).

    Its derivative is the force of eq. (18), so the elastic part of the contact is conservative;
    it is C2 at first touch (value, slope and curvature all vanish at delta = 0).
    """
    return 0.4 * k_c * positive_power(delta, 2.5)


def hertz_force(k_c, delta):
    """Eq. (18): ``F = k_c max(delta, 0)^(3/2)`` (N), zero when the wheel is off the ground."""
    return k_c * positive_power(delta, 1.5)


def contact_gate(delta, width):
    """Smooth contact indicator ``tanh((max(delta, 0)/width)^2)``: 0 off the ground, 1 in contact.

    C1 at first touch (zero value and slope at delta = 0) and within 1e-7 of 1 once
    delta > 3 width, so at the static sinkage (mm) it is 1 for all practical purposes and only
    the last ``width`` before lift-off fades the dissipative and tangential forces out.
    """
    x = ca.fmax(delta, 0) / width
    return ca.tanh(x * x)


def normal_damping_force(k_c, c_z, delta, delta_rate, width):
    """Ground damping part of the normal force (N): ``c_z delta_rate`` gated and clipped.

    ``c_z`` acts on the rate of the combined tire-ground deflection (the brief's reading of
    Table 1: the ground dashpot of eqs. 13/15, with the tire's own hysteresis lumped into it).
    The term is multiplied by :func:`contact_gate` so it vanishes smoothly as delta -> 0 (no
    jump in force at touch-down), and it is clipped below at ``-k_c delta^1.5`` so the *total*
    normal force never becomes tensile while the wheel rebounds. Its power is
    ``F_d delta_rate >= 0`` in every case (it only dissipates); it is continuous, with a kink
    where the clip engages.
    """
    damping = c_z * contact_gate(delta, width) * delta_rate
    return ca.fmax(damping, -hertz_force(k_c, delta))


def normal_force(k_c, c_z, delta, delta_rate, width):
    """Wheel normal force (N), ``k_c max(delta,0)^1.5 + gated c_z delta_rate``, always >= 0."""
    return hertz_force(k_c, delta) + normal_damping_force(k_c, c_z, delta, delta_rate, width)


def horizontal_ground_potential(k, displacement, gate):
    """Energy of the ground's horizontal spring at a contact, ``1/2 gate k u^2`` (J).

    ``displacement`` u is the contact point's horizontal displacement from its anchor (the
    rest position of the contact on the ground); ``gate`` is :func:`contact_gate` of the
    contact's deflection, so a lifted wheel transmits no horizontal force. Writing the gate
    into the potential keeps the element conservative: while the gate changes (only within
    ``width`` of lift-off) the stored shear energy is handed back as a small normal force
    ``-1/2 k u^2 dgate/ddelta`` that pushes the wheel out of the ground, never pulls it in.
    """
    return 0.5 * gate * k * displacement ** 2


def horizontal_ground_damping_force(c, velocity, gate):
    """Ground horizontal dashpot at a contact, ``-gate c v`` (N), opposing the contact's velocity."""
    return -gate * c * velocity


# --------------------------------------------------------------------------- soil and tire coefficients


def shear_modulus(youngs_modulus, poisson_ratio):
    """``G = E / (2 (1 + nu))`` (Pa): the footing formulas need G, the paper writes E_0 (NOTES 4)."""
    return youngs_modulus / (2.0 * (1.0 + poisson_ratio))


@dataclass(frozen=True)
class FootingCoefficients:
    """Lysmer's analog coefficients of a rigid circular footing of radius r0 (eqs. 12-15).

    k_z, k_x in N/m (linear springs), c_z, c_x in N s/m. The horizontal values hold for
    both horizontal directions (eq. 14-15: k_x = k_y, c_x = c_y).
    """

    k_z: float
    c_z: float
    k_x: float
    c_x: float


def footing_coefficients(youngs_modulus, poisson_ratio, density, contact_radius) -> FootingCoefficients:
    """Eqs. (12)-(15) in the classical form of NOTES item 4 (Lysmer; Richart, Hall and Woods).

    ``k_z = 4 G r0 / (1 - nu)``                       (12)
    ``c_z = 3.4 r0^2 sqrt(rho G) / (1 - nu)``          (13)
    ``k_x = 32 (1 - nu) G r0 / (7 - 8 nu)``            (14)
    ``c_x = 18.4 (1 - nu) r0^2 sqrt(rho G) / (7 - 8 nu)``   (15; 0.576 x 32 = 18.4)

    with G from E and nu (:func:`shear_modulus`) and r0 the radius of the circle with the
    tire's contact area. The paper prints E_0 for G, the tire width b for r0, and eq. (15)
    lost the r0^2 factor.
    """
    nu = poisson_ratio
    G = shear_modulus(youngs_modulus, nu)
    r0 = contact_radius
    impedance = (density * G) ** 0.5  # ** rather than math.sqrt: the inputs may be CasADi symbols
    return FootingCoefficients(
        k_z=4.0 * G * r0 / (1.0 - nu),
        c_z=3.4 * r0 ** 2 * impedance / (1.0 - nu),
        k_x=32.0 * (1.0 - nu) * G * r0 / (7.0 - 8.0 * nu),
        c_x=18.4 * (1.0 - nu) * r0 ** 2 * impedance / (7.0 - 8.0 * nu),
    )


def hertz_from_linear(k_linear, reference_load):
    """Hertz coefficient (N/m^1.5) with the same *secant* stiffness as a linear spring at a load.

    The footing formula (12) gives a linear k_z (N/m) while the series law (17)-(19) needs a
    3/2-power coefficient. The rule used here: the Hertz element sinks as far as the linear
    footing under the static wheel load F_ref, delta_ref = F_ref / k_lin, hence
    ``k_hertz = F_ref / delta_ref^1.5 = k_lin^1.5 / sqrt(F_ref)``. The static sinkage is
    therefore the footing's own; the tangent stiffness at rest is 1.5 k_lin (the Hertz law
    stiffens with load).
    """
    return k_linear ** 1.5 / reference_load ** 0.5


def tire_hertz_coefficient(rubber_modulus, band_width, wheel_radius, band_height):
    """Eq. (20): ``k_b = sqrt(32) E b sqrt(r_l) / (3 h)`` (N/m^1.5) of a rubber band on a rim.

    E rubber Young's modulus (Pa), b band width (m), r_l wheel radius at the band (m), h band
    height (thickness, m).
    """
    return 32.0 ** 0.5 * rubber_modulus * band_width * wheel_radius ** 0.5 / (3.0 * band_height)


@dataclass(frozen=True)
class Soil:
    """Elastic constants of a soil: E (Pa), nu (-), rho (kg/m^3), and where they come from."""

    youngs_modulus: float
    poisson_ratio: float
    density: float
    source: str


# Sources (one value per range, near its middle; soils vary by a factor 2 or more):
#   [USACE] Typical elastic moduli by soil type and density, USACE EM 1110-1-1904 "Settlement
#           Analysis", as tabulated at geotechnicalinfo.com/youngs_modulus.html (in tsf;
#           1 tsf = 95.76 kPa). Das, Principles of Foundation Engineering, gives similar ranges
#           (loose sand 10.35-27.6 MPa, dense sand 34.5-69 MPa, soft clay 1.4-3.5 MPa).
#   [Bowles] Typical Poisson's ratios, Bowles, Foundation Analysis and Design (1996):
#           saturated clay 0.4-0.5, unsaturated clay 0.3-0.45, dense sand 0.2-0.4,
#           coarse sand 0.15, fine sand 0.25.
#   [ce-ref] Moist unit weights by density class, ce-ref.com "Engineering properties of soil":
#           loose 100-120 pcf, dense 130-140 pcf, soft clay ~100 pcf, stiff clay ~120 pcf
#           (1 pcf = 16.02 kg/m^3).
SOIL_PRESETS: dict[str, Soil] = {
    "loose_sand": Soil(
        youngs_modulus=15e6,   # [USACE] loose sand 100-250 tsf = 9.6-24 MPa
        poisson_ratio=0.30,    # [Bowles] sand 0.2-0.4
        density=1750.0,        # [ce-ref] loose, moist 100-120 pcf = 1600-1920 kg/m^3
        source="E: USACE EM 1110-1-1904 (loose sand); nu: Bowles (1996); rho: ce-ref.com (loose, moist)",
    ),
    "dense_sand": Soil(
        youngs_modulus=50e6,   # [USACE] dense sand 250-1000 tsf = 24-96 MPa; Das 34.5-69 MPa
        poisson_ratio=0.30,    # [Bowles] dense sand 0.2-0.4
        density=2100.0,        # [ce-ref] dense, moist 130-140 pcf = 2080-2240 kg/m^3
        source="E: USACE EM 1110-1-1904 / Das (dense sand); nu: Bowles (1996); rho: ce-ref.com (dense, moist)",
    ),
    "soft_clay": Soil(
        youngs_modulus=5e6,    # [USACE] soft clay 50-200 tsf = 4.8-19 MPa (Das: 1.4-3.5 MPa)
        poisson_ratio=0.45,    # [Bowles] saturated clay 0.4-0.5
        density=1600.0,        # [ce-ref] soft clay ~100 pcf
        source="E: USACE EM 1110-1-1904 (soft clay); nu: Bowles (1996, saturated); rho: ce-ref.com (soft)",
    ),
    "stiff_clay": Soil(
        youngs_modulus=70e6,   # [USACE] stiff clay 500-1000 tsf = 48-96 MPa
        poisson_ratio=0.35,    # [Bowles] unsaturated clay 0.3-0.45
        density=1920.0,        # [ce-ref] stiff clay ~120 pcf
        source="E: USACE EM 1110-1-1904 (stiff clay); nu: Bowles (1996, unsaturated); rho: ce-ref.com (stiff)",
    ),
    "gravel": Soil(
        youngs_modulus=140e6,  # [USACE] dense sand and gravel 1000-2000 tsf = 96-192 MPa
        poisson_ratio=0.25,    # [Bowles] coarse 0.15, sand 0.2-0.4
        density=2150.0,        # [ce-ref] dense granular, moist 130-140 pcf
        source="E: USACE EM 1110-1-1904 (dense sand and gravel); nu: Bowles (1996); rho: ce-ref.com (dense)",
    ),
}


# --------------------------------------------------------------------------- suspension unit


def suspension_compression(hub_travel, inclination):
    """Compression of an inclined unit from its free length, ``dl = hub_travel cos(phi)`` (m).

    The hub moves vertically relative to the platform (it is guided); a unit inclined at
    ``phi`` from the vertical (eq. 21's phi_1, phi_2) shortens by the projection of that travel
    on its axis (motion ratio cos phi, small-angle linkage). ``hub_travel`` is measured from the
    hub position at which the unit is at its free length, so the static compression dl_0 of
    eq. (21) is an output of the equilibrium, not an input.
    """
    return hub_travel * ca.cos(inclination)   # ca.cos: a float stays a float, a symbol a symbol


def suspension_vertical_stiffness(k, inclination):
    """Vertical rate of the unit at the hub, ``k cos^2(phi)`` (N/m): eq. (21)'s k (dl) cos(phi)."""
    return k * ca.cos(inclination) ** 2


def suspension_potential(k, compression):
    """Eq. (4) for the unit: ``1/2 k dl^2``, dl from the free length (J)."""
    return 0.5 * k * compression ** 2


def suspension_dissipation(c, compression_rate):
    """Eq. (6) as corrected in NOTES item 2: ``1/2 c (d/dt dl)^2`` (W / 2)."""
    return 0.5 * c * compression_rate ** 2


def suspension_force(k, c, compression, compression_rate):
    """Force of the unit along its axis, positive pushing platform and hub apart (N).

    The vertical component on the platform is this times cos(phi), as in eq. (21).
    """
    return k * compression + c * compression_rate


# --------------------------------------------------------------------------- massless hub in series


def series_split(approach, k_c, k_vertical, iterations: int = 8):
    """Split a corner's vertical approach between the tire-ground contact and the suspension.

    A corner is: platform -- suspension unit (vertical rate ``k_vertical``) -- massless hub --
    tire-ground Hertz element (``k_c``) -- ground. ``approach`` d is how far the corner's
    undeformed, fully extended wheel would reach below the ground surface (m); the massless hub
    sits where the two springs balance, ``k_v s = k_c delta^1.5`` with ``delta + s = max(d, 0)``.
    Returns ``(delta, s)``: contact deflection and suspension (vertical) travel, both >= 0.

    Solved in closed iteration inside the expression: with u = sqrt(delta) and
    a = k_c / k_v the balance is the cubic ``a u^3 + u^2 = d``, convex and increasing in u.
    Newton's method from ``min(sqrt(d), (d/a)^(1/3))``, an upper bound of the root, converges
    monotonically (the start is at most 1.26x the root); 8 steps reach machine precision.
    Because the energies are written with this delta and s, the corner is exactly
    conservative for any number of steps, and the AD derivative at convergence equals the
    implicit-function one. When d <= 0 (wheel in the air) both are 0; the expression is
    evaluated at a dummy d there so that no derivative is NaN.
    """
    a = k_c / k_vertical
    in_contact = approach > 0
    d = ca.if_else(in_contact, approach, 1.0)
    u = ca.fmin(ca.sqrt(d), (d / a) ** (1.0 / 3.0))
    for _ in range(iterations):
        u = u - (a * u ** 3 + u ** 2 - d) / (3 * a * u ** 2 + 2 * u)
    delta = ca.if_else(in_contact, u ** 2, 0)
    travel = ca.if_else(in_contact, a * u ** 3, 0)
    return delta, travel
