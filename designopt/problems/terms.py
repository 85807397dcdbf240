"""The design terms evaluated: how the design model's metrics give each term's value
(``summarize``, ``term_value``) and how `simulate`'s metrics measure it (``simulated_term``,
``simulated_objective``, ``simulated_violations``), for the shooting and collocation
transcriptions, robust design and Pareto studies. What each term is: designopt.design_terms."""
from __future__ import annotations

from typing import Optional

import numpy as np

from designopt.config import Config, reference_config
from designopt.design_terms import COMPRESSIONS, TERMS
from designopt.model import dispersion
from designopt.model import robot as robot_model
from designopt.problems.design import RMS_SIGNALS, WHEEL_LOADS
from designopt.simulation.robot_run import simulate
from designopt.units import si_unit

#: terms taken as epigraph variables (peaks: non-smooth maxima over time, signals, rounds or pairs)
PEAK_TERMS = tuple(n for n, t in TERMS.items() if t.epigraph)
#: the unit of each objective term's value (SI; mm for the group on the target, as its values)
TERM_UNITS = {n: t.unit for n, t in TERMS.items()}
#: objective term -> the `designopt simulate` metric that measures it (a list: its largest entry)
SIMULATED_TERM = {n: t.simulated for n, t in TERMS.items()}
#: design summary metric -> the `simulate` metric that measures it: every term's, and the constraints'
SIMULATED_METRIC = {**{t.summary_key: t.simulated for t in TERMS.values()},
                    "wheel_load_min_N": "wheel_load_min_N", "mount_travel_m": "mount_travel_max_m",
                    "static_sinkage_max_m": "static_sinkage_max_m"}


def peak_value(values: dict, signals) -> Optional[float]:
    """The largest deviation from rest over ``signals`` (their located ``*_above`` / ``*_below``
    extremes); None when the design model does not track them."""
    if not all(f"{s}_above" in values for s in signals):
        return None
    return max(values[f"{s}_{side}"] for s in signals for side in ("above", "below"))


def summarize(values: dict, rounds: int, range_m: Optional[float] = None) -> dict:
    """The design metrics a user reads (SI): peaks, RMS, muzzle error, loads, travels, sinkage;
    with ``range_m`` (the target's, m) the burst's group on the target (dispersion, mm and mil)."""
    peaks = {t.summary_key: peak_value(values, t.signals) for t in TERMS.values() if t.kind == "peak"}
    out = {k: v for k, v in peaks.items() if v is not None}   # pitch and x always; the others when tracked
    out.update({f"{d}_rms": values[f"{d}_rms"] for d in RMS_SIGNALS})
    errors = [float(dispersion.pointing_error(values[f"muzzle_haversine_{k}"])) for k in range(rounds)]
    out["muzzle_peak"] = max(errors)
    out["muzzle_error_rad_by_round"] = errors
    out["wheel_load_min_N"] = min(values[f"{w}_min_N"] for w in WHEEL_LOADS)
    droop = [values[f"{c}_min_m"] for c in COMPRESSIONS if f"{c}_min_m" in values]
    if droop:   # a unit's least compression from its free length: below 0 its droop stop engages
        out["suspension_compression_min_m"] = min(droop)
    out["static_sinkage_max_m"] = max(values[f"{w}_sinkage_m"] for w in robot_model.WHEELS)
    if "recoil_above" in values:
        rest = values["recoil_rest_m"]   # from the free position, positive rearward
        out["mount_travel_m"] = max(rest + values["recoil_above"], values["recoil_below"] - rest)
        out["mount_return_m"] = max([abs(values[f"recoil_at_next_round_m_{k}"]) for k in range(rounds - 1)],
                                    default=0.0)
    if range_m is not None:
        out.update(dispersion.group_summary(impact_points(values, rounds), range_m))
    return out


def impact_points(values: dict, rounds: int) -> list:
    """[(H_k, V_k)] (m): each round's impact on the target from the design metrics."""
    return [(values[f"dispersion_horizontal_m_{k}"], values[f"dispersion_vertical_m_{k}"]) for k in range(rounds)]


_SUMMARY_UNITS = {t.summary_key: t.unit for t in TERMS.values()}


def metric_unit(name: str) -> str:
    """The SI unit of a design metric (``summarize``'s names): the unit its name ends in
    (``wheel_load_min_N``), else its term's (``pitch_peak``, ``x_rms``: designopt.design_terms)."""
    return si_unit(name)[1] or _SUMMARY_UNITS.get(name, "-")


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


def simulate_reference(cfg: Config, sim=simulate) -> dict:
    """The reference design of ``cfg`` (design.reference) run by `simulate` in the config's case:
    its metrics (``sim``: the simulate to use, e.g. a robot_run.Simulations its report shares)."""
    return sim(reference_config(cfg)).metrics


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
    return summary[TERMS[term].summary_key]
