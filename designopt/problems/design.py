"""Robot metrics as exactly differentiable functions of design parameters (for IPOPT design).

``DesignModel.build(cfg, paths)`` replaces the values at config key paths (robot, ground or
weapon) by CasADi symbols, builds the coupled robot-weapon model on them, and solves the rest
state as a rootfinder in the parameters. ``metric_function(rounds)`` is then a CasADi Function
theta -> metrics whose Jacobian is exact: event times by the implicit-function theorem, peaks by
the envelope theorem (each extremum is located by Newton's method on its rate, then differentiated
at fixed time), the rest state by the implicit-function theorem (designopt.engine.hybrid).

Peaks are measured from the design's own rest state: |pitch - pitch_rest| peaks at the larger of
the maximum above and the minimum below it; both candidates are returned (``*_above`` and
``*_below``) so that a design problem takes the peak as an epigraph variable over them, never as
a non-smooth max inside the objective. RMS deviations from rest come from quadrature states
(designopt.model.coupled ``quadratures``), static sinkages from the rest state (eq. 19's series
law: the ground part of a wheel's deflection is (load / k_z)^(2/3)), natural frequencies from the
linearization at rest (``natural_frequency_function``, eigenvalue derivatives). Each round's
impact on the target and the group's mean radius come from the states at the projectile exits
by the flat-fire geometry of designopt.model.dispersion (the same code `simulate` uses). On an
elastic mount, the recoil at rest (the sag along the bore from the mount's free position, where
its stops are measured from) and the recoil's deviation from rest at each next round's ignition.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.design_terms import COMPRESSIONS, TERMS
from designopt.engine.hybrid import ExactJacobianCallback, HybridFunction, compiles
from designopt.model import coupled, dispersion
from designopt.model import robot as robot_model
from designopt.simulation.robot_run import build_robot_model, model_structure
from designopt.simulation.weapon_run import firing_interval
from designopt.symbolic import symbolic_config

#: the DOFs whose extremes and RMS the design metrics always track
TRACKED = ("x", "pitch")
#: the coordinates whose RMS deviation from rest the design metrics give (quadrature states)
RMS_SIGNALS = tuple(dict.fromkeys(TRACKED + tuple(s for t in TERMS.values() if t.kind == "rms" for s in t.signals)))
#: signals whose minima the design metrics track (no lift-off)
WHEEL_LOADS = tuple(f"{w}_load" for w in robot_model.WHEELS)


def used_terms(cfg: Config) -> list[str]:
    """The terms a config's study uses: design.weights' positive ones, then pareto.objectives."""
    weighted = [t for t, w in cfg.design.weights.items() if w > 0] if cfg.design is not None else []
    traded = [t for t in (cfg.pareto.objectives if cfg.pareto is not None else ()) if t not in weighted]
    return weighted + traded


@dataclass
class DesignModel:
    cfg: Config
    paths: tuple
    theta: np.ndarray
    model: coupled.CoupledModel
    #: coordinates and signals with ``*_above`` / ``*_below`` peak metrics
    extremes: tuple
    #: suspension units with a droop stop (a hub mass): ``{unit}_compression_min_m`` metrics
    droop: tuple = ()

    @classmethod
    def build(cls, cfg: Config, paths, *, metrics: bool = True):
        """The symbolic coupled model; recoil peaks when the mount is elastic, suspension peaks
        when the design limits their travel, and the peaks of every term the study uses.
        ``metrics`` False: without the peaks and quadratures the design metrics need (a model for
        trajectories only, e.g. trace fitting)."""
        # the nominal design's rest state (robot.CannotStand if it has none), whence the rest state is
        # solved in p: the robot's equations only, not a whole coupled model (its phases, integrators)
        nominal_rest = coupled.rest_state(build_robot_model(cfg), cfg.weapon.mechanism)
        cfg_sym, p, theta = symbolic_config(cfg, list(paths), file="design")
        rm = build_robot_model(cfg_sym)   # built anew: it holds the symbols p
        # the peaks every design tracks, then the signals of the peak terms the design uses
        extremes = TRACKED + (("recoil",) if "recoil" in rm.coordinates else ())
        if cfg.design is not None and cfg.design.constraints.suspension_travel_max_m is not None:
            extremes += COMPRESSIONS
        for term in used_terms(cfg):
            if TERMS[term].kind == "peak":
                extremes += tuple(s for s in TERMS[term].signals if s not in extremes)
        # units with a hub mass have a droop stop at their free length: their least compression is
        # tracked (located minima, not on the peak grid) for the constraint that it never engages
        droop = tuple(c for c, u in zip(COMPRESSIONS, (cfg.robot.suspension.front,) * 2 + (cfg.robot.suspension.rear,))
                      if u.hub_mass_kg is not None)
        integ = cfg.integration
        compile_ = compiles(integ.compile, many=True)
        opts = dict(duration_s=cfg.simulation.duration_s, step_scale=integ.max_step_scale,
                    interval_s=firing_interval(cfg), quadratures=RMS_SIGNALS if metrics else (),
                    extra_peaks=(extremes + WHEEL_LOADS + tuple(c for c in droop if c not in extremes)
                                 if metrics else ()))
        # derived once per structure (every scenario of a robust design, every start, Pareto point)
        model = coupled.build(rm, cfg_sym.weapon, p, method=integ.method, rtol=integ.rtol, atol=integ.atol,
                              rest_guess=nominal_rest, compile=compile_,
                              derived=model_structure(cfg, p, cfg_sym, exclude=paths, **opts),
                              library_values=bool(compile_), **opts)
        return cls(cfg, tuple(paths), theta, model, extremes, droop if metrics else ())

    def metric_names(self, rounds: int, samples: int = 0) -> list[str]:
        """The outputs of ``metric_function(rounds)``; with ``samples`` sample times, then each
        extreme's deviation from rest at each of them (``{d}_at_{i}``, the peak grid)."""
        names = [f"{d}_{side}" for d in self.extremes for side in ("above", "below")]
        names += [f"{d}_rms" for d in RMS_SIGNALS]
        names += [f"{w}_min_N" for w in WHEEL_LOADS]
        names += [f"{c}_min_m" for c in self.droop]
        names += [f"{w}_sinkage_m" for w in robot_model.WHEELS]
        names += [f"muzzle_elevation_error_rad_{k}" for k in range(rounds)]
        names += [f"muzzle_azimuth_error_rad_{k}" for k in range(rounds)]
        names += [f"muzzle_haversine_{k}" for k in range(rounds)]   # hav of the pointing error (dispersion)
        names += dispersion_names(rounds)
        if "recoil" in self.extremes:   # the mount from its free position (its stops) and back before each round
            names += ["recoil_rest_m"] + [f"recoil_at_next_round_m_{k}" for k in range(rounds - 1)]
        names += [f"{d}_at_{i}" for d in self.extremes for i in range(samples)]
        return names

    @staticmethod
    def peak_grid(duration_s: float, interval_s: float) -> np.ndarray:
        """The peak grid's times (s): every multiple of ``interval_s`` inside the run (0, duration)."""
        n = math.ceil(duration_s / interval_s * (1 - 1e-12)) - 1
        return interval_s * np.arange(1, max(n, 0) + 1)

    def _rest(self, p):
        model, rm = self.model, self.model.robot
        q0 = model.index(rm.coordinates[0])
        return model.x0(p)[q0:q0 + rm.n]

    def metric_function(self, rounds: int, sample_times=None) -> HybridFunction:
        """theta -> metric_names(rounds, len(sample_times)) as a CasADi Function with an exact
        Jacobian. ``sample_times`` (s, ascending; ``peak_grid``): each extreme's deviation from
        rest at those times too, the states there reached through the graph (HybridSystem.graph's
        x_samples), so each is a smooth function of the design between events."""
        model = self.model
        rm = model.robot
        rest_loads = ca.Function("rest_loads", [rm.q, rm.qdot, model.p], [rm.wheel_load, rm.ground.k_z])
        sig = model.signals["settle"]  # robot signals are the same expressions in every phase

        exit_fns: dict[int, ca.Function] = {}   # rounds -> exit_rows_function

        def outputs(x_ends, x_peaks, t_events, p, traj, x_samples=None):
            rest = self._rest(p)
            rest_signals = sig(ca.vertcat(model.x0(p)), p)
            out, on_grid, grid_signals = [], [], None
            for d in self.extremes:
                if d in rm.coordinates:
                    row, r = model.index(d), rest[rm.index(d)]
                    at = lambda x, row=row: x[row]   # noqa: E731
                else:
                    row = model.signal_names.index(d)
                    r = rest_signals[row]
                    at = lambda x, row=row: sig(x, p)[row]   # noqa: E731
                above = [at(x_peaks[:, j]) for j, pk in enumerate(traj.peaks) if pk.name == f"{d}_max"]
                below = [at(x_peaks[:, j]) for j, pk in enumerate(traj.peaks) if pk.name == f"{d}_min"]
                out.append(ca.mmax(ca.vertcat(*above)) - r)
                out.append(r - ca.mmin(ca.vertcat(*below)))
                if x_samples is not None and x_samples.shape[1]:
                    # one matrix operation over the grid, not an expression per grid time (a graph is
                    # built for every new event structure: 599 slices cost 0.3 s of each)
                    if d not in rm.coordinates and grid_signals is None:
                        grid_signals = sig.map(x_samples.shape[1])(x_samples, p)
                    on_grid.append((x_samples if d in rm.coordinates else grid_signals)[row, :].T - r)
            end = x_ends[:, -1]
            duration = end[model.index("t")]
            for d in RMS_SIGNALS:
                # int (c - r)^2 from the integrals of d = c - c_ref (coupled.build's quadratures)
                shift = rest[rm.index(d)] - model.q_rest[rm.index(d)]
                s1, s2 = end[model.index(f"{d}_integral")], end[model.index(f"{d}_sq_integral")]
                out.append(ca.sqrt(ca.fmax(s2 - 2 * shift * s1 + shift ** 2 * duration, 0) / duration))
            for w in WHEEL_LOADS + self.droop:   # least wheel loads; least unit compressions (droop stops)
                row = model.signal_names.index(w)
                lows = [j for j, pk in enumerate(traj.peaks) if pk.name == f"{w}_min"]
                out.append(ca.mmin(ca.vertcat(*[sig(x_peaks[:, j], p)[row] for j in lows])))
            loads, k_z = rest_loads(rest, ca.DM.zeros(rm.n), p)
            out.append((ca.fmax(loads, 0) / k_z) ** (2 / 3))
            exits = traj.phase_ends("bore_open")
            if len(exits) not in exit_fns:
                exit_fns[len(exits)] = exit_rows_function(model, self.cfg, len(exits))
            exit_rows = exit_fns[len(exits)](x_ends[:, exits], rest, p)
            mount = []
            if "recoil" in self.extremes:
                row, r = model.index("recoil"), rest[rm.index("recoil")]
                # the state at each next ignition: the end of a round's last phase (its lock or wait)
                mount = [r] + [x_ends[row, k] - r for k in traj.phase_ends(model.round_phases[-1])[:rounds - 1]]
            return ca.vertcat(*out, exit_rows, *mount, *on_grid)

        n = 0 if sample_times is None else len(sample_times)
        return HybridFunction("design_metrics", model.system, model.x0, model.schedule(rounds), outputs,
                              len(self.metric_names(rounds, n)), sample_times=sample_times)

    def natural_frequency_function(self) -> "NaturalFrequencies":
        """theta -> natural frequencies (Hz, ascending) of the robot at its rest state with the
        carrier held (the bolt's row and column removed), with their exact Jacobian."""
        model, rm = self.model, self.model.robot
        keep = [i for i, c in enumerate(rm.coordinates) if c != "bolt"]
        eom = rm.eom()
        force = ca.substitute(eom.bias - eom.Q, rm.qdot, ca.DM.zeros(rm.n))
        M = ca.substitute(eom.M, rm.qdot, ca.DM.zeros(rm.n))[keep, keep]
        K = ca.jacobian(force, rm.q)[keep, keep]
        mk = ca.Function("mk", [rm.q, model.p], [ca.vec(M), ca.vec(K)])
        pm = ca.MX.sym("p", model.p.numel())
        m_vec, k_vec = mk(self._rest(pm), pm)
        values = ca.Function("mk_theta", [pm], [m_vec, k_vec])
        jacobians = ca.Function("mk_theta_jac", [pm], [ca.jacobian(m_vec, pm), ca.jacobian(k_vec, pm)])
        return NaturalFrequencies("natural_frequencies", values, jacobians, len(keep))


def exit_rows_function(model: coupled.CoupledModel, cfg: Config, n: int) -> ca.Function:
    """(the states at n rounds' muzzle exits, as columns; the rest coordinates; p) -> each round's
    elevation and azimuth error (rad), pointing haversine, impact (H, V) on the target (m), then the
    group's mean radius (m; none for one round; designopt.model.dispersion): the design metrics at
    the exits as one SX Function, which every graph calls. (Their scalar algebra as MX nodes was
    rebuilt, and differentiated, with every graph: a quarter of a flagship graph's rebuild.)"""
    rm = model.robot
    q0, v0 = model.index(rm.coordinates[0]), model.index("projectile_velocity")
    direction = ca.Function("e", [rm.q], [rm.barrel_direction])
    kinematics = dispersion.muzzle_kinematics(rm, model.p)   # the geometry may be a design parameter

    def angles(e):
        return ca.asin(e[2]), ca.atan2(e[1], e[0])
    xs, rest, p = ca.SX.sym("x_exits", model.system.n_x, n), ca.SX.sym("rest", rm.n), ca.SX.sym("p", model.p.numel())
    e0 = direction(rest)
    el0, az0 = angles(e0)
    es = [direction(xs[q0:q0 + rm.n, k]) for k in range(n)]
    exits = [(xs[q0:q0 + rm.n, k], xs[q0 + rm.n:q0 + 2 * rm.n, k], xs[v0, k]) for k in range(n)]
    points = dispersion.burst_impacts(kinematics, rest, exits, cfg.target.range_m, cfg.robot.gravity_m_s2, p)
    rows = ([angles(e)[0] - el0 for e in es] + [angles(e)[1] - az0 for e in es]
            + [dispersion.pointing_haversine(e, e0) for e in es] + [pt[0] for pt in points]
            + [pt[1] for pt in points] + ([dispersion.mean_radius(points)] if n > 1 else []))
    return ca.Function(f"exit_rows_{n}", [xs, rest, p], [ca.vertcat(*rows)])


def dispersion_names(rounds: int) -> list[str]:
    """The dispersion outputs of ``metric_function``: each round's impact offsets from the aim point
    (m, horizontal + left, vertical + up; designopt.model.dispersion) and, for a burst, the group's
    mean radius (m; a single round has none: it is 0 for every design)."""
    radius = ["dispersion_mean_radius_m"] if rounds > 1 else []
    return ([f"dispersion_horizontal_m_{k}" for k in range(rounds)]
            + [f"dispersion_vertical_m_{k}" for k in range(rounds)] + radius)


class NaturalFrequencies(ExactJacobianCallback):
    """theta -> f_i = sqrt(lambda_i) / (2 pi), lambda_i of K phi = lambda M phi (ascending): eq. (11)
    linearized at the rest state, M the mass matrix, K = d(bias - Q)/dq (as robot.linear_modes).

    With mass-normalized shapes, d lambda_i = phi_i^T (dK - lambda_i dM) phi_i (simple
    eigenvalues); M and K and their theta-derivatives come from CasADi (through the rest state's
    rootfinder), the eigenproblem from NumPy (the symmetric problem by M's Cholesky factor).
    """

    def __init__(self, name, values: ca.Function, jacobians: ca.Function, n: int):
        ca.Callback.__init__(self)
        self.values, self.jacobians, self.n = values, jacobians, n
        self.n_p, self.n_out = values.size1_in(0), n
        self.construct(name, {})

    def _modes(self, theta):
        m_vec, k_vec = (np.asarray(v).ravel() for v in self.values(theta))
        M = m_vec.reshape(self.n, self.n, order="F")
        K = k_vec.reshape(self.n, self.n, order="F")
        L_inv = np.linalg.inv(np.linalg.cholesky(0.5 * (M + M.T)))
        lam, y = np.linalg.eigh(L_inv @ (0.5 * (K + K.T)) @ L_inv.T)
        return np.clip(lam, 0, None), L_inv.T @ y

    def eval(self, arg):
        lam, _ = self._modes(np.asarray(arg[0]).ravel())
        return [np.sqrt(lam) / (2 * np.pi)]

    def jacobian_at(self, theta):
        theta = np.asarray(theta, dtype=float).ravel()
        lam, phi = self._modes(theta)
        dM, dK = (np.asarray(v) for v in self.jacobians(theta))
        out = np.zeros((self.n, self.n_p))
        for j in range(self.n_p):
            dMj = dM[:, j].reshape(self.n, self.n, order="F")
            dKj = 0.5 * (dK[:, j].reshape(self.n, self.n, order="F") + dK[:, j].reshape(self.n, self.n, order="F").T)
            for i in range(self.n):
                dlam = phi[:, i] @ (dKj - lam[i] * dMj) @ phi[:, i]
                out[i, j] = dlam / (4 * np.pi * math.sqrt(max(lam[i], 1e-30)))
        return out
