"""The weapon on a rigid mount (the paper's test bench, Figs. 7-11): its hybrid system.

State x = [t, w (weapon internals), X, V (carrier), three running integrals], SI:
the integrals are the gas impulse on the barrel (the paper's I_1 = I_01 + I_02, eq. 25), the
impulse of F_sum on the receiver (eq. 23) and the work S p v done on the projectile (for the
energy balance of interior ballistics).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.engine.hybrid import HybridSystem, Peak, Phase
from designopt.model import weapon as wm
from designopt.model.mechanism import blagonravov_acceleration, rest_travel

STATES = ("t",) + wm.WEAPON_STATES + ("carrier_travel", "carrier_velocity",
                                      "impulse_barrel", "impulse_receiver", "work_on_projectile")
SCALES = (1e-2,) + wm.WEAPON_SCALES + (0.1, 5.0, 5.0, 5.0, 1e3)

N_W = len(wm.WEAPON_STATES)
BORE_PHASES = ("pre_start", "bore_closed", "bore_open")

#: signals written to the time-history CSV, with units
SIGNALS = (("p_mean", "Pa"), ("p_breech", "Pa"), ("p_chamber", "Pa"), ("F_sum", "N"),
           ("F_barrel", "N"), ("F_piston", "N"), ("F_buffer", "N"), ("F_front", "N"))

# phase durations: generous bounds for the event search (s), and the integrator's step bound
MAX_DURATION = {"pre_start": 2e-3, "bore_closed": 2e-3, "bore_open": 2e-3, "rearward": 0.06, "return": 0.15,
                "lock": 0.05}
MAX_STEP = {"pre_start": 5e-6, "bore_closed": 5e-6, "bore_open": 5e-6, "rearward": 1e-4, "return": 1e-4,
            "lock": 5e-5, "wait": 1e-4}
SAMPLES = {"pre_start": 40, "bore_closed": 40, "bore_open": 40, "rearward": 60, "return": 100, "lock": 40,
           "wait": 100}


def _split(x):
    return x[0], x[1:1 + N_W], x[1 + N_W], x[2 + N_W]


def rates(phase: str, x, weapon: wm.Weapon):
    """dx/dt and the weapon's forces in ``phase``."""
    t, w, X, V = _split(x)
    dw, f = wm.weapon_rates(phase, t, w, X, V, weapon)
    mech = weapon.mechanism
    dV = blagonravov_acceleration(X, V, f["F_carrier"], mech)
    ib = weapon.ballistics
    p_work = ib.bore_area_m2 * f["p_mean"] * w[1] if phase in ("bore_closed", "bore_open") else 0
    return ca.vertcat(1, dw, V, dV, f["F_barrel"], f["F_receiver"], p_work), f


@dataclass
class RigidMount:
    """The compiled hybrid system and its helper Functions (all taking (x, p))."""

    system: HybridSystem
    weapon: wm.Weapon
    x0: ca.Function            # p -> x at ignition
    signals: dict              # phase -> Function (x, p) -> signal column
    round_phases: tuple

    def schedule(self, rounds: int) -> list[str]:
        return list(self.round_phases) * rounds


def build(weapon: wm.Weapon, p: ca.SX, *, method="cvodes", rtol=1e-8, atol=1e-9, step_scale=1.0,
          interval_s=None, compile=False) -> RigidMount:
    """Compile the rigid-mount hybrid system; ``weapon`` may hold SX symbols from ``p``.

    ``interval_s``: fixed-interval fire (a ``wait`` phase); None: automatic fire.
    ``compile``: integrator DAEs compiled to C (``HybridSystem``'s ``compile``).
    """
    x = ca.SX.sym("x", len(STATES))
    t, w, X, V = _split(x)
    phases, signal_fns = [], {}
    order = wm.round_phases(weapon, fixed_interval=interval_s is not None)
    for i, name in enumerate(order):
        dx, f = rates("return" if name in ("lock", "wait") else name, x, weapon)
        if name == "wait":
            g, armed = wm.interval_guard(t, w, interval_s), 1.0
        else:
            g, armed = wm.guards(name, t, w, X, V, weapon)
        if name == "bore_open":
            trans = ca.vertcat(t, wm.muzzle_transition(t, w, weapon), x[1 + N_W:])
        elif name == "return" and name != order[-1]:
            trans = ca.vertcat(t, wm.battery_transition(t, w), x[1 + N_W:])
        elif name == order[-1]:
            trans = ca.vertcat(t, wm.next_round_transition(t, w, weapon), x[1 + N_W:])
        else:
            trans = None
        phases.append(Phase(
            name=name,
            rhs=ca.Function(f"rhs_{name}", [x, p], [dx]),
            guard=ca.Function(f"guard_{name}", [x, p], [g]),
            armed=ca.Function(f"armed_{name}", [x, p], [armed]),
            transition=None if trans is None else ca.Function(f"jump_{name}", [x, p], [trans]),
            max_duration_s=MAX_DURATION.get(name, interval_s), max_step_s=MAX_STEP[name] * step_scale,
            samples=SAMPLES[name],
            splits=(ca.Function(f"burnout_{name}", [x, p], [wm.burnout_guard(w, weapon)]),) if name in BORE_PHASES else ()))
        f = dict(f, F_sum=f["F_receiver"])
        signal_fns[name] = ca.Function(f"signals_{name}", [x, p], [ca.vertcat(*[f[s] for s, _ in SIGNALS])])
    bore = tuple(n for n in order if n in ("pre_start", "bore_closed", "bore_open"))
    # the mean pressure (signal row 0) is the same expression in every bore phase
    in_bore_p = signal_fns[bore[-1]](x, p)[0]
    peaks = [
        Peak("p_max", ca.Function("p_mean", [x, p], [in_bore_p]), tuple(n for n in bore if n != "pre_start")),
        Peak("bolt_v_max", ca.Function("V", [x, p], [V]), ("bore_open", "rearward")),
        Peak("p_chamber_max", ca.Function("p_c", [x, p], [signal_fns["rearward"](x, p)[2]]), ("bore_open", "rearward")),
    ]
    system = HybridSystem(phases, peaks, SCALES, p.numel(), method=method, rtol=rtol, atol=atol,
                          state_names=STATES, compile=compile)
    w0 = wm.initial_weapon_state(weapon)
    x0 = ca.vertcat(0, w0, rest_travel(weapon.mechanism), 0, 0, 0, 0)
    return RigidMount(system, weapon, ca.Function("x0", [p], [x0]), signal_fns, order)


def signals_along(model: RigidMount, traj, p) -> np.ndarray:
    """Evaluate SIGNALS at every sample of a trajectory, each with its own phase's Function."""
    out = np.zeros((len(SIGNALS), traj.t.size))
    for k, seg in enumerate(traj.segments):
        cols = np.nonzero(traj.phase_index == k)[0]
        if cols.size:
            out[:, cols] = np.asarray(model.signals[seg.phase].map(cols.size)(traj.x[:, cols], p))
    return out
