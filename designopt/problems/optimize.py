"""Design optimization by IPOPT: the design problem, its shooting transcription, and multi-start.

The NLP, in scaled design variables s = theta / scale (``DesignProblem``):

    minimize    sum_k w_k J_k / J_k,ref      J over designopt.design_terms, w relative (sum 1)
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
``collocation`` (designopt.problems.collocation); designopt.problems.solve runs either, and the
multi-start (the configured start plus a Latin hypercube over the bounds, in worker processes;
the best converged start wins). The terms' vocabulary is designopt.problems.terms, the checks of
the design section designopt.problems.design_config.
"""
from __future__ import annotations

import copy
import functools
from typing import Optional

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.design_terms import OBJECTIVE_TERMS, TERMS
from designopt.model import dispersion
from designopt.model import robot as robot_model
from designopt.problems.design import WHEEL_LOADS, DesignModel
from designopt.problems.design_config import check_design, design_start
from designopt.problems.shooting import ShootingProblem
from designopt.problems.terms import (PEAK_TERMS, impact_points, reference_norm, simulate_reference, summarize,
                                      term_value)
from designopt.schema import replace_path
from designopt.simulation.robot_run import Simulations

#: the scale of the droop-stop constraints' rows (m): about the units' static compression
_DROOP_SCALE_M = 1e-3
#: relative distance to a bound or a limit at which it is reported active
_ACTIVE = 1e-4
#: a constraint violated by at most this, relative to its limit (or to the mean static wheel load),
#: is met: IPOPT's default constr_viol_tol on the NLP's scaled constraints
FEASIBLE_RTOL = 1e-4


class DesignProblem(ShootingProblem):
    """The design NLP of a config: variables, normalized objective, constraints (shooting)."""

    def __init__(self, cfg: Config, norm: Optional[dict] = None, simulations: Optional[Simulations] = None):
        check_design(cfg, "config")
        design = cfg.design
        self.cfg = cfg
        #: the `simulate` runs of this problem (its reference), which its report reuses
        self.simulations = Simulations() if simulations is None else simulations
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
        #: the reference design's `simulate` metrics (design.reference; None: the start is the reference,
        #: or ``norm`` was given, as to a worker process)
        self.reference = None
        if norm is None:   # a worker process gets it (``worker_norm``), and measures no baseline of its own
            norm = {t: max(term_value(self.baseline, t), 1e-12) for t in OBJECTIVE_TERMS
                    if TERMS[t].summary_key in self.baseline}
            if design.reference is not None:
                self.reference = simulate_reference(cfg, self.simulations)
                norm.update(reference_norm(self.reference, norm))
        self.norm = norm
        # wheel loads are scaled by the baseline's mean static load
        self.load_scale = float(np.mean(list(self.dm.model.rest["wheel_loads"].values())))

    @functools.cached_property
    def baseline(self) -> dict:
        """Every design metric at the configured start."""
        return self.evaluate(self.theta0)

    @property
    def worker_norm(self) -> dict:
        """What a worker process needs to rebuild this problem without measuring its baseline or
        its reference: ``design_problem(cfg, problem.worker_norm)``."""
        return self.norm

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

    def for_objective(self, term: str) -> "DesignProblem":
        """The same problem (model, metric function, baseline and normalization) minimizing
        ``term`` alone: a point of a Pareto study, without rebuilding anything."""
        out = copy.copy(self)
        out.cfg, out.weights = replace_path(self.cfg, "design.weights", {term: 1.0}), {term: 1.0}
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

    def feasible(self, metrics: dict, rtol: float = FEASIBLE_RTOL) -> bool:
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
        for t in self.weights:   # a peak of one signal: which of its extremes sets it
            signals = TERMS[t].signals if TERMS[t].kind == "peak" else ()
            if len(signals) == 1:
                sides = [s for s in ("above", "below") if metrics[f"{signals[0]}_{s}"] >= 0.999 * term_value(metrics, t)]
                out.append(f"peak |{signals[0]}| set by its extreme {' and '.join(sides)} the rest state")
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

    # ------------------------------------------------------------------ the shooting NLP

    def _term_rows(self, m, idx: dict, tau, peak_terms, used, add) -> dict:
        """Term -> its normalized value in the NLP: each epigraph term's variable (``tau``), its
        rows added by ``add`` (below 0: below the variable), and the smooth terms among ``used``."""
        term = {}
        for k, t in enumerate(peak_terms):   # the epigraph terms (design_terms: peak, muzzle, spread)
            term[t], kind = tau[k], TERMS[t].kind
            if kind == "spread":
                # ES = max over pairs |P_i - P_j|: an epigraph over the smooth squared distances (mm^2)
                points = impact_points({n: m[i] for n, i in idx.items() if n.startswith("dispersion_")}, self.rounds)
                for d2 in dispersion.pair_distances_sq(points):
                    add(1e6 * d2 / self.norm[t] ** 2 - tau[k] ** 2, -np.inf, 0.0)
            elif kind == "muzzle":
                for r in range(self.rounds):
                    add(dispersion.pointing_error_row(m[idx[f"muzzle_haversine_{r}"]], tau[k], self.norm[t]),
                        -np.inf, 0.0)
            else:
                for sig in TERMS[t].signals:
                    if self.grid.size:   # +-deviation at every grid time: smooth where the largest peak moves
                        dev = ca.vertcat(*[m[idx[f"{sig}_at_{i}"]] for i in range(self.grid.size)]) / self.norm[t]
                        add(ca.vertcat(dev, -dev) - tau[k], -np.inf, 0.0)
                        continue
                    for side in ("above", "below"):
                        add(m[idx[f"{sig}_{side}"]] / self.norm[t] - tau[k], -np.inf, 0.0)
        for t in used:   # the smooth terms
            if TERMS[t].kind == "rms":
                term[t] = m[idx[f"{TERMS[t].signals[0]}_rms"]] / self.norm[t]
            elif TERMS[t].kind == "mean_radius":   # a burst (check_dispersion_terms)
                term[t] = 1e3 * m[idx["dispersion_mean_radius_m"]] / self.norm[t]
        return term

    def nlp(self, term_limits: dict):
        """The shooting NLP: ({x, f, g} in MX, lbg, ubg, the epigraph terms in the order of their
        variables after the design's in x); sets ``constraint_groups`` (name -> rows of g).
        ``term_limits``: term -> largest value (epsilon constraints, Pareto studies)."""
        design, limits = self.cfg.design, self.cfg.design.constraints
        peak_terms = [t for t in PEAK_TERMS if t in self.weights or t in term_limits]
        s = ca.MX.sym("s", len(self.paths))
        tau = ca.MX.sym("tau", len(peak_terms))
        theta = s * self.scale
        m = self.F(theta)
        idx = {n: i for i, n in enumerate(self.names)}
        g, lbg, ubg, labels = [], [], [], []

        def add(expr, lo, hi, label=None):
            """Rows ``lo <= expr <= hi``; ``label`` names a constraint group (None: an objective epigraph)."""
            g.append(expr); lbg.append(lo); ubg.append(hi); labels.append(label)

        term = self._term_rows(m, idx, tau, peak_terms, self.weights.keys() | term_limits.keys(), add)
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
            for c in TERMS["suspension_travel"].signals:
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

    def epigraph_start(self, start: dict, peak_terms) -> np.ndarray:
        """Starting values of the epigraph variables: each peak term's value at the start."""
        return np.array([term_value(start, t) / self.norm[t] for t in peak_terms])
