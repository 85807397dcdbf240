"""Key-parameter ranking: local exact sensitivities and global Sobol' indices.

Local. At a config's design point theta_0 (the config's own values), the normalized sensitivity
(elasticity) of a metric J to a model parameter p is

    e = d ln J / d ln p = (dJ/dp) p / J,

so a 1 % change of p changes J by about e %. dJ/dp is exact: ``DesignModel.metric_function``
(designopt.problems.design) makes every parameter a CasADi symbol and differentiates through the
event-driven transient (designopt.engine.hybrid: event times by the implicit-function theorem, peaks by
the envelope theorem, the rest state by its rootfinder). The adjoint through the full weapon
graph fails, so the Jacobian is taken in forward mode: its cost grows with the number of
parameters (one CVODES sensitivity direction each); ``LocalSensitivity.timing`` reports it.

Parameters with a value of 0 have no elasticity: theirs is dJ/dp * scale / J with a reference
size ``sensitivity.scales[path]`` from the config. Without one, a parameter at 0 named in
``sensitivity.parameters`` is not ranked and only dJ/dp is reported; in the automatic list it is
left out (and listed). A metric of value 0 (e.g. an azimuth error at 0 deg azimuth) has no
elasticity either; dJ/dp is reported.

Metrics (``summary_definitions``, the quantities ``designopt.problems.optimize.summarize``
gives): the peak |pitch| and |x| from rest (and recoil and suspension travel where the model
tracks them) are the larger of the maximum above and the minimum below the rest state; the
derivative of a max (min) is the active candidate's, which is reported with the relative gap to
the runner-up (a derivative is one-sided where that gap is ~0). The muzzle error of a round is
the angle between the bore lines at the projectile's exit and at rest (from its haversine,
designopt.model.dispersion), differentiated by the chain rule.

Which parameters (``model_parameters``): every numeric leaf (a float; not an int, a flag, a
choice or null) of the sections the coupled model is built from (robot, ground, weapon), less
``NUMERICAL`` (smoothing widths and gates of the numerics, a validity limit) and
``NOT_DIFFERENTIABLE`` (the contact exponents, whose derivative is NaN while a contact is open):
not ranked until the model handles them. (The model reads no config value through math.*, where
a CasADi symbol silently becomes NaN: the suspension inclinations and the adiabatic index are
read through ca.cos and ** 0.5.) Every other
float builds as a CasADi symbol with a finite model and finite derivatives at the initial state
(checked one by one for configs/paper_single_15deg.yaml, geometry and the ballistic start state
included). Optional values left null choose the structure and are not numbers (e.g. a massless
hub, a direct ground). The aim, the firing schedule, the simulation and integration settings are
scenario and solver choices, not model parameters. Parameters that no expression of the built
model depends on (a structurally zero Jacobian column: the lateral ground k_y with y locked, the
elastic-mount constants on a rigid mount) are listed as unused, not ranked. ``TIED`` paths hold
one physical quantity twice (Config.check keeps them equal): they move together, and their
derivative is the sum of the two partial ones (chain rule).

Global. Over independent uniform ranges (``sensitivity.sobol``), first-order and total Sobol'
indices by SALib (``pip install designopt[sobol]``): Saltelli's scrambled Sobol'-sequence sample
of N (D + 2) points, the Saltelli (2010) first-order and Jansen (1999) total-order estimators,
bootstrap confidence intervals. SALib because it is maintained, widely used, and implements
exactly these standard estimators with their bootstrap (no home-grown statistics to validate).
Model runs go through ``designopt.simulation.robot_run.simulate`` (worker processes, spawned, when
``workers`` > 1). The global ranking is compared with the local one by the linear prediction of
the first-order index from the exact gradient, S_lin,i = (g_i sigma_i)^2 / sum_j (g_j sigma_j)^2,
sigma_i = (upper - lower) / sqrt(12) the standard deviation of the uniform range, and Spearman's
rank correlation between S_lin and ST.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from designopt.config import Config
from designopt.design_terms import TERMS
from designopt.model import dispersion
from designopt.model import robot as robot_model
from designopt.problems.design import WHEEL_LOADS, DesignModel
from designopt.problems.sobol import (SobolResult, _salib, linear_first_order, model_evaluator,  # noqa: F401
                                      sobol_indices, spearman)
from designopt.problems.terms import SIMULATED_METRIC
from designopt.schema import ConfigError, get_path
from designopt.simulation.parameters import (MODEL_SECTIONS, NOT_DIFFERENTIABLE, NUMERICAL, TIED,  # noqa: F401
                                             model_parameters, numeric_leaves)
from designopt.simulation.robot_run import require_standing

# --------------------------------------------------------------------------- the parameters


def check_parameters(cfg: Config, paths: Sequence[str], file: str, key: str) -> None:
    """Each path must name a numeric model parameter of ``cfg``."""
    allowed = set(model_parameters(cfg))
    for i, path in enumerate(paths):
        where = f"{key}[{i}]"
        try:
            value = get_path(cfg, path, file=file)
        except ConfigError as err:
            raise ConfigError(file, where, path, "a config key path", reason=err.reason or err.expected) from None
        if path not in allowed:
            why = ("its twin " + next(k for k, ts in TIED.items() if path in ts) + " is ranked instead"
                   if any(path in ts for ts in TIED.values()) else
                   "a numerical setting, not a model parameter" if path.rsplit(".", 1)[-1] in NUMERICAL else
                   "not differentiable yet: " + NOT_DIFFERENTIABLE[path.rsplit(".", 1)[-1].split("[")[0]]
                   if path.rsplit(".", 1)[-1].split("[")[0] in NOT_DIFFERENTIABLE else
                   "the key path of a number under robot, ground or weapon")
            raise ConfigError(file, where, path, "a numeric model parameter",
                              reason=f"{path} (= {value!r}) is not a numeric model parameter: {why}")


# --------------------------------------------------------------------------- summary metrics


def summary_definitions(raw_names: Sequence[str], rounds: int) -> dict:
    """Summary metric -> (kind, raw metric names): kind 'max' / 'min' over candidates, 'same' (one
    raw metric), 'angle' (the muzzle error of a round, from its haversine), 'angle-max' (the
    largest over rounds)."""
    have = set(raw_names)
    out = {}
    for t in TERMS.values():   # the terms of designopt.design_terms the raw metrics have
        raw = (tuple(f"{s}_{side}" for s in t.signals for side in ("above", "below")) if t.kind == "peak"
               else (f"{t.signals[0]}_rms",) if t.kind == "rms" else ())
        if raw and have.issuperset(raw):
            out[t.summary_key] = ("max" if t.kind == "peak" else "same", raw)
    out["wheel_load_min_N"] = ("min", tuple(f"{w}_min_N" for w in WHEEL_LOADS))
    out["static_sinkage_max_m"] = ("max", tuple(f"{w}_sinkage_m" for w in robot_model.WHEELS))
    havs = tuple(f"muzzle_haversine_{k}" for k in range(rounds))
    for k, hav in enumerate(havs):
        out[f"muzzle_error_rad_{k}"] = ("angle", (hav,))
    out["muzzle_peak"] = ("angle-max", havs)
    return out


def summarize_with_gradient(raw: dict, jac: dict, rounds: int) -> dict:
    """Summary metric -> {value, gradient (dJ/dtheta), active candidate, gap to the runner-up}.

    ``raw``: raw metric -> value, ``jac``: raw metric -> dm/dtheta (design.py's metric_names).
    A max / min takes the derivative of its active candidate; the pointing error theta =
    2 asin(sqrt(h)) of its haversine h the chain rule d theta = dh / sqrt(h (1 - h)).
    """
    out = {}
    for name, (kind, cands) in summary_definitions(list(raw), rounds).items():
        if kind in ("angle", "angle-max"):
            rows = []
            for hav in cands:
                h = raw[hav]
                g = jac[hav] / math.sqrt(h * (1 - h)) if h > 0 else np.zeros_like(jac[hav])
                rows.append((hav.replace("haversine", "error_rad"), float(dispersion.pointing_error(h)), g))
        else:
            rows = [(c, raw[c], jac[c]) for c in cands]
        if kind == "min":
            order = sorted(rows, key=lambda r: r[1])
        else:
            order = sorted(rows, key=lambda r: -r[1])
        best = order[0]
        gap = (abs(best[1] - order[1][1]) / max(abs(best[1]), 1e-300)) if len(order) > 1 else None
        out[name] = {"value": float(best[1]), "gradient": np.asarray(best[2], float).ravel(),
                     "active": best[0] if len(rows) > 1 else None, "gap": gap}
    return out


# --------------------------------------------------------------------------- local sensitivities


@dataclass
class LocalSensitivity:
    """Exact local sensitivities of the summary metrics at a design point."""
    paths: list                  # ranked parameters (tied twins folded in)
    values: np.ndarray           # their values at the design point
    reference: np.ndarray        # p, or sensitivity.scales[p] where p = 0, else NaN
    unused: list                 # parameters no model expression depends on (not ranked)
    zero: list                   # parameters at 0 without a reference size, left out (not ranked)
    metrics: dict                # summary metric -> {value, gradient, active, gap, elasticity}
    timing: dict = field(default_factory=dict)

    def elasticity(self, metric: str) -> np.ndarray:
        return self.metrics[metric]["elasticity"]

    def ranking(self, metric: str) -> list[tuple[str, float]]:
        """(path, elasticity) by decreasing |elasticity|; undefined ones (NaN) left out."""
        e = self.elasticity(metric)
        keep = [i for i in np.argsort(-np.abs(np.nan_to_num(e, nan=-1.0))) if np.isfinite(e[i])]
        return [(self.paths[i], float(e[i])) for i in keep]


def _structurally_used(dm: DesignModel) -> np.ndarray:
    """Which parameters some expression of the built model depends on (phase right-hand sides,
    guards, transitions, signals, the initial state): nonzero columns of the Jacobian sparsity."""
    n = dm.model.p.numel()
    used = np.zeros(n, dtype=bool)
    fns = [dm.model.x0] + list(dm.model.signals.values())
    for ph in dm.model.system.phases.values():
        fns += [f for f in (ph.rhs, ph.guard, ph.armed, ph.transition, *ph.splits) if f is not None]
    for fn in fns:
        i_p = fn.n_in() - 1  # (x, p) or (p,)
        sp = fn.sparsity_jac(i_p, 0)
        col = np.asarray(sp.colind())
        used |= col[1:] > col[:-1]
    return used


def local_sensitivities(cfg: Config, paths: Optional[Sequence[str]] = None, scales: Optional[dict] = None,
                        include: Sequence[str] = ()) -> LocalSensitivity:
    """Exact d ln J / d ln p of every summary metric at the config's design point (``paths``, or
    every model parameter, plus ``include``, e.g. the Sobol' ranges)."""
    scales = dict(scales or {})
    zero = []
    if paths is None:  # every model parameter; those at 0 only with a reference size (module docstring)
        paths = model_parameters(cfg)
        zero = [p for p in paths if get_path(cfg, p) == 0 and p not in scales and p not in include]
        paths = [p for p in paths if p not in zero]
    paths = list(paths) + [p for p in include if p not in paths]
    expanded = [q for p in paths for q in (p, *TIED.get(p, ()))]
    t0 = time.perf_counter()
    dm = DesignModel.build(cfg, expanded)
    t_build = time.perf_counter() - t0
    used_x = _structurally_used(dm)
    rounds = cfg.firing.rounds
    F = dm.metric_function(rounds)
    t0 = time.perf_counter()
    try:
        raw_values = np.asarray(F(dm.theta)).ravel()
    except RuntimeError:
        if F.last_error is not None:  # the simulation failed: say where, not CasADi's wrapper
            raise F.last_error from None
        raise
    t_value = time.perf_counter() - t0
    t0 = time.perf_counter()
    J = F.jacobian_at(dm.theta)
    t_jac = time.perf_counter() - t0
    # fold tied twins into their parameter (chain rule: the sum of the partial derivatives)
    cols, used = [], []
    for p in paths:
        idx = [expanded.index(q) for q in (p, *TIED.get(p, ()))]
        cols.append(J[:, idx].sum(axis=1))
        used.append(bool(used_x[idx].any()))
    J = np.stack(cols, axis=1) if cols else np.zeros((raw_values.size, 0))
    used = np.array(used, dtype=bool)
    values = np.array([dm.theta[expanded.index(p)] for p in paths])
    names = dm.metric_names(rounds)
    summary = summarize_with_gradient(dict(zip(names, raw_values)), dict(zip(names, J)), rounds)
    ranked = [i for i in range(len(paths)) if used[i]]
    reference = np.array([v if v != 0 else scales.get(p, np.nan) for p, v in zip(paths, values)])
    for m in summary.values():
        g = m["gradient"][ranked]
        m["gradient"] = g
        m["elasticity"] = g * reference[ranked] / m["value"] if m["value"] != 0 else np.full(len(ranked), np.nan)
    return LocalSensitivity(
        paths=[paths[i] for i in ranked], values=values[ranked], reference=reference[ranked],
        unused=[paths[i] for i in range(len(paths)) if not used[i]], zero=zero, metrics=summary,
        timing={"build_s": t_build, "simulation_s": t_value, "jacobian_s": t_jac, "n_parameters": len(expanded),
                "jacobian_over_simulation": t_jac / max(t_value, 1e-300)})


def compare_rankings(local: LocalSensitivity, sobol: SobolResult) -> dict:
    """Per output: the linear (local) prediction of S1 beside the global S1 and ST, and Spearman's
    rank correlation of the local prediction with ST."""
    out = {}
    idx = [local.paths.index(p) if p in local.paths else None for p in sobol.names]
    for o in sobol.outputs:
        g = np.array([local.metrics[o]["gradient"][i] if i is not None else 0.0 for i in idx])
        s_lin = linear_first_order(g, sobol.bounds)
        out[o] = {"parameters": sobol.names, "S_linear": s_lin.tolist(), "S1": sobol.indices[o]["S1"].tolist(),
                  "ST": sobol.indices[o]["ST"].tolist(),
                  "spearman_linear_vs_ST": spearman(s_lin, sobol.indices[o]["ST"])}
    return out


def check_sensitivity(cfg: Config, file: str) -> None:
    """Reject a config `sensitivity` cannot run, before anything is written."""
    if cfg.robot is None:
        raise ConfigError(file, "robot", None, "a robot section (and ground)",
                          reason="missing required section; `designopt sensitivity` needs robot: and ground:")
    require_standing(cfg, file)
    sens = cfg.sensitivity
    if sens is None:
        return
    check_parameters(cfg, sens.parameters, file, "sensitivity.parameters")
    for path, scale in sens.scales.items():
        check_parameters(cfg, [path], file, "sensitivity.scales")
    if sens.sobol is not None:
        check_parameters(cfg, [r.path for r in sens.sobol.ranges], file, "sensitivity.sobol.ranges")


def rank_parameters(cfg: Config, *, say=lambda *_: None, notice=lambda *_: None, on_local=None):
    """`designopt sensitivity`'s study of ``cfg``: the exact local sensitivities of every metric
    (``cfg.sensitivity.parameters``, or every numeric parameter, and the Sobol' ranges), then,
    with ``cfg.sensitivity.sobol``, Sobol' indices by `simulate` over the ranges. Returns (local,
    None or (SobolResult, compare_rankings)). ``on_local(local)`` is called before the Sobol'
    runs; ``say`` gets the stage lines, ``notice`` the Sobol' progress lines."""
    settings = cfg.sensitivity
    paths = list(settings.parameters) if settings is not None and settings.parameters else None
    scales = dict(settings.scales) if settings is not None else {}
    sobol_cfg = settings.sobol if settings is not None else None
    include = [r.path for r in sobol_cfg.ranges] if sobol_cfg is not None else []   # the local covers the ranges
    if sobol_cfg is not None:
        _salib()  # before any work: a clear message naming the extra
    say("designopt sensitivity: exact Jacobian through the transient ...")
    local = local_sensitivities(cfg, paths, scales, include)
    if on_local is not None:
        on_local(local)
    if sobol_cfg is None:
        return local, None
    outputs = [o for o in SIMULATED_METRIC if o in local.metrics]
    names = [r.path for r in sobol_cfg.ranges]
    bounds = [(r.lower, r.upper) for r in sobol_cfg.ranges]
    say(f"designopt sensitivity: Sobol' indices, {sobol_cfg.samples * (len(names) + 2)} model runs ...")
    evaluate = model_evaluator(cfg, names, outputs, sobol_cfg.workers, say=notice)
    res = sobol_indices(names, bounds, evaluate, outputs, samples=sobol_cfg.samples, seed=sobol_cfg.seed,
                        resamples=sobol_cfg.resamples, confidence_level=sobol_cfg.confidence_level)
    if res.failed:
        say(f"designopt sensitivity: WARNING: {res.failed} of {res.runs} model runs failed; the Sobol' indices of "
            "the affected outputs are NaN (narrow the ranges)")
    return local, (res, compare_rankings(local, res))
