"""The design terms: what each objective term and constraint is, how the design model's metrics
give its value (``summarize``, ``term_value``) and how `simulate`'s metrics measure it
(``SIMULATED_TERM``, ``simulated_objective``, ``simulated_violations``), the one vocabulary the
shooting and collocation transcriptions, robust design and Pareto studies share."""
from __future__ import annotations

from typing import Optional

import numpy as np

from designopt.config import Config, reference_config
from designopt.model import dispersion
from designopt.model import robot as robot_model
from designopt.problems.design import COMPRESSIONS, TRACKED, WHEEL_LOADS
from designopt.simulation.robot_run import simulate
from designopt.units import si_unit

#: terms taken as epigraph variables (peaks: non-smooth maxima over time or rounds)
PEAK_TERMS = ("pitch", "x", "muzzle", "recoil_travel", "suspension_travel", "dispersion_spread")


#: term -> its key in ``summarize``'s output (the other terms: f"{term}_peak" or the term itself)
TERM_KEY = {"recoil_travel": "recoil_travel_m", "suspension_travel": "suspension_travel_m",
             "dispersion_spread": "dispersion_extreme_spread_mm", "dispersion_mean_radius": "dispersion_mean_radius_mm"}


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


#: the SI unit of each objective term
TERM_UNITS = {"pitch": "rad", "x": "m", "pitch_rms": "rad", "x_rms": "m", "muzzle": "rad", "recoil_travel": "m",
              "suspension_travel": "m", "dispersion_spread": "m", "dispersion_mean_radius": "m"}


def metric_unit(name: str) -> str:
    """The SI unit of a design metric (``summarize``'s names): the unit its name ends in
    (``wheel_load_min_N``), else its term's (``pitch_peak``, ``x_rms``: TERM_UNITS)."""
    return si_unit(name)[1] or TERM_UNITS.get(name.removesuffix("_peak"), "-")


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
    if term in TERM_KEY:
        return summary[TERM_KEY[term]]
    return summary[f"{term}_peak"] if term in PEAK_TERMS else summary[term]
