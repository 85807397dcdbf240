"""The reference of a collocation pass: the full coupled simulation at a design, re-integrated
densely, the weapon's motion and forces along it, and the collocation mesh refined at its events."""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.schema import with_values
from designopt.simulation.robot_run import simulate

#: re-integration of the reference: tolerances on the states scaled by their nominal sizes
_REINTEGRATION = {"reltol": 1e-10, "abstol": 1e-10, "max_num_steps": 1_000_000}
#: the gas after-effect counts as over when F_barrel has decayed to this fraction of its exit value
_AFTER_EFFECT_END = 1e-3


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
