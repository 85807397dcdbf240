"""The robot-weapon system under fire: the robot's Lagrange equations driven by the weapon model.

The weapon's internals (bore, gas chamber, after-effect constants; designopt.model.weapon) are
states of their own; the carrier travel and velocity are the robot's ``bolt`` coordinate and its
rate. Per phase the weapon gives

* ``F_barrel``: the gas force on the barrel, positive rearward (eq. 24 less the bore resistance
  in the bore, Bravin's law after): an external force on the gun body at the breech;
* ``F_carrier``: the net force on the carrier of the piston, the return spring, the buffer, the
  front stop and the driven parts' resistance, each with its reaction on the gun body (internal
  pairs: they only act on ``bolt``);

so the force on the robot, F_sum of eq. 23, emerges from the coupled equations rather than being
imposed. The driven parts' reduced masses enter as the kinetic energy (M(X) - m_5) V^2 / 2 on
``bolt`` (Blagonravov's reduced mass, relative to the gun) plus their momentum's cross term with
the gun's motion, v_G . v_rel sum m_i K_i (designopt.model.mechanism.driven_momentum_ratio), so
that they move with the robot in the inertial frame (``driven_parts_momentum: inertial``, the
default; ``relative`` drops the cross term, the paper's form); the carrier itself is body 5 of
the robot. Lagrange's equations (eq. 1) of T, Pi, D and Q are formed symbolically by
designopt.model.lagrange; qddot = M^-1 (Q - bias) (eq. 11).

State x = [t, w (weapon), q, qdot, impulse of the external gas force along X0 (N s),
impulse of the horizontal ground forces along X0 (N s), then for each coordinate c in
``quadratures`` the time integrals of d and d^2 (``c_integral``, ``c_sq_integral``), d = c - c_ref
from the nominal rest state c_ref; a design whose rest r differs takes its RMS deviation as a
smooth function: int (c - r)^2 = int d^2 - 2 (r - c_ref) int d + (r - c_ref)^2 T, then for each
force signal s in ``impulses`` its impulse int s dt (``impulse_<s>``, N s), integrated by the
integrator with the phase's own expression of s (e.g. F_sum of eq. 23, the gas force on the barrel
of eq. 24), not from samples].
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from designopt.engine.hybrid import HybridSystem, Peak, Phase
from designopt.model import mechanism as mech_model
from designopt.model import robot as robot_model
from designopt.model import robot_rest
from designopt.model import weapon as wm
from designopt.model.rigid_mount import BORE_PHASES, MAX_DURATION, MAX_STEP, SAMPLES

N_W = len(wm.WEAPON_STATES)

#: nominal state magnitudes for the integrator's scaling, by coordinate kind
_Q_SCALE = {"x": 1e-3, "y": 1e-3, "z": 1e-2, "roll": 1e-3, "pitch": 1e-3, "yaw": 1e-3, "recoil": 1e-2, "bolt": 0.1}
_QDOT_SCALE = {"x": 1e-2, "y": 1e-2, "z": 1e-2, "roll": 1e-2, "pitch": 1e-2, "yaw": 1e-2, "recoil": 0.5, "bolt": 5.0}


@dataclass
class CoupledModel:
    robot: robot_model.RobotModel
    weapon: wm.Weapon
    system: HybridSystem
    states: tuple
    x0: ca.Function                  # p -> initial state (static equilibrium, weapon ready)
    q_rest: np.ndarray               # rest state of the nominal design
    rest: dict                       # static equilibrium report (robot.static_equilibrium)
    signals: dict                    # phase -> Function (x, p) -> signal column
    signal_names: tuple
    round_phases: tuple
    duration_s: float
    p: ca.SX = None                  # the parameter symbols the expressions hold (design variables)
    #: Structure.signals, (x, p, c_kind) -> the signal column: what ``signals_along`` evaluates
    #: compiled (HybridSystem.compiled_outputs) where the system runs on compiled libraries
    signals_values: Optional[ca.Function] = None

    def schedule(self, rounds: int) -> list[str]:
        return list(self.round_phases) * rounds + ["settle"]

    def index(self, name: str) -> int:
        return self.states.index(name)


def static_carrier_load(rm: robot_model.RobotModel, mech) -> ca.SX:
    """Generalized force of the return spring holding the carrier against its front stop at rest
    (qdot = 0): with gravity and the supports, what the rest state balances."""
    return ca.substitute(carrier_load(rm, mech), rm.qdot, ca.DM.zeros(rm.n))


def carrier_load(rm: robot_model.RobotModel, mech) -> ca.SX:
    """Generalized force of the carrier's mechanism without the gas (return spring, front stop and
    rear buffer contacts with their damping, friction and the driven parts' resistance) at any
    carrier travel and velocity: about rest, its derivatives are the mechanism's stiffness and
    damping in the linearization (`check`)."""
    b = rm.index("bolt")
    return rm.generalized_force(0, mech_model.carrier_force(rm.q[b], rm.qdot[b], 0, mech))


#: the dissipative and elastic elements `check` linearizes at rest (with the robot's own)
LINEARIZED_MECHANISM = ("return spring", "front-stop contact (stiffness and its Hunt-Crossley damping)",
                        "rear buffer (open at rest)", "carrier friction (smoothed Coulomb: friction_N / "
                        "friction_speed_m_s as a viscous rate)", "driven parts' resistance")


#: robot model -> mechanism (repr) -> its rest state: `check` asks for one config's several times
_RESTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def rest_state(rm: robot_model.RobotModel, mech) -> dict:
    """The robot's static equilibrium with the weapon ready (robot.static_equilibrium; raises
    robot.CannotStand when there is none): the initial state of every transient. Computed once per
    robot model and mechanism (the dict is shared: not to be changed)."""
    by_mechanism = _RESTS.setdefault(rm, {})
    key = repr(mech)
    if key not in by_mechanism:
        by_mechanism[key] = robot_rest.static_equilibrium(rm, Q_extra=static_carrier_load(rm, mech))
    return by_mechanism[key]


@dataclass(frozen=True)
class PhaseSpec:
    """One phase of a ``Structure``: its functions of (x, p, c), c = [values, q_ref] (``Structure``)."""
    name: str
    kind: int                        # its weapon rates' index in Structure.kinds
    guard: ca.Function               # (x, p, c) -> [g, armed]
    transition: Optional[ca.Function]
    splits: tuple
    max_duration_s: float
    max_step_s: float
    samples: int
    passed: str


@dataclass(frozen=True)
class Structure:
    """What ``derive`` forms from the model's equations once per model structure: every function
    of the state x, the parameters p and c = [the model's values, q_ref] (q_ref: the quadratures'
    reference, the nominal rest state), the right-hand side and signals also of the weapon-rates
    kind (c_kind = [c, kind]). ``build`` binds c to a config's numbers (``bind``)."""
    states: tuple
    scales: tuple
    signal_names: tuple
    round_phases: tuple
    kinds: tuple
    rhs: ca.Function                 # (x, p, c_kind) -> dx/dt
    signals: ca.Function             # (x, p, c_kind) -> the signal column
    phases: tuple                    # PhaseSpec per phase of a round, then settle
    peaks: tuple                     # (name, Function (x, p, c), phases)
    n_c: int                         # len(c)
    implicit: Optional[tuple] = None  # the accelerations' implicit form (``Phase.implicit_values``)


def derive(robot: robot_model.RobotModel, weapon: wm.Weapon, p: ca.SX, c: ca.SX, *, duration_s: float,
           step_scale=1.0, interval_s=None, settle_max_step_s=2e-4, extra_peaks=(), quadratures=(),
           impulses=()) -> Structure:
    """The coupled hybrid system's expressions for ``robot`` and ``weapon`` whose numbers may be
    the symbols c (and p): Lagrange's equations (eq. 1, designopt.model.lagrange) with the weapon's
    forces per phase, qddot = M^-1 (Q - bias) (eq. 11), the guards and transitions of the cycle.
    The arguments are ``build``'s (``c``: SX, empty for a model whose values are numbers).

    Long: it assembles the weapon's cycle phase by phase (each phase's state, right-hand side,
    events and transition share the state layout built at its top); split, the layout would be
    passed to every piece.
    """
    rm = robot
    n = rm.n
    names = rm.coordinates
    states = (("t",) + wm.WEAPON_STATES + tuple(names) + tuple(f"{c}_dot" for c in names)
              + ("impulse_gas_x", "impulse_ground_x")
              + tuple(f"{c}_{kind}integral" for c in quadratures for kind in ("", "sq_"))
              + tuple(f"impulse_{s}" for s in impulses))
    # a quadrature's size: the coordinate's (or its square's) over the run
    scales = ((1e-2,) + wm.WEAPON_SCALES + tuple(_Q_SCALE.get(c, 1e-3) for c in names)
              + tuple(_QDOT_SCALE.get(c, 1e-2) for c in names) + (5.0, 5.0)
              + tuple(duration_s * _Q_SCALE.get(c, 1e-3) ** e for c in quadratures for e in (1, 2))
              + (5.0,) * len(impulses))   # a shot's impulses are q v0 + beta omega v0 ~ 6 N s
    # the state holds the robot's own q and qdot symbols: its expressions need no substitution
    t, w = ca.SX.sym("t"), ca.SX.sym("w", N_W)
    q, qdot = rm.q, rm.qdot
    x = ca.vertcat(t, w, q, qdot, ca.SX.sym("x_tail", len(states) - 1 - N_W - 2 * n))
    q_ref, kind = ca.SX.sym("q_ref", n), ca.SX.sym("weapon_phase")
    cc = ca.vertcat(c, q_ref)
    c_kind = ca.vertcat(cc, kind)

    b = rm.index("bolt")
    Fb, Fc = ca.SX.sym("F_barrel"), ca.SX.sym("F_carrier")
    mech = weapon.mechanism
    eom = rm.eom(rm.generalized_force(Fb, Fc), T_extra=driven_parts_energy(rm, mech))
    qddot = ca.solve(eom.M, eom.Q - eom.bias)
    # the ground's horizontal force on the robot along X0, for the momentum balance
    ground_x = ca.sum1(rm.wheel_shear[:, 0])
    robot_sig = {**rm.signals, "ground_force_x": ground_x}
    sig_names = tuple(robot_sig) + ("F_sum", "F_barrel", "F_carrier", "p_breech", "p_chamber", "F_front", "F_buffer")
    unknown = [s for s in impulses if s not in sig_names]
    if unknown:
        raise ValueError(f"impulses of unknown signals {unknown}; signals are {list(sig_names)}")

    order = wm.round_phases(weapon, fixed_interval=interval_s is not None)

    def rates_as(name):
        return "return" if name in ("lock", "wait", "settle") else name

    kinds = tuple(dict.fromkeys(rates_as(name) for name in order + ("settle",)))
    X, V = q[b], qdot[b]
    # the weapon's rates and forces of every kind, picked by ``kind``: one right-hand side for every
    # phase, so one library (the robot's equations, nearly all of its code, are the same in every
    # phase); bound to a kind's number, the others fold away (``bind``)
    parts = [wm.weapon_rates(k, t, w, X, V, weapon) for k in kinds]

    def pick(by_kind):
        return sum(ca.if_else(kind == i, ca.SX(v), 0) for i, v in enumerate(by_kind))

    dw, f = pick([dw for dw, _ in parts]), {key: pick([f[key] for _, f in parts]) for key in parts[0][1]}
    acc = ca.substitute(qddot, ca.vertcat(Fb, Fc), ca.vertcat(f["F_barrel"], f["F_carrier"]))
    integrands = [(q[names.index(c_)] - q_ref[names.index(c_)]) ** e for c_ in quadratures for e in (1, 2)]
    # the signals: the robot's, then F_sum (eq. 23, F_receiver), the gas force on the barrel (eq.
    # 24 in the bore, Bravin's law after), the net force on the carrier, the pressures, the front
    # stop (F_RPP, eq. 33) and rear buffer (F_RZP, eq. 32) contacts; F_sum in momentum form
    # (designopt.model.weapon) with the carrier's acceleration relative to the gun
    def rates(accelerations):   # dx/dt and the signals, with ``accelerations`` the robot's qddot
        F_sum = f["F_barrel"] - mech_model.group_momentum_rate(X, V, accelerations[b], mech)
        sig = dict(zip(sig_names, list(robot_sig.values()) + [F_sum, f["F_barrel"], f["F_carrier"], f["p_breech"],
                                                               f["p_chamber"], f["F_front"], f["F_buffer"]]))
        dx = ca.vertcat(1, dw, qdot, accelerations, -f["F_barrel"] * rm.barrel_direction[0], ground_x,
                        *integrands, *[sig[s_] for s_ in impulses])
        return dx, sig
    dx, sig = rates(acc)
    rhs = ca.Function("rhs_values", [x, p, c_kind], [dx])
    # dx/dt with the accelerations a free and eq. 11's residual M a - (Q - bias), which they zero
    a, forces = ca.SX.sym("a", n), ca.vertcat(f["F_barrel"], f["F_carrier"])
    residual = ca.mtimes(eom.M, a) - ca.substitute(eom.Q - eom.bias, ca.vertcat(Fb, Fc), forces)
    implicit = (ca.Function("rhs_implicit", [x, p, c_kind, a], [rates(a)[0], residual]),
                ca.Function("accelerations", [x, p, c_kind], [acc]))
    signals = ca.Function("signals_values", [x, p, c_kind], [ca.vertcat(*sig.values())])

    specs = []
    for name in order + ("settle",):
        if name == "settle":
            g, armed = duration_s - t, 1.0
        elif name == "wait":
            g, armed = wm.interval_guard(t, w, interval_s), 1.0
        else:
            g, armed = wm.guards(name, t, w, X, V, weapon)
        robot_x = x[1 + N_W:]
        if name == "bore_open":
            trans = ca.vertcat(t, wm.muzzle_transition(t, w, weapon), robot_x)
        elif name == "return" and name != order[-1]:
            trans = ca.vertcat(t, wm.battery_transition(t, w), robot_x)
        elif name == order[-1]:
            trans = ca.vertcat(t, wm.next_round_transition(t, w, weapon), robot_x)
        else:
            trans = None
        if name == "settle":
            # a time guard: the margin lets the search see it cross zero
            max_duration, max_step, samples = 1.02 * duration_s, settle_max_step_s, max(50, int(duration_s / 1e-3) // 10)
        else:
            max_duration = MAX_DURATION.get(name, interval_s)
            max_step, samples = MAX_STEP[name], SAMPLES[name]
        specs.append(PhaseSpec(
            name=name, kind=kinds.index(rates_as(name)),
            guard=ca.Function(f"guard_{name}", [x, p, cc], [g, armed]),
            transition=None if trans is None else ca.Function(f"jump_{name}", [x, p, cc], [trans]),
            splits=((ca.Function(f"burnout_{name}", [x, p, cc], [wm.burnout_guard(w, weapon)]),)
                    if name in BORE_PHASES else ()),
            max_duration_s=max_duration, max_step_s=max_step * step_scale, samples=samples,
            passed=(f"the burst ends after simulation.duration_s = {duration_s:g} s; set simulation.duration_s "
                    "longer than the burst (the time when the last round's carrier is back in battery)"
                    if name == "settle" else "")))

    all_phases = tuple(sp.name for sp in specs)
    peaks = [("bolt_v_max", ca.Function("V", [x, p, cc], [V]), ("bore_open", "rearward"))]
    for name in extra_peaks:
        # a coordinate, or a robot signal (e.g. a wheel load)
        value = q[names.index(name)] if name in names else robot_sig[name]
        peaks += [(f"{name}_max", ca.Function(f"{name}_up", [x, p, cc], [value]), all_phases),
                  (f"{name}_min", ca.Function(f"{name}_down", [x, p, cc], [-value]), all_phases)]
    return Structure(states, scales, sig_names, order, kinds, rhs, signals, tuple(specs), tuple(peaks), cc.numel(),
                     implicit)


def bind(fn: ca.Function, n_x: int, n_p: int, tail, name: Optional[str] = None) -> ca.Function:
    """``fn`` (x, p, c) with c fixed to the numbers ``tail``: a Function (x, p) whose expression
    has them folded in (SX evaluation with constants), as lean as one built from numbers."""
    x, p = ca.SX.sym("x", n_x), ca.SX.sym("p", n_p)
    return ca.Function(name or fn.name(), [x, p], fn.call([x, p, ca.DM(np.asarray(tail, dtype=float))]))


def build(robot: robot_model.RobotModel, weapon: wm.Weapon, p: ca.SX, *, duration_s: float,
          method="cvodes", rtol=1e-8, atol=1e-9, step_scale=1.0, interval_s=None,
          settle_max_step_s=2e-4, rest_guess=None, extra_peaks=(), quadratures=(), impulses=(),
          compile=False, values=None, derived: Optional[tuple] = None, library_values=True) -> CoupledModel:
    """Compile the coupled hybrid system (``robot`` and ``weapon`` may hold SX symbols of ``p``).

    ``rest_guess``: for a symbolic model, the static equilibrium of the nominal design
    (robot.static_equilibrium of a numeric model), from which the rest state is solved in p.
    ``extra_peaks``: coordinates or robot signals whose maximum (``<name>_max``) and minimum
    (``<name>_min``) over the whole run are located and differentiated (design metrics).
    ``quadratures``: coordinates whose time integrals of c and c^2 are appended as states.
    ``impulses``: force signals (``signal_names``, N) whose time integrals are appended as states
    ``impulse_<name>`` (N s): quadratures of the ODE, exact across the contact pulses.
    ``compile``: integrator DAEs compiled to C (``HybridSystem``'s ``compile``).
    ``values``: (robot, weapon, c, c values): the same model with the config's numeric values as
    the symbols c (besides p): its equations are derived from it, so that a compiled library is
    generated without a number of the config in it and serves every value, and bound to the
    values for everything else. ``derived``: instead of ``values``, (``derive`` of them with the same
    options, their values): a structure made once for every config of it (robot_run caches it).
    ``library_values``: False: the values bound only, the integrators on the bound right-hand sides
    (an interpreted run: as lean as one built from numbers).
    """
    rm = robot
    n = rm.n
    if derived is not None:
        structure, c_values = derived
    else:
        model_robot, model_weapon, c = (robot, weapon, ca.SX(0, 1)) if values is None else values[:3]
        structure = derive(model_robot, model_weapon, p, c, duration_s=duration_s, step_scale=step_scale,
                           interval_s=interval_s, settle_max_step_s=settle_max_step_s, extra_peaks=extra_peaks,
                           quadratures=quadratures, impulses=impulses)
        c_values = np.zeros(0) if values is None else values[3]
    c_values = np.asarray(c_values, dtype=float).ravel()
    n_tail = 2 * len(quadratures) + len(impulses)
    if rest_guess is None:
        rest = rest_state(rm, weapon.mechanism)
        q_rest = np.asarray(rest["q_rest"], dtype=float)
        x0 = ca.Function("x0", [p], [ca.vertcat(0, wm.initial_weapon_state(weapon), q_rest, np.zeros(n), 0, 0,
                                                np.zeros(n_tail))])
    else:
        # design parameters move the rest state: solve it as a CasADi rootfinder in p (its
        # derivative is the implicit-function one), from the rest of the nominal design
        rest = rest_guess
        q_rest = np.asarray(rest["q_rest"], dtype=float)
        eom_s = rm.eom(static_carrier_load(rm, weapon.mechanism))
        residual = ca.substitute(eom_s.K + eom_s.damping - eom_s.Q, rm.qdot, ca.DM.zeros(n))
        solve = ca.rootfinder("rest_state", "newton", ca.Function("static", [rm.q, p], [residual]),
                              {"abstol": 1e-9, "max_iter": 50})
        pm = ca.MX.sym("p", p.numel())
        w0 = ca.Function("w0", [p], [wm.initial_weapon_state(weapon)])
        x0 = ca.Function("x0", [pm], [ca.vertcat(0, w0(pm), solve(ca.DM(q_rest), pm), ca.DM.zeros(n), 0, 0,
                                                 ca.DM.zeros(n_tail))])
    # the values c of every function: the model's, then the quadratures' reference (the nominal rest)
    cc = np.concatenate([c_values, q_rest])
    if cc.size != structure.n_c:
        raise ValueError(f"{cc.size} values for a structure of {structure.n_c}")
    n_x, n_p = len(structure.states), p.numel()
    phases, signal_fns = [], {}
    for sp in structure.phases:
        guard = bind(sp.guard, n_x, n_p, cc)
        x_, p_ = guard.sx_in()
        g, armed = guard.call([x_, p_])
        phases.append(Phase(
            name=sp.name, rhs=bind(structure.rhs, n_x, n_p, np.append(cc, sp.kind), f"rhs_{sp.name}"),
            guard=ca.Function(f"guard_{sp.name}", [x_, p_], [g]),
            armed=ca.Function(f"armed_{sp.name}", [x_, p_], [armed]),
            transition=None if sp.transition is None else bind(sp.transition, n_x, n_p, cc),
            max_duration_s=sp.max_duration_s, max_step_s=sp.max_step_s, samples=sp.samples,
            rhs_values=structure.rhs, implicit_values=structure.implicit, values_tail=(float(sp.kind),),
            splits=tuple(bind(s_, n_x, n_p, cc) for s_ in sp.splits), passed=sp.passed))
        signal_fns[sp.name] = bind(structure.signals, n_x, n_p, np.append(cc, sp.kind), f"signals_{sp.name}")
    peaks = [Peak(name, bind(fn, n_x, n_p, cc), phases_) for name, fn, phases_ in structure.peaks]
    system = HybridSystem(phases, peaks, structure.scales, n_p, method=method, rtol=rtol, atol=atol,
                          state_names=structure.states, compile=compile,
                          values=cc if (values is not None or derived is not None) and library_values else None)
    return CoupledModel(rm, weapon, system, structure.states, x0, q_rest, rest, signal_fns, structure.signal_names,
                        structure.round_phases, duration_s, p, structure.signals)


def driven_parts_energy(robot: robot_model.RobotModel, mech) -> ca.SX:
    """Kinetic energy of the carrier's driven parts beyond the gun body's (their mass is in body 4).

    Blagonravov's reduced mass relative to the gun, (M(X) - m_5) V^2 / 2 (Section 2.1), and, with
    ``driven_parts_momentum: inertial``, the cross term of their momentum with the gun's motion,
    v_G . v_rel sum m_i K_i (designopt.model.mechanism.driven_momentum_ratio; v_G the velocity of
    the gun-body point at the carrier, v_rel the carrier's relative to it, world axes), so the
    parts carry the robot's motion and pass on theirs: without it a moving robot saw them as
    massless (issue 17).
    """
    X, V = robot.q[robot.index("bolt")], robot.qdot[robot.index("bolt")]
    T = 0.5 * (mech_model.reduced_mass(X, mech) - mech.carrier_mass_kg) * V ** 2
    if mech.driven_parts_momentum == "inertial":
        v_gun = robot.gun_point_jacobian_at_carrier @ robot.qdot
        v_rel = ca.jacobian(robot.carrier_point, robot.q) @ robot.qdot - v_gun
        T += mech_model.driven_momentum_ratio(X, mech) * ca.dot(v_gun, v_rel)
    return T


def signals_along(model: CoupledModel, traj, p) -> np.ndarray:
    """The signals (``signal_names``) at every sample of ``traj`` (a Trajectory or OutputRows), each
    with its segment's phase: by the compiled library where the model runs on value-independent
    ones (``HybridSystem.compiled_outputs``; the paper burst's 9.5k history rows took 0.76 s
    interpreted, 0.17 s compiled, equal to 5e-16 of each signal's largest value), else the SX
    functions bound to the model's values (``signals``)."""
    system = model.system
    compiled = system.compiled_outputs(model.signals_values) if model.signals_values is not None else None
    out = np.zeros((len(model.signal_names), traj.t.size))
    for k, seg in enumerate(traj.segments):
        cols = np.nonzero(traj.phase_index == k)[0]
        if not cols.size:
            continue
        if compiled is not None:
            c_kind = np.concatenate([system.values, system.phases[seg.phase].values_tail])
            out[:, cols] = np.asarray(compiled.map(cols.size)(traj.x[:, cols], p, c_kind))
        else:
            out[:, cols] = np.asarray(model.signals[seg.phase].map(cols.size)(traj.x[:, cols], p))
    return out
