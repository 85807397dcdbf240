"""The robot at rest and about it: the static equilibrium (eqs. 11 with qddot = qdot = 0, every
wheel loaded, units and mount within travel) and the linear modes (natural frequencies, shapes and
damping ratios of the model linearized at rest)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from designopt.errors import CannotStand
from designopt.model.robot import RobotModel
from designopt.model.robot_params import UNITS, WHEELS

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

    Long: the Levenberg-Marquardt iteration and, on the solution, the checks that the robot can
    stand (each with its own message), which read the same intermediate loads and deflections.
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
