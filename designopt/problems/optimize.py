"""Design optimization by IPOPT: the design problem, its shooting transcription, and multi-start.

The NLP, in scaled design variables s = theta / scale (``DesignProblem``):

    minimize    sum_k w_k J_k / J_k,ref      J over config.OBJECTIVE_TERMS, w relative (sum 1)
    subject to  pitch_above(s), pitch_below(s) <= tau_pitch J_pitch,0       (epigraph of the peak)
                  or, with design.peak_grid_s, +-(pitch(t_i) - rest) <= tau_pitch J_pitch,0 at every t_i
                x_above(s), x_below(s) <= tau_x J_x,0                          (likewise)
                theta_k(s) <= tau_muzzle J_muzzle,0      (pointing error, hav form) at every exit
                |P_i - P_j|^2(s) <= (tau_spread J_spread,0)^2              every pair of impact points
                wheel_load_min(s) >= margin                                  every wheel, no lift-off
                recoil / suspension travel from rest, static sinkage <= limits      (when set)
                recoil_rest + recoil_above, recoil_below - recoil_rest <= L     (elastic mount: from its
                      free position, the sag included; L its stops' travel, or mount_travel_max_m)
                |recoil - rest| at each next ignition <= mount_return_max_m         (when set)
                f_min <= natural frequencies(s) <= f_max                     (when set)
                lower / scale <= s <= upper / scale

with J_pitch = tau_pitch J_pitch,0 etc.; RMS terms (pitch_rms, x_rms) enter the objective
directly (smooth quadratures). Each term is normalized by the reference design's value J_k,ref
(design.reference, measured by `simulate` of the reference config; the start's value when there is
none, or for a term the reference has not, such as recoil travel on a rigid mount), and the
weights are relative, so the objective is 1 at the reference and below 1 better than it. The peaks are measured from
each design's own rest state; each candidate extremum is located exactly and differentiated by
the envelope theorem (designopt.problems.design), event times and the rest state by the
implicit-function theorem: the Jacobian is exact, not finite differences. The epigraph keeps
the max out of the objective, and makes f and g come from one simulation per iterate (cached).
pitch_above is the largest located maximum, so its gradient jumps where another extremum (another
round's or swing's) becomes the largest: at an optimum that balances two peaks (the flagship's
x, reached twice to 2e-6), IPOPT zig-zags. The peak
grid (design.peak_grid_s) gives one smooth constraint per side at every grid time instead, as
the collocation transcription has at its collocation points.
Hessian: limited-memory (the Jacobian is exact; second derivatives through the transient are
not formed).

Shot dispersion (designopt.model.dispersion): ``dispersion_spread`` is a peak term, its epigraph
over the squared distances of every pair of impact points P_k (above); ``dispersion_mean_radius``
enters the objective directly (smooth, like the RMS terms).

Transcriptions: ``shooting`` (here; the full coupled model through CVODES/IDAS) and
``collocation`` (designopt.problems.collocation). Multi-start: the configured start plus a
Latin hypercube over the bounds, solved in worker processes; the best converged start wins.
"""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from typing import Optional

import casadi as ca
import numpy as np

from designopt import interrupts
from designopt.config import DISPERSION_TERMS, OBJECTIVE_TERMS, Config, reference_config
from designopt.model import dispersion
from designopt.model import robot as robot_model
from designopt.problems.design import COMPRESSIONS, TRACKED, WHEEL_LOADS, DesignModel
from designopt.problems.parameters import MODEL_SECTIONS, NOT_DIFFERENTIABLE, NUMERICAL
from designopt.problems.progress import IterationRecorder, WorkerProgress
from designopt.robot_run import require_standing
from designopt.schema import ConfigError, get_path, out_of_range, replace_path
from designopt.workers import watch_args

#: terms taken as epigraph variables (peaks: non-smooth maxima over time or rounds)
_PEAK_TERMS = ("pitch", "x", "muzzle", "recoil_travel", "suspension_travel", "dispersion_spread")
#: term -> its key in ``summarize``'s output (the other terms: f"{term}_peak" or the term itself)
_TERM_KEY = {"recoil_travel": "recoil_travel_m", "suspension_travel": "suspension_travel_m",
             "dispersion_spread": "dispersion_extreme_spread_mm", "dispersion_mean_radius": "dispersion_mean_radius_mm"}
#: the scale of the droop-stop constraints' rows (m): about the units' static compression
_DROOP_SCALE_M = 1e-3
#: relative distance to a bound or a limit at which it is reported active
_ACTIVE = 1e-4
#: starts whose objective is within this of the best "reached the best value"
_SAME_OPTIMUM = 1e-3


def check_design(cfg: Config, file: str) -> None:
    """Reject a config `optimize` cannot run, before anything is written."""
    if cfg.design is None:
        raise ConfigError(file, "design", None, "a design section (variables, weights)",
                          reason="missing required section; `designopt optimize` needs design.variables")
    if cfg.robot is None:
        raise ConfigError(file, "robot", None, "a robot section",
                          reason="missing required section; `designopt optimize` needs robot: and ground:")
    if not cfg.design.variables:
        raise ConfigError(file, "design.variables", [], "at least one design variable (path, lower, upper)",
                          reason="nothing to design: design.variables is empty")
    first = {}
    for i, var in enumerate(cfg.design.variables):
        key = f"design.variables[{i}].path"
        try:
            value = get_path(cfg, var.path, file=file)
        except ConfigError as err:
            raise ConfigError(file, key, var.path, "a config key path", reason=err.reason or err.expected) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, var.path, "the key path of a number")
        if var.path in first:
            raise ConfigError(file, key, var.path, "each parameter once",
                              reason=f"{var.path} is already design.variables[{first[var.path]}]")
        first[var.path] = i
        _check_model_parameter(var.path, file, key)
        for bound in ("lower", "upper"):   # every design IPOPT may reach must be a valid config
            accepted = out_of_range(cfg, var.path, getattr(var, bound), file=file)
            if accepted is not None:
                raise ConfigError(file, f"design.variables[{i}].{bound}", getattr(var, bound),
                                  f"a bound that {var.path} accepts: {accepted}")
        start = var.initial if var.initial is not None else value
        if not var.lower <= start <= var.upper:
            raise ConfigError(file, f"design.variables[{i}]", float(start),
                              f"the starting value of {var.path} within [{var.lower:g}, {var.upper:g}]")
    limits = cfg.design.constraints
    for key in ("recoil_travel_max_m", "mount_travel_max_m", "mount_return_max_m"):
        if getattr(limits, key) is not None and cfg.robot.mount.mode != "elastic":
            raise ConfigError(file, f"design.constraints.{key}", getattr(limits, key), "null for a rigid mount",
                              reason="the gun does not recoil on a rigid mount (robot.mount.mode)")
    used = [t for t, w in cfg.design.weights.items() if w > 0] + list(cfg.pareto.objectives if cfg.pareto else ())
    if "recoil_travel" in used and cfg.robot.mount.mode != "elastic":
        raise ConfigError(file, "design.weights" if "recoil_travel" in cfg.design.weights else "pareto.objectives",
                          "recoil_travel", "an objective the design can have",
                          reason="the gun does not recoil on a rigid mount (robot.mount.mode: elastic frees it)")
    check_dispersion_terms(cfg, file, used)
    if cfg.design.transcription == "collocation" and (limits.natural_frequency_min_Hz is not None
                                                     or limits.natural_frequency_max_Hz is not None):
        raise ConfigError(file, "design.transcription", "collocation", "shooting with natural-frequency bounds",
                          reason="natural-frequency bounds are implemented in the shooting transcription only")
    if cfg.design.transcription == "collocation" and limits.mount_return_max_m is not None:
        raise ConfigError(file, "design.constraints.mount_return_max_m", limits.mount_return_max_m,
                          "null with collocation", reason="the mount's return before each round is constrained in "
                                                          "the shooting transcription only")
    if cfg.design.scenarios:
        from designopt.problems.robust import check_scenarios
        check_scenarios(cfg, file)
    if cfg.design.checks:   # each check case a valid config, before anything runs
        from designopt.problems.robust import check_case_config
        for i in range(len(cfg.design.checks)):
            check_case_config(cfg, cfg, i, file)
    require_standing(design_start(cfg), file)
    if cfg.design.reference is not None:
        try:
            require_standing(reference_config(cfg, file), file)
        except ConfigError as err:
            if err.key != "robot":
                raise
            raise ConfigError(file, "design.reference", dict(cfg.design.reference.set),
                              reason=f"the reference design {cfg.design.reference.name!r}: {err.reason}") from None


def design_start(cfg: Config) -> Config:
    """The config at the design's starting point (each variable's ``initial`` where given)."""
    for var in cfg.design.variables:
        if var.initial is not None:
            cfg = replace_path(cfg, var.path, var.initial)
    return cfg


def _check_model_parameter(path: str, file: str, key: str) -> None:
    """A design variable must be a physical parameter the design model is built from: robot,
    ground and weapon are; aim, firing, simulation and the rest are read from the plain config,
    so IPOPT would leave such a variable at its start and report it as without influence."""
    section, leaf = path.split(".", 1)[0], path.rsplit(".", 1)[-1].split("[")[0]
    if section == "target" or path == "robot.gravity_m_s2":
        raise ConfigError(file, key, path, "a parameter of the robot, ground or weapon",
                          reason=f"{path} is a constant of the design model (the target range and gravity "
                                 "are not design variables)")
    if section not in MODEL_SECTIONS:
        raise ConfigError(file, key, path, "a parameter under " + ", ".join(MODEL_SECTIONS),
                          reason=f"{path} is not a parameter of the design model (it is built from "
                                 f"{', '.join(MODEL_SECTIONS)}; {section} is a setting of the run)")
    if leaf in NUMERICAL:
        raise ConfigError(file, key, path, "a physical parameter",
                          reason=f"{path} is a numerical setting or a validity limit, not a design parameter")
    if leaf in NOT_DIFFERENTIABLE:
        raise ConfigError(file, key, path, "a differentiable parameter",
                          reason=f"{path} is not differentiable yet: {NOT_DIFFERENTIABLE[leaf]}")


def check_dispersion_terms(cfg: Config, file: str, used) -> None:
    """The dispersion terms need a group (two rounds or more) and the shooting transcription."""
    for t in DISPERSION_TERMS:
        if t not in used:
            continue
        key = "design.weights" if t in cfg.design.weights else "pareto.objectives"
        if cfg.firing.rounds < 2:
            raise ConfigError(file, key, t, "an objective the design can have",
                              reason=f"a single round has no group (its spread is 0): set firing.rounds >= 2 "
                                     f"(firing.rounds is {cfg.firing.rounds})")
        if cfg.design.transcription != "shooting":
            raise ConfigError(file, "design.transcription", cfg.design.transcription, f"shooting with {t}",
                              reason="the dispersion terms are implemented in the shooting transcription only")


def latin_hypercube(lower, upper, n: int, seed: int = 0) -> np.ndarray:
    """n points (rows) of a Latin hypercube over [lower, upper]: one point in each of n equal
    strata per variable, strata paired at random; log-uniform where upper / lower >= 10 (> 0)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    rng = np.random.default_rng(seed)
    u = (np.stack([rng.permutation(n) for _ in lower], axis=1) + rng.random((n, lower.size))) / n
    log = (lower > 0) & (upper / np.where(lower > 0, lower, 1) >= 10)
    out = lower + u * (upper - lower)
    out[:, log] = np.exp(np.log(lower[log]) + u[:, log] * (np.log(upper[log]) - np.log(lower[log])))
    return out


def summarize(values: dict, rounds: int, range_m: Optional[float] = None) -> dict:
    """The design metrics a user reads (SI): peaks, RMS, muzzle error, loads, travels, sinkage;
    with ``range_m`` (the target's, m) the burst's group on the target (dispersion, mm and mil)."""
    out = {f"{d}_peak": max(values[f"{d}_above"], values[f"{d}_below"]) for d in TRACKED}
    out.update({f"{d}_rms": values[f"{d}_rms"] for d in TRACKED})
    errors = [float(dispersion.pointing_error(values[f"muzzle_haversine_{k}"])) for k in range(rounds)]
    out["muzzle_peak"] = max(errors)
    out["muzzle_error_rad_by_round"] = errors
    out["wheel_load_min_N"] = min(values[f"{w}_min_N"] for w in WHEEL_LOADS)
    droop = [values[f"{c}_min_m"] for c in COMPRESSIONS if f"{c}_min_m" in values]
    if droop:   # a unit's least compression from its free length: below 0 its droop stop engages
        out["suspension_compression_min_m"] = min(droop)
    out["static_sinkage_max_m"] = max(values[f"{w}_sinkage_m"] for w in robot_model.WHEELS)
    if "recoil_above" in values:
        out["recoil_travel_m"] = max(values["recoil_above"], values["recoil_below"])
        rest = values["recoil_rest_m"]   # from the free position, positive rearward
        out["mount_travel_m"] = max(rest + values["recoil_above"], values["recoil_below"] - rest)
        out["mount_return_m"] = max([abs(values[f"recoil_at_next_round_m_{k}"]) for k in range(rounds - 1)],
                                    default=0.0)
    if f"{COMPRESSIONS[0]}_above" in values:
        out["suspension_travel_m"] = max(values[f"{c}_{side}"] for c in COMPRESSIONS for side in ("above", "below"))
    if range_m is not None:
        out.update(dispersion.group_summary(impact_points(values, rounds), range_m))
    return out


def impact_points(values: dict, rounds: int) -> list:
    """[(H_k, V_k)] (m): each round's impact on the target from the design metrics."""
    return [(values[f"dispersion_horizontal_m_{k}"], values[f"dispersion_vertical_m_{k}"]) for k in range(rounds)]


#: objective term -> the `designopt simulate` metric that measures it (list: the largest entry)
SIMULATED_TERM = {"pitch": "pitch_max_rad", "x": "x_max_m", "pitch_rms": "pitch_rms_rad", "x_rms": "x_rms_m",
                  "muzzle": "muzzle_error_rad", "recoil_travel": "recoil_max_m",
                  "suspension_travel": "suspension_travel_max_m",
                  "dispersion_spread": "dispersion_extreme_spread_mm",
                  "dispersion_mean_radius": "dispersion_mean_radius_mm"}


def simulated_term(metrics: dict, term: str):
    """An objective term's value from `simulate`'s metrics (None: the run has no such term, e.g.
    recoil travel on a rigid mount)."""
    v = metrics.get(SIMULATED_TERM[term])
    return max(v) if isinstance(v, list) else v


def simulated_objective(metrics: dict, weights: dict, norm: dict) -> float:
    """The design objective from `simulate`'s metrics (an independent check of an optimum);
    ``weights`` relative (normalized here to sum 1, as DesignProblem's)."""
    total = sum(weights.values())
    return float(sum(w / total * simulated_term(metrics, t) / norm[t] for t, w in weights.items()))


def simulate_reference(cfg: Config) -> dict:
    """The reference design of ``cfg`` (design.reference) run by `simulate` in the config's case:
    its metrics."""
    from designopt.robot_run import simulate
    return simulate(reference_config(cfg)).metrics


def reference_norm(reference: dict, start_norm: dict) -> dict:
    """Term -> the reference design's value (``reference``: its `simulate` metrics), for every term
    it has a positive value of; the others (recoil travel of a rigid reference) keep the start's."""
    out = {}
    for t in start_norm:
        v = simulated_term(reference, t)
        if v is not None and v > 0:
            out[t] = float(v)
    return out


def simulated_violations(metrics: dict, cfg: Config) -> dict:
    """Constraint -> violation (> 0: violated) from `simulate`'s metrics (natural frequencies: not
    measured by `simulate`, not included)."""
    design = cfg.design
    limits = design.constraints
    out = {"wheel_load_min_N >= margin": design.wheel_load_margin_N - metrics["wheel_load_min_N"]}
    droop = [c["max_excess_m"] for c in metrics.get("stop_contacts", ()) if c["stop"].endswith("_droop_stop")]
    out["droop stops disengaged"] = max(droop, default=0.0)
    if cfg.robot.mount.mode == "elastic":
        limit = min(cfg.robot.mount.travel_m, limits.mount_travel_max_m or np.inf)
        out["mount_travel_max_m <= limit"] = metrics["mount_travel_max_m"] - limit
        if limits.mount_return_max_m is not None:
            out["mount_return_max_m <= limit"] = (max(map(abs, metrics["recoil_at_next_round_m"]), default=0.0)
                                                  - limits.mount_return_max_m)
    for key, limit in (("recoil_max_m", limits.recoil_travel_max_m),
                       ("suspension_travel_max_m", limits.suspension_travel_max_m),
                       ("static_sinkage_max_m", limits.static_sinkage_max_m)):
        if limit is not None:
            out[f"{key} <= limit"] = metrics[key] - limit
    return out


def term_value(summary: dict, term: str) -> float:
    """An objective term's value (before normalization) from ``summarize``'s output."""
    if term in _TERM_KEY:
        return summary[_TERM_KEY[term]]
    return summary[f"{term}_peak"] if term in _PEAK_TERMS else summary[term]


@dataclass
class StartResult:
    """One IPOPT run of the design NLP."""
    start: np.ndarray
    theta: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    feasible: bool
    error: Optional[str] = None
    history: list = field(default_factory=list)   # progress rows of its IPOPT iterations (not in to_dict)

    def to_dict(self) -> dict:
        return {"start": self.start.tolist(), "final": self.theta.tolist(), "objective": self.objective,
                "status": self.status, "success": self.success, "iterations": self.iterations,
                "wall_time_s": self.wall_time_s, "feasible": self.feasible, "error": self.error}


class DesignProblem:
    """The design NLP of a config: variables, normalized objective, constraints (shooting)."""

    def __init__(self, cfg: Config, norm: Optional[dict] = None):
        check_design(cfg, "config")
        design = cfg.design
        self.cfg = cfg
        self.rounds = cfg.firing.rounds
        self.paths = [v.path for v in design.variables]
        self.dm = DesignModel.build(design_start(cfg), self.paths)
        # the peak grid of the shooting epigraph (design.peak_grid_s); collocation has its own
        self.grid = (DesignModel.peak_grid(cfg.simulation.duration_s, design.peak_grid_s)
                     if design.peak_grid_s is not None and design.transcription == "shooting" else np.zeros(0))
        self.names = self.dm.metric_names(self.rounds, self.grid.size)
        self.F = self.dm.metric_function(self.rounds, self.grid if self.grid.size else None)
        self.theta0 = self.dm.theta
        self.scale = np.array([v.scale if v.scale is not None else (abs(t) if t != 0 else 1.0)
                               for v, t in zip(design.variables, self.theta0)])
        self.lower = np.array([v.lower for v in design.variables])
        self.upper = np.array([v.upper for v in design.variables])
        # relative weights: the objective is their mean of the normalized terms (1 at the reference)
        total = sum(w for w in design.weights.values() if w > 0)
        self.weights = {t: w / total for t, w in design.weights.items() if w > 0}
        limits = design.constraints
        self.freq = (self.dm.natural_frequency_function()
                     if limits.natural_frequency_min_Hz is not None or limits.natural_frequency_max_Hz is not None
                     else None)
        if design.hessian == "finite-difference":   # IPOPT's exact-Hessian mode then differentiates the Jacobians
            for fn in (self.F, self.freq):
                if fn is not None:
                    fn.second_order = "finite-difference"
        self.baseline = self.evaluate(self.theta0)
        #: the reference design's `simulate` metrics (design.reference; None: the start is the reference,
        #: or ``norm`` was given, as to a worker process)
        self.reference = None
        if norm is None:
            norm = {t: max(term_value(self.baseline, t), 1e-12) for t in OBJECTIVE_TERMS
                    if t not in _TERM_KEY or _TERM_KEY[t] in self.baseline}
            if design.reference is not None:
                self.reference = simulate_reference(cfg)
                norm.update(reference_norm(self.reference, norm))
        self.norm = norm
        # wheel loads are scaled by the baseline's mean static load
        self.load_scale = float(np.mean(list(self.dm.model.rest["wheel_loads"].values())))

    # ------------------------------------------------------------------ numbers

    def evaluate(self, theta) -> dict:
        """Every design metric at theta (the raw ones of design.py and ``summarize``'s)."""
        try:
            values = dict(zip(self.names, np.asarray(self.F(np.asarray(theta, float))).ravel()))
        except RuntimeError:
            if self.F.last_error is not None:  # the simulation failed: say where, not CasADi's wrapper
                raise self.F.last_error from None
            raise
        out = {**values, **summarize(values, self.rounds, self.cfg.target.range_m)}
        if self.freq is not None:
            out["natural_frequencies_Hz"] = np.asarray(self.freq(np.asarray(theta, float))).ravel().tolist()
        return out

    def objective(self, metrics: dict) -> float:
        return float(sum(w * term_value(metrics, t) / self.norm[t] for t, w in self.weights.items()))

    def mount_travel_limit(self) -> Optional[float]:
        """The largest recoil of an elastic mount from its free position (m): the stops' travel, or
        design.constraints.mount_travel_max_m if smaller; None on a rigid mount."""
        mount = self.cfg.robot.mount
        if mount.mode != "elastic":
            return None
        limit = self.cfg.design.constraints.mount_travel_max_m
        return mount.travel_m if limit is None else min(limit, mount.travel_m)

    def violations(self, metrics: dict) -> dict:
        """Constraint name -> violation (> 0: violated; in the constraint's unit)."""
        limits = self.cfg.design.constraints
        out = {f"{w}_min_N >= margin": self.cfg.design.wheel_load_margin_N - metrics[f"{w}_min_N"]
               for w in WHEEL_LOADS}
        if "suspension_compression_min_m" in metrics:
            out["droop stops: suspension_compression_min_m >= 0"] = -metrics["suspension_compression_min_m"]
        if self.mount_travel_limit() is not None:
            out["mount_travel_m <= limit"] = metrics["mount_travel_m"] - self.mount_travel_limit()
            if limits.mount_return_max_m is not None:
                out["mount_return_m <= limit"] = metrics["mount_return_m"] - limits.mount_return_max_m
        if limits.recoil_travel_max_m is not None:
            out["recoil_travel_m <= limit"] = metrics["recoil_travel_m"] - limits.recoil_travel_max_m
        if limits.suspension_travel_max_m is not None:
            out["suspension_travel_m <= limit"] = metrics["suspension_travel_m"] - limits.suspension_travel_max_m
        if limits.static_sinkage_max_m is not None:
            out["static_sinkage_max_m <= limit"] = metrics["static_sinkage_max_m"] - limits.static_sinkage_max_m
        freqs = metrics.get("natural_frequencies_Hz")
        if limits.natural_frequency_min_Hz is not None:
            out["natural_frequency_min_Hz"] = limits.natural_frequency_min_Hz - min(freqs)
        if limits.natural_frequency_max_Hz is not None:
            out["natural_frequency_max_Hz"] = max(freqs) - limits.natural_frequency_max_Hz
        return out

    def feasible(self, metrics: dict, rtol: float = 1e-4) -> bool:
        """Every constraint met, to ``rtol`` of the mean static wheel load (loads) or of the limit
        (IPOPT's default constr_viol_tol on the NLP's scaled constraints)."""
        limits = self.cfg.design.constraints
        size = {"recoil": limits.recoil_travel_max_m, "suspension": limits.suspension_travel_max_m,
                "mount_travel": self.mount_travel_limit(), "mount_return": limits.mount_return_max_m,
                "droop": _DROOP_SCALE_M,
                "static": limits.static_sinkage_max_m, "natural_frequency_min_Hz": limits.natural_frequency_min_Hz,
                "natural_frequency_max_Hz": limits.natural_frequency_max_Hz}
        return all(v <= rtol * next((s for k2, s in size.items() if k.startswith(k2)), self.load_scale)
                   for k, v in self.violations(metrics).items())

    def active_constraints(self, metrics: dict) -> list[str]:
        limits = self.cfg.design.constraints
        margin = self.cfg.design.wheel_load_margin_N
        out = [f"{w} >= {margin:g} N" for w in WHEEL_LOADS
               if metrics[f"{w}_min_N"] <= margin + _ACTIVE * self.load_scale]
        out += [f"{c.replace('_compression', '')} unit off its droop stop (compression >= 0)" for c in self.dm.droop
                if metrics[f"{c}_min_m"] <= _ACTIVE * _DROOP_SCALE_M]
        for key, limit, what in (("recoil_travel_m", limits.recoil_travel_max_m, "recoil travel"),
                                 ("mount_travel_m", self.mount_travel_limit(), "mount travel from its free position"),
                                 ("mount_return_m", limits.mount_return_max_m if self.rounds > 1 else None,
                                  "mount off its rest position at the next round"),
                                 ("suspension_travel_m", limits.suspension_travel_max_m, "suspension travel"),
                                 ("static_sinkage_max_m", limits.static_sinkage_max_m, "static sinkage")):
            if limit is not None and metrics[key] >= limit * (1 - 10 * _ACTIVE):
                out.append(f"{what} <= {limit:g} m")
        freqs = metrics.get("natural_frequencies_Hz")
        if limits.natural_frequency_min_Hz is not None and min(freqs) <= limits.natural_frequency_min_Hz * (1 + 10 * _ACTIVE):
            out.append(f"lowest natural frequency >= {limits.natural_frequency_min_Hz:g} Hz")
        if limits.natural_frequency_max_Hz is not None and max(freqs) >= limits.natural_frequency_max_Hz * (1 - 10 * _ACTIVE):
            out.append(f"highest natural frequency <= {limits.natural_frequency_max_Hz:g} Hz")
        for d in TRACKED:
            if d in self.weights:
                sides = [s for s in ("above", "below") if metrics[f"{d}_{s}"] >= 0.999 * metrics[f"{d}_peak"]]
                out.append(f"peak |{d}| set by its extreme {' and '.join(sides)} the rest state")
        if "muzzle" in self.weights:
            errors = metrics["muzzle_error_rad_by_round"]
            worst = [k for k, e in enumerate(errors) if e >= 0.999 * max(errors)]
            out.append(f"muzzle error set by round(s) {', '.join(str(k + 1) for k in worst)}")
        if "dispersion_spread" in self.weights:
            points = impact_points(metrics, self.rounds)
            pairs = [(i, j) for i in range(self.rounds) for j in range(i + 1, self.rounds)]
            d2 = dispersion.pair_distances_sq(points)
            worst = [f"{i + 1}-{j + 1}" for (i, j), d in zip(pairs, d2) if d >= 0.998 * max(d2)]
            out.append(f"extreme spread set by the pair(s) of rounds {', '.join(worst)}")
        return out

    def active_bounds(self, theta) -> list[str]:
        # IPOPT's barrier keeps bound-active variables a little inside (bound_push, mu): within
        # 1e-3 of the span counts as at the bound
        span = self.upper - self.lower
        out = []
        for p, v, lo, hi, sp in zip(self.paths, theta, self.lower, self.upper, span):
            if abs(v - lo) <= 1e-3 * sp:
                out.append(f"{p} at lower bound")
            elif abs(v - hi) <= 1e-3 * sp:
                out.append(f"{p} at upper bound")
        return out

    # ------------------------------------------------------------------ the shooting NLP

    def _nlp(self, term_limits: dict):
        design, limits = self.cfg.design, self.cfg.design.constraints
        peak_terms = [t for t in _PEAK_TERMS if t in self.weights or t in term_limits]
        s = ca.MX.sym("s", len(self.paths))
        tau = ca.MX.sym("tau", len(peak_terms))
        theta = s * self.scale
        m = self.F(theta)
        idx = {n: i for i, n in enumerate(self.names)}
        g, lbg, ubg, labels = [], [], [], []

        def add(expr, lo, hi, label=None):
            """Rows ``lo <= expr <= hi``; ``label`` names a constraint group (None: an objective epigraph)."""
            g.append(expr); lbg.append(lo); ubg.append(hi); labels.append(label)

        term = {}
        for k, t in enumerate(peak_terms):
            term[t] = tau[k]
            if t == "dispersion_spread":
                # ES = max over pairs |P_i - P_j|: an epigraph over the smooth squared distances (mm^2)
                points = impact_points({n: m[i] for n, i in idx.items() if n.startswith("dispersion_")}, self.rounds)
                for d2 in dispersion.pair_distances_sq(points):
                    add(1e6 * d2 / self.norm[t] ** 2 - tau[k] ** 2, -np.inf, 0.0)
            elif t == "muzzle":
                for r in range(self.rounds):
                    add(dispersion.pointing_error_row(m[idx[f"muzzle_haversine_{r}"]], tau[k], self.norm[t]),
                        -np.inf, 0.0)
            else:
                signals = COMPRESSIONS if t == "suspension_travel" else ("recoil",) if t == "recoil_travel" else (t,)
                for sig in signals:
                    if self.grid.size:   # +-deviation at every grid time: smooth where the largest peak moves
                        dev = ca.vertcat(*[m[idx[f"{sig}_at_{i}"]] for i in range(self.grid.size)]) / self.norm[t]
                        add(ca.vertcat(dev, -dev) - tau[k], -np.inf, 0.0)
                        continue
                    for side in ("above", "below"):
                        add(m[idx[f"{sig}_{side}"]] / self.norm[t] - tau[k], -np.inf, 0.0)
        for t in ("pitch_rms", "x_rms"):
            term[t] = m[idx[t]] / self.norm[t]
        if "dispersion_mean_radius_m" in idx:   # a burst (check_dispersion_terms)
            term["dispersion_mean_radius"] = (1e3 * m[idx["dispersion_mean_radius_m"]]
                                              / self.norm["dispersion_mean_radius"])
        for w in WHEEL_LOADS:
            add(m[idx[f"{w}_min_N"]] / self.load_scale, design.wheel_load_margin_N / self.load_scale, np.inf,
                "wheel_load")
        for c in self.dm.droop:   # no droop stop contact: every unit stays compressed (scaled by 1 mm)
            add(m[idx[f"{c}_min_m"]] / _DROOP_SCALE_M, 0.0, np.inf, "droop_stop")
        if limits.recoil_travel_max_m is not None:
            for side in ("above", "below"):
                add(m[idx[f"recoil_{side}"]] / limits.recoil_travel_max_m, -np.inf, 1.0, "recoil_travel")
        mount_limit = self.mount_travel_limit()
        if mount_limit is not None:   # from the free position both ways, on the located extrema (exact)
            rest = m[idx["recoil_rest_m"]]
            add((rest + m[idx["recoil_above"]]) / mount_limit, -np.inf, 1.0, "mount_travel")
            add((m[idx["recoil_below"]] - rest) / mount_limit, -np.inf, 1.0, "mount_travel")
        if limits.mount_return_max_m is not None and self.rounds > 1:
            back = ca.vertcat(*[m[idx[f"recoil_at_next_round_m_{k}"]] for k in range(self.rounds - 1)])
            add(back / limits.mount_return_max_m, -1.0, 1.0, "mount_return")
        if limits.suspension_travel_max_m is not None:
            for c in COMPRESSIONS:
                for side in ("above", "below"):
                    add(m[idx[f"{c}_{side}"]] / limits.suspension_travel_max_m, -np.inf, 1.0, "suspension_travel")
        if limits.static_sinkage_max_m is not None:
            for w in robot_model.WHEELS:
                add(m[idx[f"{w}_sinkage_m"]] / limits.static_sinkage_max_m, -np.inf, 1.0, "static_sinkage")
        if self.freq is not None:
            f_lo, f_hi = limits.natural_frequency_min_Hz, limits.natural_frequency_max_Hz
            ref = f_lo if f_lo is not None else f_hi
            add(self.freq(theta) / ref, (f_lo or 0.0) / ref, (f_hi or np.inf) / ref, "natural_frequency")
        # epsilon constraints (Pareto studies): a term's value at most a given one
        for t, limit in term_limits.items():
            add(term[t] * self.norm[t] / limit, -np.inf, 1.0, f"{t}_limit")
        f = sum(w * term[t] for t, w in self.weights.items())
        lbg = np.concatenate([np.atleast_1d(np.broadcast_to(v, (e.numel(),))) for v, e in zip(lbg, g)])
        ubg = np.concatenate([np.atleast_1d(np.broadcast_to(v, (e.numel(),))) for v, e in zip(ubg, g)])
        rows = np.cumsum([0] + [e.numel() for e in g])
        groups = {}
        for k, label in enumerate(labels):
            if label is not None:
                groups.setdefault(label, []).extend(range(rows[k], rows[k + 1]))
        self.constraint_groups = {name: np.array(r) for name, r in groups.items()}
        return {"x": ca.vertcat(s, tau), "f": f, "g": ca.vertcat(*g)}, lbg, ubg, peak_terms

    def _tau_start(self, start: dict, peak_terms) -> np.ndarray:
        """Starting values of the epigraph variables: each peak term's value at the start."""
        return np.array([term_value(start, t) / self.norm[t] for t in peak_terms])

    def solve(self, theta_start=None, *, term_limits=None, echo=True, log_file=None, progress=()) -> StartResult:
        """One IPOPT run of the shooting NLP from ``theta_start`` (default: the configured start).

        ``term_limits``: term -> largest value (the term's own unit), for epsilon-constraint studies.
        ``echo``: IPOPT's own table on stdout (its log file gets it anyway); ``progress``: sinks of
        each iteration's row in physical terms (designopt.problems.progress); ``self.iteration_log``
        holds the recorder of the last solve.
        """
        design = self.cfg.design
        term_limits = dict(term_limits or {})
        theta_start = self.theta0 if theta_start is None else np.clip(np.asarray(theta_start, float),
                                                                      self.lower, self.upper)
        nlp, lbg, ubg, peak_terms = self._nlp(term_limits)
        hessian = "exact" if design.hessian == "finite-difference" else "limited-memory"
        opts = {"hessian_approximation": hessian, "max_iter": design.max_iter, "tol": design.tol,
                "acceptable_tol": design.acceptable_tol or 10 * design.tol, "acceptable_iter": 3,
                "acceptable_obj_change_tol": design.acceptable_obj_change_tol,
                "print_level": 5 if echo else 0, "sb": "yes"}
        if design.mu_init is not None:   # IPOPT honours mu_init only with the monotone update
            opts.update(mu_strategy="monotone", mu_init=design.mu_init)
        if log_file is not None:
            opts.update(output_file=str(log_file), file_print_level=5)
        start = self.evaluate(theta_start)
        tau0 = self._tau_start(start, peak_terms)
        x0, n = np.concatenate([theta_start / self.scale, tau0]), len(self.paths)
        # the last iterate, for an interrupted solve to be continued from (interrupts.RunInterrupted)
        decode = lambda x: np.clip(x[:n] * self.scale, self.lower, self.upper)   # noqa: E731
        labels = [t if isinstance(t, str) else (f"{t[0]}.{t[1]}" if t[0] is not None else t[1]) for t in peak_terms]
        self.iteration_log = IterationRecorder(
            self.paths, decode, lbg, ubg, self.constraint_groups, {t: n + k for k, t in enumerate(labels)},
            design.max_iter, reference="reference design" if design.reference is not None else "start",
            sinks=list(progress))
        last = interrupts.LastIterate("design_iterate", x0, lbg.size, decode=decode, on_iteration=self.iteration_log)
        solver = ca.nlpsol("design", "ipopt", nlp, {"ipopt": opts, "print_time": False, "iteration_callback": last})
        t0 = time.perf_counter()
        sol = interrupts.solve_or_interrupt(
            solver, last, x0=x0, lbx=np.concatenate([self.lower / self.scale, np.zeros(len(peak_terms))]),
            ubx=np.concatenate([self.upper / self.scale, np.full(len(peak_terms), np.inf)]), lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        x = np.asarray(sol["x"]).ravel()
        self.last_solution = {"x": x, "lam_g": np.asarray(sol["lam_g"]).ravel()}  # IPOPT's primal-dual point
        theta = np.clip(x[:len(self.paths)] * self.scale, self.lower, self.upper)
        final = self.evaluate(theta)
        feasible = self.feasible(final) and all(
            term_value(final, t) <= limit * (1 + 1e-4) for t, limit in term_limits.items())
        return StartResult(start=theta_start, theta=theta, objective=self.objective(final),
                           status=stats["return_status"], success=bool(stats["success"]),
                           iterations=int(stats["iter_count"]), wall_time_s=wall, feasible=feasible,
                           history=list(self.iteration_log.rows))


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
    transcription: str = "shooting"
    active_bounds: list = field(default_factory=list)
    active_constraints: list = field(default_factory=list)
    starts: list = field(default_factory=list)        # StartResult.to_dict() of every start
    n_best: int = 1                                   # starts that reached the best value
    lower_unconverged: list = field(default_factory=list)   # starts (0-based) stopped early below the best
    normalization: dict = field(default_factory=dict)
    weights: dict = field(default_factory=dict)
    collocation: Optional[dict] = None                # the collocation passes and the reduction's error
    violated: dict = field(default_factory=dict)      # constraint -> violation (its unit) at the final design
    reference: Optional[dict] = None                  # design.reference: name, set, `simulate` metrics, objective
    scenario_normalization: Optional[dict] = None     # robust: scenario -> term -> normalization
    history: list = field(default_factory=list)       # the best start's progress rows (designopt.problems.progress)
    best_start: int = 0                               # its index (0: the configured start)

    def config(self, cfg: Config, theta=None) -> Config:
        theta = self.final if theta is None else theta
        for path, value in zip(self.paths, theta):
            cfg = replace_path(cfg, path, float(value))
        return cfg


def design_problem(cfg: Config, norm: Optional[dict] = None) -> DesignProblem:
    """The design problem of a config: robust over design.scenarios when it lists any
    (designopt.problems.robust), else the nominal one."""
    if cfg.design is not None and cfg.design.scenarios:
        from designopt.problems.robust import RobustDesignProblem
        return RobustDesignProblem(cfg, norm)
    return DesignProblem(cfg, norm)


def _solve_in_worker(cfg: Config, norm: dict, theta_start, log_file, report: Optional[WorkerProgress] = None,
                     k: int = 0, n: int = 1) -> StartResult:
    """A worker process's start k of n: its own model (CasADi objects do not cross processes), its
    progress sinks built here from ``report``."""
    interrupts.check()   # a start queued to a worker the interrupt already reached is not begun
    try:
        return design_problem(cfg, norm).solve(theta_start, echo=False, log_file=log_file,
                                               progress=report.sinks(k, n) if report else ())
    except Exception as err:  # a start that fails is reported, the others go on
        return StartResult(start=np.asarray(theta_start, float), theta=np.asarray(theta_start, float),
                           objective=float("nan"), status="Error", success=False, iterations=0, wall_time_s=0.0,
                           feasible=False, error=f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")


def _run_starts(problem: DesignProblem, points: np.ndarray, *, echo, log_dir, say, progress=(),
                worker_progress: Optional[WorkerProgress] = None) -> list[StartResult]:
    """The multi-start runs: in this process (the first's IPOPT log on the terminal if ``echo``, its
    iterations to the ``progress`` sinks) or in worker processes (each reporting as
    ``worker_progress`` says)."""
    ms = problem.cfg.design.multistart
    workers = ms.workers or os.cpu_count() or 1
    log = (lambda k: None) if log_dir is None else (
        lambda k: log_dir / ("ipopt.log" if k == 0 else f"ipopt_start_{k:02d}.log"))
    results: list = [None] * len(points)
    if len(points) == 1 or workers == 1:
        try:
            for k, pt in enumerate(points):
                results[k] = problem.solve(pt, echo=echo and k == 0, log_file=log(k),
                                           progress=progress if k == 0 else ())
                say(f"start {k + 1}/{len(points)}: {results[k].status}, objective {results[k].objective:.5g}")
        except KeyboardInterrupt as err:
            raise _interrupted_starts(err, {}, results, points) from None
        return results
    # spawn: a fresh interpreter per worker (fork would copy CasADi and SUNDIALS state)
    with ProcessPoolExecutor(max_workers=min(workers, len(points)), mp_context=get_context("spawn"),
                             initializer=interrupts.start_worker, initargs=watch_args()) as pool:
        futures = {pool.submit(_solve_in_worker, problem.cfg, problem.norm, pt, log(k), worker_progress, k,
                               len(points)): k
                   for k, pt in enumerate(points)}
        try:
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                say(f"start {k + 1}/{len(points)}: {results[k].status}, objective {results[k].objective:.5g}"
                    + (f" ({results[k].error})" if results[k].error else ""))
        except (Exception, KeyboardInterrupt) as err:
            interrupt = interrupts.as_interrupt(err)
            if interrupt is None:
                raise
            raise _interrupted_starts(interrupt, futures, results, points) from None
    return results


#: seconds an interrupted multi-start waits for its workers' last iterates
_WORKERS_STOP_S = 10.0


def _interrupted_starts(err, futures: dict, results: list, points: np.ndarray) -> interrupts.RunInterrupted:
    """An interrupted multi-start (``err``: this process's interrupt, or a start's): the workers
    stop too (each solve hands back its last iterate), and the best point known, a finished
    start's or a stopped one's (lowest objective), is the last iterate; the configured start if
    none is known."""
    from concurrent.futures import wait
    if not isinstance(err, interrupts.Interrupted):   # a KeyboardInterrupt without our handlers
        err = interrupts.Interrupted(signal.SIGINT)
    if futures:
        interrupts.forward_to_workers(err.signum)
        for fut in futures:
            fut.cancel()   # starts not begun yet
        wait(futures, timeout=_WORKERS_STOP_S)
        for worker in multiprocessing.active_children():   # they have handed back what they had: no need to wait
            worker.kill()
    known = [(r.objective, r.theta, r.iterations) for r in results if r is not None and r.feasible]
    stopped_starts = [err] + [fut.exception(timeout=0) for fut in futures if fut.done() and not fut.cancelled()]
    for stopped in stopped_starts:
        if isinstance(stopped, interrupts.RunInterrupted) and stopped.iterations > 0:
            known.append((stopped.objective, stopped.last_iterate, stopped.iterations))
    known = [k for k in known if np.isfinite(k[0])]
    objective, theta, iterations = min(known, key=lambda k: k[0]) if known else (math.nan, points[0], 0)
    return interrupts.RunInterrupted(err.signum, theta, iterations, objective)


def optimize(cfg: Config, *, log_file=None, echo=True, say=print, progress=(), notice=None,
             worker_progress: Optional[WorkerProgress] = None) -> DesignResult:
    """Solve the design problem of ``cfg`` (its transcription, its starts); the best start wins:
    lowest objective among converged feasible starts, else among feasible ones, else all.
    ``progress``: sinks of the first start's iterations when it runs in this process (shooting;
    designopt.problems.progress); ``worker_progress``: the same for starts in worker processes;
    ``notice``: where the collocation's pass lines go (default: stdout if ``echo``)."""
    problem = design_problem(cfg)
    design = cfg.design
    t0 = time.perf_counter()
    collocation_report = None
    if design.transcription == "collocation":
        from designopt.problems.collocation import solve_collocation
        col = solve_collocation(cfg, problem.paths, theta0=problem.theta0, scale=problem.scale, lower=problem.lower,
                                upper=problem.upper, norm=problem.norm, weights=problem.weights, echo=echo,
                                log_file=log_file, notice=notice)
        final = problem.evaluate(col.theta)
        best = StartResult(start=problem.theta0, theta=col.theta, objective=problem.objective(final),
                           status=col.status, success=col.success, iterations=col.iterations,
                           wall_time_s=col.wall_time_s, feasible=problem.feasible(final))
        starts = [best]
        collocation_report = {"passes": col.passes, "n_variables": col.n_variables,
                              "reduction_error": col.reduction_error, "history": col.history}
    else:
        points = np.vstack([problem.theta0[None, :], latin_hypercube(
            problem.lower, problem.upper, design.multistart.starts - 1, design.multistart.seed)]) \
            if design.multistart.starts > 1 else problem.theta0[None, :]
        log_dir = None if log_file is None else log_file.parent
        starts = _run_starts(problem, points, echo=echo, log_dir=log_dir,
                             say=say if design.multistart.starts > 1 else (lambda *_: None), progress=progress,
                             worker_progress=worker_progress)
        ranked = ([r for r in starts if r.success and r.feasible] or [r for r in starts if r.feasible]
                  or [r for r in starts if np.isfinite(r.objective)] or starts)
        best = min(ranked, key=lambda r: r.objective if np.isfinite(r.objective) else np.inf)
    wall = time.perf_counter() - t0
    final = problem.evaluate(best.theta)
    tol = _SAME_OPTIMUM * max(abs(best.objective), 1e-12)
    n_best = sum(1 for r in starts if r.feasible and np.isfinite(r.objective) and abs(r.objective - best.objective) <= tol)
    # a start that stopped early (an iteration or time limit) below the converged best: a better
    # design without IPOPT's certificate; the command saves it and says so
    lower = [k for k, r in enumerate(starts) if r.feasible and not r.success and r.objective < best.objective - tol]
    return DesignResult(
        paths=problem.paths, lower=problem.lower, upper=problem.upper, initial=problem.theta0, final=best.theta,
        objective_initial=problem.objective(problem.baseline), objective_final=problem.objective(final),
        metrics_initial=problem.baseline, metrics_final=final, status=best.status,
        success=best.success and best.feasible, iterations=best.iterations, wall_time_s=wall,
        transcription=design.transcription, active_bounds=problem.active_bounds(best.theta),
        active_constraints=problem.active_constraints(final), starts=[r.to_dict() for r in starts], n_best=n_best,
        lower_unconverged=lower,
        normalization={t: problem.norm[t] for t in problem.weights}, weights=dict(problem.weights),
        collocation=collocation_report,
        violated={k: v for k, v in problem.violations(final).items() if v > 0 and not problem.feasible(final)},
        reference=None if problem.reference is None else {
            "name": design.reference.name, "set": dict(design.reference.set), "metrics": problem.reference,
            "objective": simulated_objective(problem.reference, problem.weights, problem.norm)},
        scenario_normalization=({name: {t: p.norm[t] for t in problem.weights} for name, p in problem.scenarios.items()}
                                if design.scenarios else None),
        history=best.history, best_start=next(k for k, r in enumerate(starts) if r is best))
