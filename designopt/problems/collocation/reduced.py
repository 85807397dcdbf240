"""The reduced robot: the robot's equations of motion with the weapon's internal motion and
forces given as functions of time (the reference), for the collocation transcription."""
from __future__ import annotations

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.model import coupled
from designopt.simulation.robot_run import build_robot_model
from designopt.symbolic import symbolic_config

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
