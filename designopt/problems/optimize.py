"""Design optimization by IPOPT, single shooting through the coupled transient (CVODES/IDAS).

The NLP, in scaled design variables s = theta / scale:

    minimize    w_pitch tau_pitch / pitch_0 + w_x tau_x / x_0
    subject to  pitch_above(s) <= tau_pitch,  pitch_below(s) <= tau_pitch      (epigraph of the peak)
                x_above(s) <= tau_x,          x_below(s) <= tau_x
                wheel_load_min(s) >= margin                                      (every wheel, no lift-off)
                lower / scale <= s <= upper / scale

pitch_0 and x_0 are the baseline's peaks (the normalization). The peaks are measured from each
design's own rest state; each candidate extremum is located exactly and differentiated by the
envelope theorem (designopt.problems.design), event times and the rest state by the
implicit-function theorem: the Jacobian is exact, not finite differences. The epigraph keeps
the max out of the objective, and makes f and g come from one simulation per iterate (cached).
Hessian: limited-memory (the Jacobian is exact; second derivatives through the transient are
not formed).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.problems.design import TRACKED, WHEEL_LOADS, DesignModel
from designopt.schema import ConfigError, get_path, replace_path


def check_design(cfg: Config, file: str) -> None:
    """Reject a config `optimize` cannot run, before anything is written."""
    if cfg.design is None:
        raise ConfigError(file, "design", None, "a design section (variables, weights)",
                          reason="missing required section; `designopt optimize` needs design.variables")
    if cfg.robot is None:
        raise ConfigError(file, "robot", None, "a robot section",
                          reason="missing required section; `designopt optimize` needs robot: and ground:")
    for i, var in enumerate(cfg.design.variables):
        key = f"design.variables[{i}].path"
        try:
            value = get_path(cfg, var.path, file=file)
        except ConfigError as err:
            raise ConfigError(file, key, var.path, "a config key path", reason=err.reason or err.expected) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, var.path, "the key path of a number")
        start = var.initial if var.initial is not None else value
        if not var.lower <= start <= var.upper:
            raise ConfigError(file, f"design.variables[{i}]", float(start),
                              f"the starting value of {var.path} within [{var.lower:g}, {var.upper:g}]")


@dataclass
class DesignResult:
    paths: list
    lower: np.ndarray
    upper: np.ndarray
    initial: np.ndarray
    final: np.ndarray
    objective_initial: float
    objective_final: float
    metrics_initial: dict
    metrics_final: dict
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    active_bounds: list = field(default_factory=list)
    active_constraints: list = field(default_factory=list)

    def config(self, cfg: Config, theta=None) -> Config:
        theta = self.final if theta is None else theta
        for path, value in zip(self.paths, theta):
            cfg = replace_path(cfg, path, float(value))
        return cfg


def _peaks(values: dict) -> dict:
    out = {f"{d}_peak": max(values[f"{d}_above"], values[f"{d}_below"]) for d in TRACKED}
    out["wheel_load_min_N"] = min(values[f"{w}_min_N"] for w in WHEEL_LOADS)
    return out


def optimize(cfg: Config, *, log_file=None, echo=True) -> DesignResult:
    check_design(cfg, "config")
    design = cfg.design
    paths = [v.path for v in design.variables]
    start_cfg = cfg
    for v in design.variables:
        if v.initial is not None:
            start_cfg = replace_path(start_cfg, v.path, v.initial)
    dm = DesignModel.build(start_cfg, paths)
    rounds = cfg.firing.rounds
    names = dm.metric_names(rounds)
    F = dm.metric_function(rounds)
    theta0 = dm.theta
    scale = np.array([v.scale if v.scale is not None else (abs(t) if t != 0 else 1.0)
                      for v, t in zip(design.variables, theta0)])
    lower = np.array([v.lower for v in design.variables])
    upper = np.array([v.upper for v in design.variables])

    m0 = dict(zip(names, np.asarray(F(theta0)).ravel()))
    base = _peaks(m0)
    norm = {d: max(base[f"{d}_peak"], 1e-12) for d in TRACKED}
    weights = {d: design.weights.get(d, 0.0) for d in TRACKED}

    s = ca.MX.sym("s", len(paths))
    tau = ca.MX.sym("tau", len(TRACKED))
    m = F(s * scale)
    idx = {n: i for i, n in enumerate(names)}
    g, lbg, ubg = [], [], []
    for k, d in enumerate(TRACKED):
        for side in ("above", "below"):
            g.append(m[idx[f"{d}_{side}"]] / norm[d] - tau[k]); lbg.append(-np.inf); ubg.append(0.0)
    for w in WHEEL_LOADS:
        g.append(m[idx[f"{w}_min_N"]]); lbg.append(design.wheel_load_margin_N); ubg.append(np.inf)
    f = sum(weights[d] * tau[k] for k, d in enumerate(TRACKED))
    nlp = {"x": ca.vertcat(s, tau), "f": f, "g": ca.vertcat(*g)}
    opts = {"hessian_approximation": "limited-memory", "max_iter": design.max_iter, "tol": design.tol,
            "acceptable_tol": 10 * design.tol, "acceptable_iter": 3, "print_level": 5 if echo else 0, "sb": "yes"}
    if log_file is not None:
        opts.update(output_file=str(log_file), file_print_level=5)
    solver = ca.nlpsol("design", "ipopt", nlp, {"ipopt": opts, "print_time": False})
    tau0 = np.array([base[f"{d}_peak"] / norm[d] for d in TRACKED])
    t0 = time.perf_counter()
    sol = solver(x0=np.concatenate([theta0 / scale, tau0]),
                 lbx=np.concatenate([lower / scale, np.zeros(len(TRACKED))]),
                 ubx=np.concatenate([upper / scale, np.full(len(TRACKED), np.inf)]),
                 lbg=lbg, ubg=ubg)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    final = np.clip(x[:len(paths)] * scale, lower, upper)
    m1 = dict(zip(names, np.asarray(F(final)).ravel()))
    objective0 = float(sum(weights[d] * base[f"{d}_peak"] / norm[d] for d in TRACKED))
    final_peaks = _peaks(m1)
    objective1 = float(sum(weights[d] * final_peaks[f"{d}_peak"] / norm[d] for d in TRACKED))
    span = upper - lower
    active_bounds = [f"{p} at {'lower' if abs(v - lo) <= 1e-6 * sp else 'upper'} bound"
                     for p, v, lo, hi, sp in zip(paths, final, lower, upper, span)
                     if abs(v - lo) <= 1e-6 * sp or abs(v - hi) <= 1e-6 * sp]
    active_constraints = [f"{w} >= {design.wheel_load_margin_N} N" for w in WHEEL_LOADS
                          if m1[f"{w}_min_N"] <= design.wheel_load_margin_N * (1 + 1e-3)]
    for d in TRACKED:
        sides = [side for side in ("above", "below") if m1[f"{d}_{side}"] >= 0.999 * final_peaks[f"{d}_peak"]]
        if weights[d] > 0:
            active_constraints.append(f"peak |{d}| set by its extreme {' and '.join(sides)} the rest state")
    return DesignResult(
        paths=paths, lower=lower, upper=upper, initial=theta0, final=final,
        objective_initial=objective0, objective_final=objective1,
        metrics_initial={**m0, **base}, metrics_final={**m1, **final_peaks},
        status=stats["return_status"], success=bool(stats["success"]), iterations=int(stats["iter_count"]),
        wall_time_s=wall, active_bounds=active_bounds, active_constraints=active_constraints)
