"""`designopt weapon`: the firing cycle on a rigid mount, its metrics, time histories and plots."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.engine.hybrid import HybridFunction, OutputRows, Trajectory, compiles
from designopt.model import ballistics as ib_model
from designopt.model import rigid_mount as rm
from designopt.symbolic import symbolic_config

#: the paper's model values (shared/paper/NOTES.md, headline table): the calibration's targets
PAPER_VALUES = {"p_max_Pa": 347.11e6, "v_muzzle_m_s": 865.93, "t_cycle_s": 0.0685,
                "bolt_v_max_m_s": 6.286, "bolt_stroke_m": 0.1127}
#: what the paper measured or quotes (same table): test-barrel pressure, manufacturer's muzzle
#: velocity, 850 rounds/min (+-100: 0.0632-0.0800 s), the high-speed camera's carrier velocity and travel
PAPER_MEASURED = {"p_max_Pa": 350e6, "v_muzzle_m_s": 870.0, "t_cycle_s": 60.0 / 850.0,
                  "bolt_v_max_m_s": 6.45, "bolt_stroke_m": 0.1132}

#: per-round metrics, in summary order, with units
ROUND_METRICS = (
    ("p_max_Pa", "Pa", "maximum space-mean bore pressure"),
    ("p_breech_max_Pa", "Pa", "maximum breech pressure (Lagrange gradient)"),
    ("v_muzzle_m_s", "m/s", "projectile velocity at the muzzle"),
    ("t_in_bore_s", "s", "time from shot start to shot exit"),
    ("p_muzzle_Pa", "Pa", "space-mean bore pressure at shot exit"),
    ("p_muzzle_breech_Pa", "Pa", "breech pressure at shot exit (p_00 of eq. 27)"),
    ("bravin_b_1_s", "1/s", "Bravin coefficient b of the after-effect"),
    ("after_effect_s", "s", "after-effect duration tau (eq. 28)"),
    ("impulse_in_bore_Ns", "N s", "gas impulse on the barrel in the bore, I_01 (eq. 26)"),
    ("impulse_after_effect_Ns", "N s", "after-effect impulse I_02 (eq. 27, to tau)"),
    ("p_chamber_max_Pa", "Pa", "maximum gas-chamber pressure"),
    ("t_cycle_s", "s", "firing cycle: ignition to the next ignition (battery + lock time)"),
    ("rate_rpm", "1/min", "cyclic rate 60 / t_cycle"),
    ("bolt_v_max_m_s", "m/s", "maximum carrier velocity"),
    ("bolt_stroke_m", "m", "maximum carrier rearward travel"),
    ("impulse_recoil_Ns", "N s", "integral of F_sum (eq. 23, momentum form) over the cycle: the momentum the "
                                  "weapon gives its mount"),
    ("impulse_barrel_Ns", "N s", "integral of the gas force on the barrel (eq. 24, Bravin's law after) over the cycle"),
)


def firing_interval(cfg: Config) -> Optional[float]:
    """The fixed interval between rounds (s), None when each round fires as the carrier locks."""
    return cfg.firing.interval_s if cfg.firing.mode == "fixed_interval" else None


@dataclass
class WeaponModel:
    """The compiled rigid-mount system plus the metric graph for ``paths`` as free parameters."""

    cfg: Config
    mount: rm.RigidMount
    paths: tuple
    theta: np.ndarray
    p: ca.SX

    @classmethod
    def build(cls, cfg: Config, paths=()):
        cfg_sym, p, theta = symbolic_config(cfg, list(paths), prefix="weapon.")
        integ = cfg.integration
        interval = firing_interval(cfg)
        # the weapon's libraries hold its values (rigid_mount.build): a cached one would rarely match
        compile_ = compiles(integ.compile, many=bool(paths)) is True
        mount = rm.build(cfg_sym.weapon, p, method=integ.method, rtol=integ.rtol, atol=integ.atol,
                         step_scale=integ.max_step_scale, interval_s=interval, compile=compile_)
        return cls(cfg, mount, tuple(paths), theta, p)

    def schedule(self, rounds: int):
        return self.mount.schedule(rounds)

    def simulate(self, rounds: int, theta=None) -> Trajectory:
        theta = self.theta if theta is None else np.asarray(theta, dtype=float)
        x0 = np.asarray(self.mount.x0(theta)).ravel()
        return self.mount.system.simulate(x0, theta, self.schedule(rounds))

    def metrics(self, x_ends, x_peaks, t_events, p, traj: Trajectory, round_index: int = 0) -> dict:
        """Per-round metrics as CasADi expressions of the graph outputs (DM or MX alike)."""
        ib = self.mount.weapon.ballistics
        ae = self.mount.weapon.after_effect
        phases = list(self.mount.round_phases)
        seg = {name: traj.phase_ends(name)[round_index] for name in phases}
        last = seg[phases[-1]]
        first = traj.phase_ends(phases[-1])[round_index - 1] + 1 if round_index > 0 else 0
        peak = {pk.name: j for j, pk in enumerate(traj.peaks) if first <= pk.segment <= last}
        I = rm.STATES.index
        x_start = x_ends[:, first - 1] if first > 0 else self.mount.x0(p)
        t_start = x_start[0]
        bore_fn = self.mount.signals["bore_open"]
        at_exit = x_ends[:, seg["bore_open"]]
        exit_signals = bore_fn(at_exit, p)
        p_peak = x_peaks[:, peak["p_max"]]
        shot_start = t_events[seg["pre_start"]] if "pre_start" in seg else t_start
        b = at_exit[I("bravin_b")]
        p00 = at_exit[I("exit_breech_pressure")]
        tau = ib_model.after_effect_duration(p00, b, ae)
        i01 = at_exit[I("impulse_barrel")] - x_start[I("impulse_barrel")]
        t_cycle = t_events[last] - t_start
        return {
            "p_max_Pa": bore_fn(p_peak, p)[0],
            "p_breech_max_Pa": bore_fn(p_peak, p)[1],
            "v_muzzle_m_s": at_exit[I("projectile_velocity")],
            "t_in_bore_s": t_events[seg["bore_open"]] - shot_start,
            "p_muzzle_Pa": exit_signals[0],
            "p_muzzle_breech_Pa": p00,
            "bravin_b_1_s": b,
            "after_effect_s": tau,
            "impulse_in_bore_Ns": i01,
            "impulse_after_effect_Ns": ib_model.after_effect_impulse(p00, b, tau, ib),
            "p_chamber_max_Pa": self._p_chamber(x_peaks[:, peak["p_chamber_max"]], p),
            "t_cycle_s": t_cycle,
            "rate_rpm": 60 / t_cycle,
            "bolt_v_max_m_s": x_peaks[I("carrier_velocity"), peak["bolt_v_max"]],
            "bolt_stroke_m": x_ends[I("carrier_travel"), seg["rearward"]],
            "impulse_recoil_Ns": x_ends[I("impulse_receiver"), last] - x_start[I("impulse_receiver")],
            "impulse_barrel_Ns": x_ends[I("impulse_barrel"), last] - x_start[I("impulse_barrel")],
        }

    def _p_chamber(self, x, p):
        return self.mount.signals["rearward"](x, p)[2]

    def numeric_metrics(self, traj: Trajectory, rounds: int) -> list[dict]:
        out = []
        for r in range(rounds):
            m = self.metrics(ca.DM(traj.x_ends()), ca.DM(traj.x_peaks()), ca.DM(traj.event_times()),
                             ca.DM(self.theta), traj, r)
            out.append({k: float(v) for k, v in m.items()})
        return out

    def metric_function(self, names, rounds: int = 1) -> HybridFunction:
        """theta -> [metric names of round 1] as a CasADi Function with an exact Jacobian."""
        def outputs(x_ends, x_peaks, t_events, p, traj):
            m = self.metrics(x_ends, x_peaks, t_events, p, traj, 0)
            return ca.vertcat(*[m[n] for n in names])
        return HybridFunction("weapon_metrics", self.mount.system, self.mount.x0, self.schedule(rounds),
                              outputs, len(names))


def energy_balance(model: WeaponModel, traj: Trajectory) -> float:
    """Relative residual of the in-bore energy balance at shot exit (first round).

    Released f omega psi / (k - 1) against the gas internal energy p (W_psi + S l) / (k - 1) plus the
    work S int p v dt done on the projectile (which Resal's equation books as phi q v^2 / 2).
    """
    ib = model.mount.weapon.ballistics
    x = traj.x_ends()[:, traj.phase_ends("bore_open")[0]]
    I = rm.STATES.index
    z, v, l = x[I("burnt_thickness")], x[I("projectile_velocity")], x[I("projectile_travel")]
    released = float(ib_model.released_energy(z, ib))
    internal = float(ib_model.gas_internal_energy(z, v, l, ib))
    work = x[I("work_on_projectile")]
    return (internal + work - released) / released


def output_rows(model: WeaponModel, traj: Trajectory) -> OutputRows:
    """The rows of history.csv (HybridSystem.output_rows): the numeric pass's samples, every event as
    the states just before and after it, every located extremum, and samples added until the
    trapezoid over the rows reproduces, over every phase, the quadrature impulses of F_sum (eq. 23)
    and of the gas force on the barrel: so the contact pulses in F_sum, the front stop's and the
    buffer's (eqs. 32-33), are resolved, and with them the carrier's velocity change."""
    I = rm.STATES.index
    return model.mount.system.output_rows(traj, model.theta, [I("impulse_receiver"), I("impulse_barrel")])


def time_history(model: WeaponModel, traj: Trajectory, rows: OutputRows | None = None):
    """(header, table, signals) of history.csv, one line per row of ``rows`` (``output_rows``, made
    when not given): time, every state (the impulses are its quadratures), the force and pressure
    signals, each evaluated with its row's phase, and what the row is (``row_kind``: 0 a sample, 1
    the state at an event before its transition, 2 the state after it, 3 a located extremum;
    ``segment``: the phase visit, as in events.csv), with units."""
    units = {"t": "s", "burnt_thickness": "-", "projectile_velocity": "m/s", "projectile_travel": "m", "gas_mass": "kg",
             "gas_energy": "J", "exit_breech_pressure": "Pa", "bravin_b": "1/s", "exit_time": "s",
             "exit_port_pressure": "Pa", "exit_gas_RT": "J/kg", "round_start_time": "s", "battery_time": "s", "carrier_travel": "m",
             "carrier_velocity": "m/s", "impulse_barrel": "N s", "impulse_receiver": "N s",
             "work_on_projectile": "J"}
    rows = output_rows(model, traj) if rows is None else rows
    sig = rm.signals_along(model.mount, rows, model.theta)
    header = ([f"{n} [{units[n]}]" for n in rm.STATES] + [f"{n} [{u}]" for n, u in rm.SIGNALS]
              + ["row_kind [-]", "segment [-]"])
    table = np.vstack([rows.x, sig, rows.kind, rows.phase_index]).T
    return header, table, sig
