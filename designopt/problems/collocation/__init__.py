"""Design optimization by direct collocation of the robot, the weapon's internal motion prescribed.

The model reduction
-------------------
The suspension and mount design barely changes the weapon's motion relative to the gun (the
carrier is driven by the gas piston and stopped by its own buffer and front stop), so it is taken
from the full coupled simulation (designopt.model.coupled) at a reference design: the carrier
travel ``bolt(t)`` and rate ``bolt_dot(t)``, the gas force ``F_barrel(t)`` on the breech, and the
event times (ignitions, burnout, projectile exits, battery). The robot keeps its Lagrange
equations (eq. 1) for every coordinate but ``bolt``, which becomes a prescribed (rheonomic)
coordinate. Partitioned into the free rows r and the bolt row b, eq. (11) reads
``M_rr qddot_r = Q_r - bias_r - M_rb bolt_ddot(t)``. F_carrier is an internal pair on the
carrier and the gun body: it does no work on the free coordinates (checked numerically when the
model is built), so the ballistics, the gas system and the carrier's stiff impacts leave the NLP.

The free rows are collocated in momentum form, the same equations written with the generalized
momenta ``p_r = dT/dqdot_r = M_r: qdot`` as states::

    dq_r/dt = v_r,    M_rr v_r = p_r - M_rb bolt_dot(t),
    dp_r/dt = dT/dq_r - dPi/dq_r - dD/dqdot_r + Q_r(F_barrel(t)).

Why not the acceleration form: at battery the steel front stop reverses the carrier's 5 m/s
within about 0.1 ms (accelerations around 1e5 m/s^2). ``M_rb bolt_ddot`` is then a near-impulse,
and a quadrature of it on 80-us collocation points is wrong by O(1) of the impulse. In momentum
form only ``bolt_dot`` is prescribed. The impulse the impact passes to the robot is then exact
(the jump of bolt_dot), ``p_r`` stays smooth (an internal force cannot change it), and only the
velocity ``v_r`` jumps, through the algebraic relation.

What is left is smooth apart from the tire contacts, which the wheel-load constraint keeps
loaded, and the power-law stops: each hub's droop stop and the gun's mount stops, stiff
contacts (1e8 to 1e9 N/m^1.5) that would make the NLP as stiff as the carrier's impacts. The
hub travels and the recoil are NLP variables at every point, so simple bounds keep every iterate
where these stops are disengaged (IPOPT never leaves its bounds): hub travel >= 0, |recoil| <=
mount.travel_m (or design.constraints.mount_travel_max_m, if smaller). A design whose optimum needs a stop contact is outside this transcription.
There the stop terms vanish identically, but their second derivatives are 0 * inf = NaN, so NaN
is read as 0 in the Hessian.

The driven parts' energy is the coupled model's (designopt.model.coupled.driven_parts_energy):
with ``driven_parts_momentum: inertial`` their momentum m_i K_i V enters ``M_rb`` while each part
is engaged, so ``v_r`` also changes where the carrier crosses an engagement window's edge.

The transcription
-----------------
Radau collocation of ``design.collocation.degree`` points. Element boundaries sit at every event
of the reference. Elements are ``shot_element_s`` long from each ignition until the gas force has
fallen to 1e-3 of its value at the muzzle (Bravin's law, ln(1e3) / b after exit), inside the
carrier's impacts (the buffer contact; battery to the end of the lock time) and, with inertial
driven parts, while the carrier is within 3 smoothing widths of a sliding part's engagement edge
(on the single-shot test case this took the reduced model's largest metric error from 8e-4 to
1.7e-4). They are ``element_s`` long elsewhere. The prescribed signals at the collocation times come from
integrating each reference segment again from its start state with CVODES at tight tolerances
(rtol 1e-10, the phase's step bound), not from interpolating samples.

Variables, all scaled by their reference magnitudes: the design s = theta / scale, the rest
state (the static equations in the design parameters are constraints), at every collocation
point ``q_r, v_r, p_r`` and ``dp_r/dt``, and the epigraph variables of the objective terms.
Objective: the sum over terms with weight w > 0 of w * value / norm[term]:

* ``pitch``, ``x``, ``recoil_travel``, ``suspension_travel``: peak |. - rest| over the run (the
  suspension over every unit), an epigraph tau with -tau <= (value - rest) / norm <= tau at every
  collocation point;
* ``pitch_rms``, ``x_rms``: sqrt(1/T integral (dof - rest)^2 dt) by the Radau quadrature,
  written as rho^2 >= the integral (a sparse Hessian, not the dense one of a square root);
* ``muzzle``: max over rounds of the pointing error theta at each projectile exit (the angle
  between the bore lines at exit and at rest, designopt.model.dispersion), as
  hav(theta) <= sin^2(mu norm / 2) per round (``pointing_error_row``).

Constraints: every wheel load >= design.wheel_load_margin_N at every point, and the optional
limits of design.constraints (recoil and suspension travel from rest at every point, static
sinkage). Bounds on natural frequencies are not available here (they are properties of the
rest state's linearization, which this transcription does not form).

Derivatives are exact. IPOPT gets the Jacobian and the Hessian of the Lagrangian, assembled from
the dense derivatives of one small SX function per kind of block: a collocation point, the rest
state, a projectile exit, one quadrature term. Each block sees only its own few variables, so no
graph colouring over the whole NLP is needed (shared/reference/casadi.md item 12). What every
point shares (design, rest state, epigraph variables) has a copy per element, and each RMS
integral is a running sum. The KKT matrix is then banded with no dense row or column, and SPRAL
factorizes it (MUMPS does not cope, see _LINEAR_SOLVER).

Each pass starts from its reference, an exact and feasible solution of its reduced model. A
small initial barrier parameter (1e-6) keeps IPOPT from pushing the epigraph variables away
from the thousands of rows near their peak, and the design with them, before the objective
counts.

Outer passes: solve, simulate the full coupled model at the optimum, rebuild the forcing and the
mesh from it, and solve again from the new reference. Stop after refresh_max passes, or once no
design variable moves more than refresh_tol relative to its scale (a fixed point, whether or not
the full model's merit of that small a step improved: at that scale it changes by the
integration's noise, about rtol; the current design is kept). A pass moves each variable at
most a trust radius: a positive one by a factor 1 + r, another by r times its scale, with
r = 0.25 to begin with. A step is kept only if the full model's merit (its objective plus 10
times its largest relative constraint violation) did not get worse. Otherwise the pass is undone
and r quartered. r doubles when a kept step reached the radius and the reduced objective
predicted the full one's change to 25 %, and halves when it missed by more than 50 %. The reduced model holds only near its reference: for the mount spring, 1.2x moves the
carrier by 0.8 mm, and the reduced model then sees 65-80 % of the change in pitch and x. Beyond
+-15 % its landscape is not the full one's, and without the trust region the first pass jumped
to another local optimum.

The fixed point is a design at which the reduced model equals the full one. It is the full
problem's optimum when the optimum is set by values (active constraints, equal peaks), or when
d(forcing)/d(design) is negligible. The transcription never sees that derivative: doubling the
suspension dampers moves the carrier by 1.5 um, the mount spring (1.2x) by 0.8 mm. At a smooth
interior optimum in mount parameters, the fixed point is off the true optimum by that
derivative's share of the gradient.
"""
from designopt.problems.collocation.nlp import BlockDerivatives, BlockNLP
from designopt.problems.collocation.passes import CollocationResult, solve_collocation
from designopt.problems.collocation.reduced import ReducedRobot
from designopt.problems.collocation.reference import Reference, design_config, mesh, radau, reference, reintegrate
from designopt.problems.collocation.transcription import (PEAK_TERMS, RMS_TERMS, Scales, Transcription, full_metrics,
                                                          point_functions, point_metrics)

__all__ = ["solve_collocation", "CollocationResult", "ReducedRobot", "Reference", "reference", "design_config", "mesh",
           "radau", "reintegrate", "BlockNLP", "BlockDerivatives", "Scales", "Transcription", "point_functions",
           "point_metrics", "full_metrics", "PEAK_TERMS", "RMS_TERMS"]
