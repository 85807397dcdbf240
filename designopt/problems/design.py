"""Robot metrics as exactly differentiable functions of design parameters (for IPOPT design).

``DesignModel.build(cfg, paths)`` replaces the values at config key paths (robot, ground or
weapon) by CasADi symbols, builds the coupled robot-weapon model on them, and solves the rest
state as a rootfinder in the parameters. ``metric_function(names)`` is then a CasADi Function
theta -> metrics whose Jacobian is exact: event times by the implicit-function theorem, peaks by
the envelope theorem (each extremum is located by Newton's method on its rate, then differentiated
at fixed time), the rest state by the implicit-function theorem (designopt.hybrid).

Peaks are measured from the design's own rest state: |pitch - pitch_rest| peaks at the larger of
the maximum above and the minimum below it; both candidates are returned (``*_above`` and
``*_below``) so that a design problem takes the peak as an epigraph variable over them, never as
a non-smooth max inside the objective.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.hybrid import HybridFunction
from designopt.model import coupled
from designopt.model import robot as robot_model
from designopt.symbolic import symbolic_config

#: the DOFs whose extremes the design metrics track
TRACKED = ("x", "pitch")
#: signals whose minima the design metrics track (no lift-off)
WHEEL_LOADS = tuple(f"{w}_load" for w in robot_model.WHEELS)


@dataclass
class DesignModel:
    cfg: Config
    paths: tuple
    theta: np.ndarray
    model: coupled.CoupledModel

    @classmethod
    def build(cls, cfg: Config, paths):
        from designopt.robot_run import build_robot_model
        nominal = coupled.build(build_robot_model(cfg), cfg.weapon, ca.SX.sym("p", 0),
                                duration_s=cfg.simulation.duration_s)  # checks that the robot stands
        cfg_sym, p, theta = symbolic_config(cfg, list(paths), file="design")
        rm = robot_model.build_robot(cfg_sym.robot, cfg_sym.ground, azimuth_rad=math.radians(cfg.aim.azimuth_deg),
                                     elevation_rad=math.radians(cfg.aim.elevation_deg))
        integ = cfg.integration
        model = coupled.build(rm, cfg_sym.weapon, p, duration_s=cfg.simulation.duration_s, method=integ.method,
                              rtol=integ.rtol, atol=integ.atol, step_scale=integ.max_step_scale,
                              rest_guess=nominal.rest, extra_peaks=TRACKED + WHEEL_LOADS, compile=integ.compile)
        return cls(cfg, tuple(paths), theta, model)

    def metric_names(self, rounds: int) -> list[str]:
        names = [f"{d}_{side}" for d in TRACKED for side in ("above", "below")]
        names += [f"{w}_min_N" for w in WHEEL_LOADS]
        names += [f"muzzle_elevation_error_rad_{k}" for k in range(rounds)]
        names += [f"muzzle_azimuth_error_rad_{k}" for k in range(rounds)]
        return names

    def metric_function(self, rounds: int) -> HybridFunction:
        """theta -> metric_names(rounds) as a CasADi Function with an exact Jacobian."""
        model = self.model
        rm = model.robot
        q0 = model.index(rm.coordinates[0])
        direction = ca.Function("e", [rm.q], [rm.barrel_direction])

        def angles(e):
            return ca.asin(e[2]), ca.atan2(e[1], e[0])

        def outputs(x_ends, x_peaks, t_events, p, traj):
            x0 = model.x0(p)
            rest = x0[q0:q0 + rm.n]
            el0, az0 = angles(direction(rest))
            out = []
            for d in TRACKED:
                row, r = model.index(d), rest[rm.index(d)]
                above = [j for j, pk in enumerate(traj.peaks) if pk.name == f"{d}_max"]
                below = [j for j, pk in enumerate(traj.peaks) if pk.name == f"{d}_min"]
                out.append(ca.mmax(ca.vertcat(*[x_peaks[row, j] for j in above])) - r)
                out.append(r - ca.mmin(ca.vertcat(*[x_peaks[row, j] for j in below])))
            sig = model.signals["settle"]  # robot signals are the same expressions in every phase
            for w in WHEEL_LOADS:
                row = model.signal_names.index(w)
                lows = [j for j, pk in enumerate(traj.peaks) if pk.name == f"{w}_min"]
                out.append(ca.mmin(ca.vertcat(*[sig(x_peaks[:, j], p)[row] for j in lows])))
            exits = traj.phase_ends("bore_open")
            el = [angles(direction(x_ends[q0:q0 + rm.n, k]))[0] - el0 for k in exits]
            az = [angles(direction(x_ends[q0:q0 + rm.n, k]))[1] - az0 for k in exits]
            return ca.vertcat(*out, *el, *az)

        return HybridFunction("design_metrics", model.system, model.x0, model.schedule(rounds), outputs,
                              len(self.metric_names(rounds)))
