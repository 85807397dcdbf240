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
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.model import coupled, dispersion
from designopt.problems.terms import SIMULATED_TERM
from designopt.schema import with_values
from designopt.simulation.robot_run import build_robot_model, simulate
from designopt.symbolic import symbolic_config

#: objective terms -> the coordinate they measure (None: every suspension unit's compression)
PEAK_TERMS = {"pitch": "pitch", "x": "x", "recoil_travel": "recoil", "suspension_travel": None}
RMS_TERMS = {"pitch_rms": "pitch", "x_rms": "x"}
#: re-integration of the reference: tolerances on the states scaled by their nominal sizes
_REINTEGRATION = {"reltol": 1e-10, "abstol": 1e-10, "max_num_steps": 1_000_000}
#: trust radius of the first pass: a positive design variable moves at most by the factor 1 + this,
#: another at most this times its scale
_TRUST = 0.25
#: IPOPT's sparse LDL' of the KKT system. SPRAL, not MUMPS: on the 3-round burst (33k variables,
#: 85k KKT rows) MUMPS did not finish its first factorization in 20 minutes ("INFO(1) = -9,
#: reallocating", whatever the ordering or memory setting), and on the single shot (11k
#: variables) it took 112 iterations where SPRAL takes 17; SPRAL factorizes the burst's KKT
#: system in about 2 s
_LINEAR_SOLVER = "spral"
#: weight of the full model's largest relative constraint violation against its objective, when a
#: pass's step is kept or rejected
_PENALTY = 10.0
#: the gas after-effect counts as over when F_barrel has decayed to this fraction of its exit value
_AFTER_EFFECT_END = 1e-3


@dataclass
class CollocationResult:
    theta: np.ndarray
    status: str
    success: bool
    iterations: int            # total IPOPT iterations over the passes
    passes: int
    wall_time_s: float
    n_variables: int           # NLP size of the last pass
    reduction_error: dict      # metric -> {"reduced", "full", "relative"} at the final design
    history: list = field(default_factory=list)   # per pass: theta, objective, status, iterations


# =========================================================================== the reduced robot


class ReducedRobot:
    """The robot's free rows in momentum form, symbolic in the design parameters at ``paths``.

    ``physics(q, qdot, theta, F_barrel)`` (full q, qdot, bolt included) returns the free rows'
    momenta ``M_r: qdot``, their rates ``dT/dq_r - dPi/dq_r - dD/dqdot_r + Q_r``, the wheel
    loads, the suspension compressions and the barrel direction. At qdot = 0 and F_barrel = 0 the
    rates are the static equations (T is quadratic in qdot).
    """

    def __init__(self, cfg: Config, paths):
        cfg_sym, p, _ = symbolic_config(cfg, list(paths), file="design")
        rm = build_robot_model(cfg_sym)
        self.robot, self.p, self.n_p = rm, p, p.numel()
        if "bolt" not in rm.coordinates:
            raise ValueError("the reduced model prescribes the carrier's travel: robot.dofs must keep 'bolt' free")
        self.bolt = rm.index("bolt")
        self.free = [i for i in range(rm.n) if i != self.bolt]
        self.names = [rm.coordinates[i] for i in self.free]
        F_barrel, F_carrier = ca.SX.sym("F_barrel"), ca.SX.sym("F_carrier")
        # the driven parts' energy, with their momentum's cross term on the free rows (the
        # carrier's travel prescribed, their relative energy alone would touch only its row)
        eom = rm.eom(rm.generalized_force(F_barrel, F_carrier),
                     T_extra=coupled.driven_parts_energy(rm, cfg_sym.weapon.mechanism))
        momentum = (eom.M @ rm.qdot)[self.free]
        rate = (ca.gradient(eom.T, rm.q) - eom.K - eom.damping + eom.Q)[self.free]
        self._carrier_work = ca.Function("carrier_on_free_rows", [rm.q, rm.qdot, p],
                                         [ca.jacobian(rate, F_carrier)])
        rate = ca.substitute(rate, F_carrier, 0)
        self.physics = ca.Function(
            "reduced_robot", [rm.q, rm.qdot, p, F_barrel],
            [momentum, rate, rm.wheel_load, rm.suspension_compression, rm.barrel_direction],
            ["q", "qdot", "theta", "F_barrel"], ["momentum", "rate", "wheel_load", "compression", "direction"])
        self.k_z = rm.ground.k_z
        robot = cfg.robot
        self.weight = robot.bodies.total_mass() * robot.gravity_m_s2

    def carrier_force_on_free_rows(self, q, theta) -> float:
        """max |d rate_r / d F_carrier| at q (and at q moving): 0 for an internal pair."""
        q = np.asarray(q, dtype=float)
        qdot = np.linspace(-1, 1, q.size) * 0.1
        return max(float(np.max(np.abs(np.asarray(self._carrier_work(q, v, theta))))) for v in (0 * qdot, qdot))

    def full(self, q_free, bolt):
        """The full coordinate vector (SX) from the free ones and the prescribed bolt."""
        out = [None] * (len(self.free) + 1)
        for k, i in enumerate(self.free):
            out[i] = q_free[k]
        out[self.bolt] = bolt
        return ca.vertcat(*out)


# =========================================================================== the reference


def radau(degree: int):
    """(tau with 0 first, C[k, j] = dL_k/dtau at tau_j for j >= 1, quadrature weights of tau_1..d)."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree))
    B = np.zeros(degree)
    for k in range(degree + 1):
        basis = np.poly1d([1.0])
        for m in range(degree + 1):
            if m != k:
                basis *= np.poly1d([1.0, -tau[m]]) / (tau[k] - tau[m])
        C[k] = np.polyder(basis)(tau[1:])
        if k > 0:
            B[k - 1] = np.polyint(basis)(1.0)
    return tau, C, B


@dataclass
class Reference:
    """A full coupled simulation at ``theta`` and its states at the collocation points of its mesh."""

    theta: np.ndarray
    run: object                    # designopt.simulation.robot_run.RobotRun
    edges: np.ndarray              # element boundaries, 0 .. duration
    times: np.ndarray              # collocation times (element e, point j at e * d + j - 1)
    weights: np.ndarray            # quadrature weight of each point (s)
    q: np.ndarray                  # full coordinates at the points (n x N)
    qdot: np.ndarray
    F_barrel: np.ndarray           # (N,)
    exits: list                    # point index of each projectile exit
    q_rest: np.ndarray             # the design's rest state (full)

    @property
    def bolt_data(self) -> np.ndarray:
        """(bolt, bolt_dot, F_barrel) at every point: the prescribed forcing."""
        b = self.run.model.robot.index("bolt")
        return np.vstack([self.q[b], self.qdot[b], self.F_barrel])


def design_config(cfg: Config, paths, theta) -> Config:
    return with_values(cfg, paths, theta)


def mesh(run, cfg: Config) -> np.ndarray:
    """Element boundaries: every event of the reference, fine around the shots and the impacts."""
    opts = cfg.design.collocation
    model, traj = run.model, run.traj
    duration = cfg.simulation.duration_s
    segments = traj.segments
    breaks = {0.0, duration} | {min(s.t_start + s.duration, duration) for s in segments}
    windows = []
    first = model.round_phases[0]
    x_ends = traj.x_ends()
    exits = traj.phase_ends("bore_open")
    ignitions = [s.t_start for k, s in enumerate(segments) if s.phase == first and (k == 0 or segments[k - 1].phase != first)]
    b_row = model.index("bravin_b")
    for t_ign, k in zip(ignitions, exits):
        t_exit = segments[k].t_start + segments[k].duration
        windows.append((t_ign, t_exit + math.log(1 / _AFTER_EFFECT_END) / x_ends[b_row, k]))
    lock = cfg.weapon.mechanism.lock_time_s
    for k in traj.phase_ends("return"):
        t_batt = segments[k].t_start + segments[k].duration
        windows.append((t_batt, t_batt + lock))
    mech = cfg.weapon.mechanism
    bolt = traj.x[model.index("bolt")]

    def while_true(mask):
        """From the sample before each run of ``mask`` to the one after it."""
        inside = np.nonzero(mask)[0]
        if not inside.size:
            return []
        runs = np.split(inside, np.nonzero(np.diff(inside) > 1)[0] + 1)
        return [(traj.t[max(r[0] - 1, 0)], traj.t[min(r[-1] + 1, traj.t.size - 1)]) for r in runs]
    windows += while_true(bolt > mech.buffer_travel_m)     # the rear buffer
    if mech.driven_parts_momentum == "inertial":
        # a sliding part's momentum m K V engages over a few smoothing widths of travel, at the
        # carrier's full speed: the robot's velocities change there within about 0.1 ms
        for part in mech.driven_parts:
            if part.motion == "translation":
                for edge in (part.engaged_from_m, part.engaged_to_m):
                    windows += while_true(np.abs(bolt - edge) < 3 * mech.smoothing_m)
    h_fine, h_coarse = opts.shot_element_s, opts.element_s
    cuts = {e for w in windows for e in w
            if 0 < e < duration and min(abs(e - b) for b in breaks) > 0.25 * h_fine}
    points = np.array(sorted(breaks | cuts))
    points = points[np.concatenate([[True], np.diff(points) > 1e-12])]
    edges = [0.0]
    for a, c in zip(points[:-1], points[1:]):
        mid = 0.5 * (a + c)
        h = h_fine if any(lo <= mid <= hi for lo, hi in windows) else h_coarse
        n = max(1, math.ceil((c - a) / h - 1e-9))
        edges += list(np.linspace(a, c, n + 1)[1:])
    return np.array(edges)


def reintegrate(model, seg, offsets) -> np.ndarray:
    """States of one reference segment at times ``offsets`` after its start (CVODES, tight)."""
    system = model.system
    ph = system.phases[seg.phase]
    xs = ca.SX.sym("x", system.n_x)
    scale = ca.DM(system.x_scale)
    F = ca.integrator(f"reference_{seg.phase}", "cvodes",
                      {"x": xs, "ode": ph.rhs(xs * scale, ca.DM.zeros(system.n_p)) / scale}, 0.0, list(offsets),
                      dict(_REINTEGRATION, max_step_size=ph.max_step_s))
    return np.asarray(F(x0=seg.x_start / system.x_scale)["xf"]) * system.x_scale[:, None]


def reference(cfg: Config, paths, theta) -> Reference:
    """Simulate the full coupled model at ``theta`` and sample it at the collocation points."""
    cfg_t = design_config(cfg, paths, theta)
    run = simulate(cfg_t)
    model, traj = run.model, run.traj
    degree = cfg.design.collocation.degree
    tau, _, B = radau(degree)
    edges = mesh(run, cfg_t)
    h = np.diff(edges)
    times = (edges[:-1, None] + h[:, None] * tau[None, 1:]).ravel()
    weights = (h[:, None] * B[None, :]).ravel()
    ends = np.array([s.t_start + s.duration for s in traj.segments])
    mids = np.repeat(edges[:-1] + 0.5 * h, degree)
    seg_of = np.minimum(np.searchsorted(ends, mids), len(ends) - 1)
    X = np.zeros((model.system.n_x, times.size))
    F_barrel = np.zeros(times.size)
    row = model.signal_names.index("F_barrel")
    for k, seg in enumerate(traj.segments):
        cols = np.nonzero(seg_of == k)[0]
        if cols.size:
            X[:, cols] = reintegrate(model, seg, times[cols] - seg.t_start)
            F_barrel[cols] = np.asarray(model.signals[seg.phase].map(cols.size)(X[:, cols], []))[row]
    rm = model.robot
    q_rows = slice(model.index(rm.coordinates[0]), model.index(rm.coordinates[0]) + rm.n)
    qd_rows = slice(q_rows.stop, q_rows.stop + rm.n)
    exit_times = [traj.segments[k].t_start + traj.segments[k].duration for k in traj.phase_ends("bore_open")]
    exits = [int(np.argmin(np.abs(times - t))) for t in exit_times]
    return Reference(np.asarray(theta, dtype=float), run, edges, times, weights, X[q_rows], X[qd_rows], F_barrel,
                     exits, np.asarray(model.q_rest, dtype=float))


# =========================================================================== the sparse NLP


class BlockNLP:
    """An NLP whose constraints are sums of small nonlinear blocks plus a sparse linear part.

    g(z) = sum over blocks of scatter(fn(z[inputs], data)) + A z; the objective is linear. Each
    block Function gets dense derivatives of its own (SX Jacobian, upper-triangular Hessian of
    lambda' fn), mapped over its instances and scattered: the exact Jacobian and Hessian of the
    Lagrangian without a colouring of the whole NLP.
    """

    def __init__(self, n_z: int):
        self.n_z = n_z
        self.blocks = []
        self.lin_r, self.lin_c, self.lin_v = [], [], []
        self.lbg, self.ubg = [], []

    @property
    def n_g(self) -> int:
        return len(self.lbg)

    def rows(self, n: int, lb, ub) -> np.ndarray:
        start = self.n_g
        self.lbg += list(np.broadcast_to(lb, (n,)).astype(float))
        self.ubg += list(np.broadcast_to(ub, (n,)).astype(float))
        return np.arange(start, start + n)

    def linear(self, rows, cols, values) -> None:
        rows, cols = np.broadcast_arrays(np.asarray(rows), np.asarray(cols))
        self.lin_r.append(rows.ravel()); self.lin_c.append(cols.ravel())
        self.lin_v.append(np.broadcast_to(values, rows.shape).ravel().astype(float))

    def block(self, derivs: "BlockDerivatives", inputs, data, rows) -> None:
        inputs, rows = np.atleast_2d(inputs), np.atleast_2d(rows)
        data = np.zeros((0, inputs.shape[1])) if data is None else np.atleast_2d(data)
        for col in inputs.T:
            if np.unique(col).size != col.size:
                raise ValueError(f"block {derivs.fn.name()} takes a variable twice")
        self.blocks.append((derivs, inputs, data, rows))

    def _scatter(self, r, c, n_rows, values):
        """The n_rows x n_z matrix of entries (r, c, values), duplicates added (MX, or DM for DM values)."""
        key = c.astype(np.int64) * n_rows + r
        unique, where = np.unique(key, return_inverse=True)
        sp = ca.Sparsity.triplet(n_rows, self.n_z, list((unique % n_rows).astype(int)),
                                 list((unique // n_rows).astype(int)))
        P = ca.DM(ca.Sparsity.triplet(unique.size, key.size, list(where.astype(int)), list(range(key.size))), 1.0)
        nz = ca.mtimes(P, values)
        return ca.DM(sp, nz) if isinstance(nz, ca.DM) else ca.MX(sp, nz)

    def solver(self, objective: np.ndarray, opts: dict):
        z = ca.MX.sym("z", self.n_z)
        lam = ca.MX.sym("lam_g", self.n_g)
        p, lam_f = ca.MX.sym("p", 0), ca.MX.sym("lam_f")
        lin_r, lin_c = np.concatenate(self.lin_r), np.concatenate(self.lin_c)
        lin_v = np.concatenate(self.lin_v)
        g = ca.mtimes(ca.DM(self._scatter(lin_r, lin_c, self.n_g, ca.DM(lin_v))), z)
        jr, jc, jv = [lin_r], [lin_c], [ca.DM(lin_v)]
        hr, hc, hv = [], [], []
        for d, inputs, data, rows in self.blocks:
            n = inputs.shape[1]
            W = ca.reshape(z[list(inputs.ravel(order="F"))], inputs.shape[0], n)
            L = ca.reshape(lam[list(rows.ravel(order="F"))], rows.shape[0], n)
            D = ca.DM(data)
            out = d.fn.map(n)(W, D)
            S = ca.DM(ca.Sparsity.triplet(self.n_g, rows.size, list(rows.ravel(order="F")), list(range(rows.size))), 1.0)
            g += ca.mtimes(S, ca.vec(out))
            jr.append(rows[d.jac_rows].ravel(order="F")); jc.append(inputs[d.jac_cols].ravel(order="F"))
            jv.append(ca.vec(d.jac.map(n)(W, D)))
            a, b = inputs[d.hess_rows], inputs[d.hess_cols]
            hr.append(np.minimum(a, b).ravel(order="F")); hc.append(np.maximum(a, b).ravel(order="F"))
            hv.append(ca.vec(d.hess.map(n)(W, D, L)))
        J = self._scatter(np.concatenate(jr), np.concatenate(jc), self.n_g, ca.vertcat(*jv))
        H = self._scatter(np.concatenate(hr), np.concatenate(hc), self.n_z, ca.vertcat(*hv))
        c = ca.DM(objective)
        f = ca.dot(c, z)
        derivs = {
            "grad_f": ca.Function("grad_f", [z, p], [f, c], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("jac_g", [z, p], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("hess_lag", [z, p, lam_f, lam], [H], ["x", "p", "lam_f", "lam_g"],
                                    ["triu_hess_gamma_x_x"]),
        }
        nlp = {"x": z, "f": f, "g": g}
        return ca.nlpsol("collocation", "ipopt", nlp, dict(opts, **derivs)), nlp, derivs


class BlockDerivatives:
    """A block Function (w, data) -> out with the nonzeros of its Jacobian and Hessian."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        w, data = ca.SX.sym("w", fn.size1_in(0)), ca.SX.sym("data", fn.size1_in(1))
        out = fn(w, data)
        J = ca.jacobian(out, w)
        self.jac_rows, self.jac_cols = (np.array(v, dtype=int) for v in J.sparsity().get_triplet())
        self.jac = ca.Function(f"{fn.name()}_jac", [w, data], [J.nz[:]])
        lam = ca.SX.sym("lam", out.numel())
        H = ca.triu(ca.hessian(ca.dot(lam, out), w)[0])
        self.hess_rows, self.hess_cols = (np.array(v, dtype=int) for v in H.sparsity().get_triplet())
        h = H.nz[:]
        # NaN = 0 * inf where a power-law stop is disengaged; the term is identically 0 there
        self.hess = ca.Function(f"{fn.name()}_hess", [w, data, lam], [ca.fmax(h, 0) + ca.fmin(h, 0)])


# =========================================================================== the transcription


@dataclass
class Scales:
    """Nominal magnitudes of the free rows' deviation from rest, velocity, momentum and its rate."""

    q_base: np.ndarray
    q: np.ndarray
    v: np.ndarray
    p: np.ndarray
    f: np.ndarray

    @classmethod
    def of(cls, red: ReducedRobot, ref: Reference) -> "Scales":
        mom, rate = physics_along(red, ref, ref.q, ref.qdot, ref.theta)[:2]
        base = ref.q_rest[red.free]

        def size(a):
            peak = np.max(np.abs(a), axis=1)
            return np.maximum(peak, 1e-6 * peak.max())
        return cls(base, size(ref.q[red.free] - base[:, None]), size(ref.qdot[red.free]), size(mom), size(rate))


def physics_along(red: ReducedRobot, ref: Reference, q, qdot, theta):
    """ReducedRobot.physics at every collocation point of ``ref`` (numpy arrays, one column a point)."""
    out = red.physics.map(q.shape[1])(q, qdot, theta, ref.F_barrel[None, :])
    return [np.asarray(v) for v in out]


def suspension_scale(cfg: Config, norm: dict, weights: dict):
    """The length in which suspension travel enters the NLP (None: not needed)."""
    limit = cfg.design.constraints.suspension_travel_max_m
    if limit is not None:
        return limit
    return norm["suspension_travel"] if weights.get("suspension_travel", 0) > 0 else None


class Transcription:
    """The collocation NLP of one pass: its blocks and rows, the starting point from the
    reference, and the decoding of a solution."""

    def __init__(self, red: ReducedRobot, derivs: dict, scales: Scales, ref: Reference, cfg: Config, *,
                 scale, lower, upper, norm: dict, weights: dict):
        design = cfg.design
        cons = design.constraints
        d = design.collocation.degree
        _, C, _ = radau(d)
        nr, n_p = len(red.free), red.n_p
        N = ref.times.size
        self.red, self.ref, self.scales, self.cfg = red, ref, scales, cfg
        self.scale = np.asarray(scale, dtype=float)
        self.norm, self.weights = norm, weights
        self.duration = cfg.simulation.duration_s
        names = red.names
        self.peaks = [t for t in PEAK_TERMS if weights.get(t, 0) > 0]
        self.rms = [t for t in RMS_TERMS if weights.get(t, 0) > 0]
        self.muzzle = weights.get("muzzle", 0) > 0
        for t in self.peaks + self.rms:
            dof = {**PEAK_TERMS, **RMS_TERMS}[t]
            if dof is not None and dof not in names:
                raise ValueError(f"objective term {t!r} needs the coordinate {dof!r}, which this robot locks")
        recoil = cons.recoil_travel_max_m if "recoil" in names else None
        self.travel = suspension_scale(cfg, norm, weights)
        n_u = 3 if self.travel else 0

        # --- variable layout. Point j holds y_q, y_v, y_p, y_f (and u: suspension travel from rest).
        # Whatever every point uses (the design, the rest state, the epigraph variables, the rest
        # compressions) has a copy per element, equal to the next one's by linear rows, and each
        # RMS integral is a running sum per element: no dense row or column, which the sparse
        # LDL' of the KKT system (MUMPS) would pay for in fill-in and delayed pivots
        n_el = N // d
        lifted = (("s", n_p), ("rest", nr), ("tau", len(self.peaks)), ("e", n_u), ("acc", len(self.rms)))
        layout, n = {}, 0
        for key, size in lifted + (("rho", len(self.rms)), ("mu", int(self.muzzle)), ("points", 4 * nr * N),
                                   ("u", n_u * N)):
            count = size * (n_el if key in dict(lifted) else 1)
            layout[key] = np.arange(n, n + count)
            n += count
        for key, size in lifted:
            layout[key] = layout[key].reshape(n_el, size)
        self.layout, self.n_z = layout, n
        Y = layout["points"].reshape(N, 4, nr)
        yq, yv, yp, yf = (Y[:, k, :] for k in range(4))    # (N, nr)
        U = layout["u"].reshape(N, n_u)
        el = np.arange(N) // d                              # element of each point
        # the copies each point uses
        s_of, rest_of, tau_of, e_of = (layout[key][el] for key in ("s", "rest", "tau", "e"))
        nlp = BlockNLP(n)
        self.nlp = nlp
        for key, size in lifted:
            if key != "acc" and size:
                rows = nlp.rows(size * (n_el - 1), 0.0, 0.0).reshape(n_el - 1, size, 1)
                nlp.linear(rows, np.stack([layout[key][1:], layout[key][:-1]], axis=-1), [1.0, -1.0])

        # --- collocation (linear): sum_k C[k, j] y_k = h f_j / S for q and p; q starts at rest, p at 0
        h = np.diff(ref.edges)
        for e in range(n_el):
            pts = np.arange(e * d, e * d + d)
            start_q = layout["rest"][0] if e == 0 else yq[e * d - 1]
            start_p = None if e == 0 else yp[e * d - 1]
            for j in range(d):
                for y, y_start, rate, ratio in ((yq, start_q, yv, scales.v / scales.q),
                                                (yp, start_p, yf, scales.f / scales.p)):
                    rows = nlp.rows(nr, 0.0, 0.0)
                    if y_start is not None:
                        nlp.linear(rows, y_start, C[0, j])
                    for k in range(d):
                        nlp.linear(rows, y[pts[k]], C[k + 1, j])
                    nlp.linear(rows, rate[pts[j]], -h[e] * ratio)

        # --- the points: momentum definition and balance, wheel loads (, compression - rest - u = 0)
        W4 = red.weight / 4
        rows = [nlp.rows(nr * N, 0.0, 0.0).reshape(N, nr).T, nlp.rows(nr * N, 0.0, 0.0).reshape(N, nr).T,
                nlp.rows(4 * N, design.wheel_load_margin_N / W4, np.inf).reshape(N, 4).T]
        if n_u:
            r = nlp.rows(3 * N, 0.0, 0.0).reshape(N, 3).T
            nlp.linear(r, e_of.T, -1.0)
            nlp.linear(r, U.T, -1.0)
            rows.append(r)
        nlp.block(derivs["point"], np.vstack([yq.T, yv.T, yp.T, yf.T, s_of.T]), ref.bolt_data, np.vstack(rows))

        # --- the rest state: static equations (, sinkage, compressions at rest = e)
        rest_rows = [nlp.rows(nr, 0.0, 0.0)]
        if cons.static_sinkage_max_m is not None:
            rest_rows.append(nlp.rows(4, -np.inf, 0.0))
        if n_u:
            r = nlp.rows(3, 0.0, 0.0)
            nlp.linear(r, layout["e"][0], -1.0)
            rest_rows.append(r)
        bolt_rest = ref.q_rest[red.bolt]
        nlp.block(derivs["rest"], np.concatenate([layout["rest"][0], layout["s"][0]])[:, None], [[bolt_rest]],
                  np.concatenate(rest_rows)[:, None])

        # --- peaks (epigraph), recoil travel: linear in the scaled deviations
        def deviation_rows(dof, lb, ub, factor):
            i = names.index(dof)
            rows = nlp.rows(N, lb, ub)
            nlp.linear(rows, yq[:, i], factor * scales.q[i])
            nlp.linear(rows, rest_of[:, i], -factor * scales.q[i])
            return rows
        for k, t in enumerate(self.peaks):
            for sign in (1.0, -1.0):
                if t == "suspension_travel":
                    rows = nlp.rows(3 * N, -np.inf, 0.0)
                    nlp.linear(rows, U.ravel(), sign * self.travel / norm[t])
                    nlp.linear(rows, np.repeat(tau_of[:, k], 3), -1.0)
                else:
                    rows = deviation_rows(PEAK_TERMS[t], -np.inf, 0.0, sign / norm[t])
                    nlp.linear(rows, tau_of[:, k], -1.0)
        if recoil is not None:
            deviation_rows("recoil", -1.0, 1.0, 1.0 / recoil)

        # --- RMS: acc_e = acc_(e-1) + sum over e's points of w_j (dev_j / norm)^2 / T; acc_last <= rho^2
        for k, t in enumerate(self.rms):
            i = names.index(RMS_TERMS[t])
            acc = layout["acc"][:, k]
            rows = nlp.rows(n_el, 0.0, 0.0)
            nlp.linear(rows, acc, -1.0)
            nlp.linear(rows[1:], acc[:-1], 1.0)
            coef = ref.weights / self.duration * (scales.q[i] / norm[t]) ** 2
            nlp.block(derivs["square"], np.vstack([yq[:, i], rest_of[:, i]]), coef[None, :], rows[el][None, :])
            last = nlp.rows(1, -np.inf, 0.0)
            nlp.linear(last, acc[-1:], 1.0)
            nlp.block(derivs["neg_square"], layout["rho"][k:k + 1, None], None, last[:, None])

        # --- muzzle: per round, theta <= mu norm (in hav form)
        if self.muzzle:
            exits = np.array(ref.exits, dtype=int)
            n_x = exits.size
            inputs = np.vstack([yq[exits].T, rest_of[exits].T, np.repeat(layout["mu"][:, None], n_x, axis=1)])
            data = np.vstack([ref.q[red.bolt, exits], np.full(n_x, bolt_rest), np.full(n_x, norm["muzzle"])])
            nlp.block(derivs["muzzle"], inputs, data, nlp.rows(n_x, -np.inf, 0.0)[None, :])

        # --- objective and bounds
        c = np.zeros(n)
        for key, terms in (("tau", self.peaks), ("rho", self.rms), ("mu", ["muzzle"] if self.muzzle else [])):
            c[layout[key][0] if key == "tau" else layout[key]] = [weights[t] for t in terms]
        self.objective = c
        self.lbx, self.ubx = np.full(n, -np.inf), np.full(n, np.inf)
        self.lbx[layout["s"]] = np.asarray(lower) / self.scale
        self.ubx[layout["s"]] = np.asarray(upper) / self.scale
        for key in ("tau", "rho", "mu"):
            self.lbx[layout[key]] = 0.0
        if n_u and cons.suspension_travel_max_m is not None:
            self.lbx[layout["u"]], self.ubx[layout["u"]] = -1.0, 1.0
        # the model is smooth only with its stops disengaged: the gun within its mount travel, each
        # hub below its droop stop (hub travel >= 0); bounds, so that no iterate reaches a stop
        limits = {hub: (0.0, np.inf) for hub in ("front_left_hub", "front_right_hub", "rear_hub") if hub in names}
        if "recoil" in names:
            # from the mount's free position (the recoil coordinate's zero): the stops, or a tighter limit
            travel = min(cfg.robot.mount.travel_m, cons.mount_travel_max_m or np.inf)
            limits["recoil"] = (-travel, travel)
        for name, (lo, hi) in limits.items():
            i = names.index(name)
            for cols in (yq[:, i], layout["rest"][:, i]):
                self.lbx[cols] = (lo - scales.q_base[i]) / scales.q[i]
                self.ubx[cols] = (hi - scales.q_base[i]) / scales.q[i]

    # -- values ----------------------------------------------------------------------------------
    def start(self) -> np.ndarray:
        """The reference as a point of this NLP: it solves the reduced model at its own design."""
        red, ref, sc, L = self.red, self.ref, self.scales, self.layout
        r = red.free
        mom, rate, _, dl, _ = physics_along(red, ref, ref.q, ref.qdot, ref.theta)
        z = np.zeros(self.n_z)
        z[L["s"]] = ref.theta / self.scale
        z[L["rest"]] = (ref.q_rest[r] - sc.q_base) / sc.q
        Y = np.stack([(ref.q[r] - sc.q_base[:, None]) / sc.q[:, None], ref.qdot[r] / sc.v[:, None],
                      mom / sc.p[:, None], rate / sc.f[:, None]], axis=1)   # (nr, 4, N)
        z[L["points"]] = np.transpose(Y, (2, 1, 0)).ravel()
        if self.travel:
            rest_dl = np.asarray(red.physics(ref.q_rest, 0 * ref.q_rest, ref.theta, 0)[3]).ravel()
            z[L["e"]] = rest_dl / self.travel
            z[L["u"]] = ((dl - rest_dl[:, None]) / self.travel).T.ravel()
        values = point_metrics(red, ref, ref.q, ref.qdot, ref.q_rest, ref.theta, self.duration)
        z[L["tau"]] = [values[t] / self.norm[t] for t in self.peaks]
        z[L["rho"]] = [values[t] / self.norm[t] for t in self.rms]
        d = self.cfg.design.collocation.degree
        for k, t in enumerate(self.rms):
            i = red.robot.index(RMS_TERMS[t])
            terms = ref.weights * (ref.q[i] - ref.q_rest[i]) ** 2 / self.duration / self.norm[t] ** 2
            z[L["acc"][:, k]] = np.cumsum(terms.reshape(-1, d).sum(axis=1))
        if self.muzzle:
            z[L["mu"]] = values["muzzle"] / self.norm["muzzle"]
        return z

    def decode(self, z):
        """(theta, full q and qdot at the points, full rest state) of a solution."""
        red, ref, sc, L = self.red, self.ref, self.scales, self.layout
        z = np.asarray(z)
        Y = z[L["points"]].reshape(-1, 4, len(red.free))
        q, qdot = ref.q.copy(), ref.qdot.copy()           # the bolt rows stay prescribed
        q[red.free] = sc.q_base[:, None] + sc.q[:, None] * Y[:, 0, :].T
        qdot[red.free] = sc.v[:, None] * Y[:, 1, :].T
        q_rest = ref.q_rest.copy()
        q_rest[red.free] = sc.q_base + sc.q * z[L["rest"][0]]
        return z[L["s"][0]] * self.scale, q, qdot, q_rest


def point_metrics(red: ReducedRobot, ref: Reference, q, qdot, q_rest, theta, duration: float) -> dict:
    """The objective terms (and the lowest wheel load) of full states at ``ref``'s collocation
    points: peaks and RMS of the deviation from ``q_rest``, muzzle error at the exits."""
    rm = red.robot
    _, _, loads, dl, direction = physics_along(red, ref, q, qdot, theta)
    rest = red.physics(q_rest, 0 * q_rest, theta, 0)
    out = {}
    for t, dof in list(PEAK_TERMS.items()) + list(RMS_TERMS.items()):
        if dof is None:
            dev = dl - np.asarray(rest[3])            # suspension units
        elif dof in rm.coordinates:
            dev = q[rm.index(dof)] - q_rest[rm.index(dof)]
        else:
            continue
        out[t] = (float(np.max(np.abs(dev))) if t in PEAK_TERMS
                  else math.sqrt(float(np.sum(ref.weights * dev ** 2)) / duration))
    e0 = np.asarray(rest[4]).ravel()
    out["muzzle"] = max((float(dispersion.pointing_error(dispersion.pointing_haversine(direction[:, k], e0)))
                         for k in ref.exits), default=0.0)
    out["wheel_load_min_N"] = float(np.min(loads))
    return out


def full_metrics(red: ReducedRobot, ref: Reference, duration: float) -> dict:
    """The full simulation's own metrics of the same terms (peaks on its dense output, muzzle
    errors at its events): what the reduced model's are compared with."""
    m = ref.run.metrics
    out = {}
    for t in point_metrics(red, ref, ref.q, ref.qdot, ref.q_rest, ref.theta, duration):
        key = SIMULATED_TERM.get(t, t)
        if key in m:
            out[t] = float(max(m[key]) if isinstance(m[key], list) else m[key])
    return out


def point_functions(red: ReducedRobot, sc: Scales, scale, *, travel=None, sinkage_max=None) -> dict:
    """The block Functions of the transcription (scaled), with their derivatives."""
    nr, n_p = len(red.free), red.n_p
    W4 = red.weight / 4
    base, size = ca.DM(sc.q_base), ca.DM(sc.q)
    y = ca.SX.sym("y", 4 * nr + n_p)
    yq, yv, yp, yf = (y[k * nr:(k + 1) * nr] for k in range(4))
    data = ca.SX.sym("forcing", 3)   # bolt, bolt_dot, F_barrel
    q = red.full(base + size * yq, data[0])
    qdot = red.full(ca.DM(sc.v) * yv, data[1])
    mom, rate, loads, dl, _ = red.physics(q, qdot, y[4 * nr:] * ca.DM(scale), data[2])
    out = [(mom - ca.DM(sc.p) * yp) / ca.DM(sc.p), yf - rate / ca.DM(sc.f), loads / W4]
    if travel:
        out.append(dl / travel)
    fns = {"point": ca.Function("point", [y, data], [ca.vertcat(*out)])}

    yr = ca.SX.sym("y", nr + n_p)
    bolt = ca.SX.sym("bolt_rest")
    theta = yr[nr:] * ca.DM(scale)
    _, rate, loads, dl, _ = red.physics(red.full(base + size * yr[:nr], bolt), ca.DM.zeros(nr + 1), theta, 0)
    out = [rate / red.weight]
    if sinkage_max is not None:
        # (load / k_z)^(2/3) <= limit, as load <= k_z limit^1.5 (smooth at any load)
        out.append((loads - ca.substitute(ca.SX(red.k_z), red.p, theta) * sinkage_max ** 1.5) / W4)
    if travel:
        out.append(dl / travel)
    fns["rest"] = ca.Function("rest", [yr, bolt], [ca.vertcat(*out)])

    a, c, rho = ca.SX.sym("a", 2), ca.SX.sym("c"), ca.SX.sym("rho")
    fns["square"] = ca.Function("square", [a, c], [c * (a[0] - a[1]) ** 2])
    fns["neg_square"] = ca.Function("neg_square", [rho, ca.SX.sym("none", 0)], [-rho ** 2])

    ym = ca.SX.sym("y", 2 * nr + 1)
    dm = ca.SX.sym("exit", 3)   # bolt at exit, bolt at rest, norm

    def bore(q_free, b):
        return red.physics(red.full(base + size * q_free, b), ca.DM.zeros(nr + 1), ca.DM.zeros(n_p), 0)[4]
    hav = dispersion.pointing_haversine(bore(ym[:nr], dm[0]), bore(ym[nr:2 * nr], dm[1]))
    fns["muzzle"] = ca.Function("muzzle", [ym, dm], [dispersion.pointing_error_row(hav, ym[-1], dm[2])])
    return {k: BlockDerivatives(f) for k, f in fns.items()}


# =========================================================================== the passes


def solve_collocation(cfg: Config, paths, *, theta0, scale, lower, upper, norm: dict, weights: dict,
                      echo=True, log_file=None, notice=None) -> CollocationResult:
    """Design optimization by direct collocation of the reduced robot, refreshed from the full model.

    ``echo``: IPOPT's tables on stdout; ``notice``: where each pass's line goes (default: stdout
    if ``echo``)."""
    if notice is None:
        notice = print if echo else (lambda line: None)
    design = cfg.design
    cons = design.constraints
    if cons.natural_frequency_min_Hz is not None or cons.natural_frequency_max_Hz is not None:
        raise ValueError("design.constraints.natural_frequency_min_Hz / _max_Hz are not available with "
                         "design.transcription = collocation (they bound the rest state's linear modes, which "
                         "the collocation NLP does not form); use transcription: shooting")
    weights = {t: float(w) for t, w in weights.items() if w > 0}
    unknown = set(weights) - set(PEAK_TERMS) - set(RMS_TERMS) - {"muzzle"}
    if unknown:
        raise ValueError(f"objective terms {sorted(unknown)} are not known to the collocation transcription")
    opts = design.collocation
    paths = list(paths)
    scale = np.asarray(scale, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    t_start = time.perf_counter()
    theta = np.clip(np.asarray(theta0, dtype=float), lower, upper)
    red = ReducedRobot(design_config(cfg, paths, theta), paths)
    ref = reference(cfg, paths, theta)
    leak = red.carrier_force_on_free_rows(ref.q_rest, theta)
    if leak > 1e-9:
        raise RuntimeError(f"F_carrier enters the robot's free rows (|d rate_r / d F_carrier| = {leak:.3g}): "
                           "it is not an internal pair, and the reduction does not hold")
    scales = Scales.of(red, ref)
    derivs = point_functions(red, scales, scale, travel=suspension_scale(cfg, norm, weights),
                             sinkage_max=cons.static_sinkage_max_m)
    # every pass starts from an exact, feasible solution of its reduced model: a small initial barrier
    # parameter keeps IPOPT from pushing the epigraph variables (thousands of rows near their peak)
    # away from it, and the design with them, before it follows the objective
    tol = min(design.tol, 1e-6)
    ipopt = {"max_iter": max(design.max_iter, 100), "tol": tol, "acceptable_tol": 10 * tol, "acceptable_iter": 10,
             "print_level": 5 if echo else 0, "sb": "yes", "linear_solver": _LINEAR_SOLVER,
             "mu_init": 1e-6, "bound_push": 1e-6, "bound_frac": 1e-6}
    duration = cfg.simulation.duration_s

    def merit(ref):
        """The full model's objective, and its largest relative constraint violation."""
        metrics = full_metrics(red, ref, duration)
        m = ref.run.metrics
        violation = [(design.wheel_load_margin_N - metrics["wheel_load_min_N"]) / (red.weight / 4)]
        for key, limit in (("recoil_max_m", cons.recoil_travel_max_m),
                           ("suspension_travel_max_m", cons.suspension_travel_max_m),
                           ("static_sinkage_max_m", cons.static_sinkage_max_m)):
            if limit is not None and key in m:
                violation.append((m[key] - limit) / limit)
        return float(sum(w * metrics[t] / norm[t] for t, w in weights.items())), max(0.0, max(violation))

    J, violation = merit(ref)
    trust = _TRUST
    history, total_iter, status, success, converged = [], 0, "not run", False, False
    accepted = None     # (transcription, solution) of the pass that gave the current design
    for k in range(1, opts.refresh_max + 1):
        # positive variables (stiffness, damping) move by a factor, the others by a step of their scale
        box_lo = np.maximum(lower, np.where(lower > 0, theta / (1 + trust), theta - trust * scale))
        box_hi = np.minimum(upper, np.where(lower > 0, theta * (1 + trust), theta + trust * scale))
        tr = Transcription(red, derivs, scales, ref, cfg, scale=scale, lower=box_lo, upper=box_hi, norm=norm,
                           weights=weights)
        ip = dict(ipopt)
        if log_file is not None:
            ip.update(output_file=str(log_file), file_print_level=5, file_append="yes" if k > 1 else "no")
        # the pass's last iterate, for an interrupted design to be continued from (interrupts.RunInterrupted)
        z0 = tr.start()
        last = interrupts.LastIterate("collocation_iterate", z0, tr.nlp.n_g,
                                      decode=lambda z: np.clip(tr.decode(z)[0], box_lo, box_hi))
        solver = tr.nlp.solver(tr.objective, {"ipopt": ip, "print_time": False, "iteration_callback": last})[0]
        sol = interrupts.solve_or_interrupt(solver, last, x0=z0, lbx=tr.lbx, ubx=tr.ubx, lbg=tr.nlp.lbg, ubg=tr.nlp.ubg)
        stats = solver.stats()
        z = np.asarray(sol["x"]).ravel()
        new = np.clip(tr.decode(z)[0], box_lo, box_hi)
        move = float(np.max(np.abs(new - theta) / scale))
        total_iter += int(stats["iter_count"])
        ref_new = reference(cfg, paths, new)
        J_reduced = float(sol["f"])
        J_new, violation_new = merit(ref_new)
        # a step is kept when the full model's merit did not get worse (a violation counts 10x)
        keep = J_new + _PENALTY * violation_new <= J + _PENALTY * violation + 1e-9 * abs(J)
        # (IPOPT ends inside its bounds by about its barrier parameter: "reached" is 99 % of the way)
        bound = bool(np.any((new - box_lo <= 0.01 * (theta - box_lo)) & (box_lo > lower))
                     or np.any((box_hi - new <= 0.01 * (box_hi - theta)) & (box_hi < upper)))
        history.append({"theta": new.tolist(), "objective": J_reduced, "objective_full": J_new,
                        "violation_full": violation_new, "status": stats["return_status"],
                        "iterations": int(stats["iter_count"]), "n_variables": tr.n_z, "move": move,
                        "trust_radius": trust, "kept": bool(keep)})
        notice(f"collocation pass {k}: {tr.n_z} variables, {tr.nlp.n_g} constraints, {stats['return_status']} "
               f"after {stats['iter_count']} iterations; objective {J_reduced:.6g} (full model {J_new:.6g}), "
               f"design moved {move:.3g} (trust radius {trust:.3g}){'' if keep else ', step rejected'}")
        # the trust radius follows how well the reduced model predicted the full one's change
        predicted, mismatch = abs(J - J_reduced), abs(J_reduced - J_new)
        if not keep and accepted is not None and move <= opts.refresh_tol and not bound:
            # a fixed point: with the current design's forcing the reduced model stays within
            # refresh_tol of it; the full merit of so small a step differs by the integration's
            # noise (about rtol), which must not reject it pass after pass. The current design stays
            converged = True
            break
        if not keep:
            trust *= 0.25
            continue
        if mismatch > 0.5 * predicted:
            trust *= 0.5
        elif bound and mismatch <= 0.25 * predicted:
            trust *= 2.0
        theta, ref, J, violation = new, ref_new, J_new, violation_new
        status, success, accepted = stats["return_status"], bool(stats["success"]), (tr, z)
        if move <= opts.refresh_tol and not bound:
            converged = True
            break
    error = {}
    if accepted is not None:
        tr, z = accepted
        theta_z, q, qdot, q_rest = tr.decode(z)
        reduced = point_metrics(red, tr.ref, q, qdot, q_rest, theta_z, duration)
        full = full_metrics(red, ref, duration)
        error = {m: {"reduced": reduced[m], "full": full[m],
                     "relative": abs(reduced[m] - full[m]) / max(abs(full[m]), 1e-300)} for m in full}
    else:
        status = "No_Pass_Improved_The_Start"
    if success and not converged:
        status = "Maximum_Refreshes_Exceeded"
    return CollocationResult(theta=theta, status=status, success=success and converged, iterations=total_iter,
                             passes=len(history), wall_time_s=time.perf_counter() - t_start,
                             n_variables=history[-1]["n_variables"], reduction_error=error, history=history)
