"""The collocation design: passes of (reference at the current design, collocation NLP by IPOPT,
the full model at the new design), within a trust region, until the reduction's error is small."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.problems.collocation.reduced import ReducedRobot
from designopt.problems.collocation.reference import design_config, reference
from designopt.problems.collocation.transcription import (PEAK_TERMS, RMS_TERMS, Scales, Transcription, full_metrics,
                                                          point_functions, point_metrics, suspension_scale)
from designopt.problems.optimize import FEASIBLE_RTOL

#: trust radius of the first pass: a positive design variable moves at most by the factor 1 + this,
#: another at most this times its scale
_TRUST = 0.25
#: IPOPT's sparse LDL' of the KKT system. SPRAL, not MUMPS: on the 3-round burst (33k variables,
#: 85k KKT rows) MUMPS did not finish its first factorization in 20 minutes ("INFO(1) = -9,
#: reallocating", whatever the ordering or memory setting), and on the single shot (11k
#: variables) it took 112 iterations where SPRAL takes 17; SPRAL factorizes the burst's KKT
#: system in about 2 s
_LINEAR_SOLVER = "spral"
#: weight of the full model's largest relative constraint violation against its objective, when a
#: pass's step is kept or rejected
_PENALTY = 10.0


@dataclass
class CollocationResult:
    theta: np.ndarray
    status: str
    success: bool
    iterations: int            # total IPOPT iterations over the passes
    passes: int
    wall_time_s: float
    n_variables: int           # NLP size of the last pass
    reduction_error: dict      # metric -> {"reduced", "full", "relative"} at the final design
    history: list = field(default_factory=list)   # per pass: theta, objective, status, iterations


# =========================================================================== the passes


def solve_collocation(cfg: Config, paths, *, theta0, scale, lower, upper, norm: dict, weights: dict,
                      echo=True, log_file=None, notice=None) -> CollocationResult:
    """Design optimization by direct collocation of the reduced robot, refreshed from the full model.

    ``echo``: IPOPT's tables on stdout; ``notice``: where each pass's line goes (default: stdout
    if ``echo``).

    Long: the passes loop (reference, reduced model, transcription, IPOPT, refresh), whose
    state is carried from pass to pass.
    """
    if notice is None:
        notice = print if echo else (lambda line: None)
    design = cfg.design
    cons = design.constraints
    if cons.natural_frequency_min_Hz is not None or cons.natural_frequency_max_Hz is not None:
        raise ValueError("design.constraints.natural_frequency_min_Hz / _max_Hz are not available with "
                         "design.transcription = collocation (they bound the rest state's linear modes, which "
                         "the collocation NLP does not form); use transcription: shooting")
    weights = {t: float(w) for t, w in weights.items() if w > 0}
    unknown = set(weights) - set(PEAK_TERMS) - set(RMS_TERMS) - {"muzzle"}
    if unknown:
        raise ValueError(f"objective terms {sorted(unknown)} are not known to the collocation transcription")
    opts = design.collocation
    paths = list(paths)
    scale = np.asarray(scale, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    t_start = time.perf_counter()
    theta = np.clip(np.asarray(theta0, dtype=float), lower, upper)
    red = ReducedRobot(design_config(cfg, paths, theta), paths)
    ref = reference(cfg, paths, theta)
    leak = red.carrier_force_on_free_rows(ref.q_rest, theta)
    if leak > 1e-9:
        raise RuntimeError(f"F_carrier enters the robot's free rows (|d rate_r / d F_carrier| = {leak:.3g}): "
                           "it is not an internal pair, and the reduction does not hold")
    scales = Scales.of(red, ref)
    derivs = point_functions(red, scales, scale, travel=suspension_scale(cfg, norm, weights),
                             sinkage_max=cons.static_sinkage_max_m)
    # every pass starts from an exact, feasible solution of its reduced model: a small initial barrier
    # parameter keeps IPOPT from pushing the epigraph variables (thousands of rows near their peak)
    # away from it, and the design with them, before it follows the objective
    tol = min(design.tol, 1e-6)
    ipopt = {"max_iter": max(design.max_iter, 100), "tol": tol, "acceptable_tol": 10 * tol, "acceptable_iter": 10,
             "print_level": 5 if echo else 0, "sb": "yes", "linear_solver": _LINEAR_SOLVER,
             "mu_init": 1e-6, "bound_push": 1e-6, "bound_frac": 1e-6, "spral_scaling": opts.kkt_scaling}
    duration = cfg.simulation.duration_s

    def merit(ref):
        """The full model's objective, and its largest relative constraint violation."""
        metrics = full_metrics(red, ref, duration)
        m = ref.run.metrics
        violation = [(design.wheel_load_margin_N - metrics["wheel_load_min_N"]) / (red.weight / 4)]
        for key, limit in (("recoil_max_m", cons.recoil_travel_max_m),
                           ("suspension_travel_max_m", cons.suspension_travel_max_m),
                           ("static_sinkage_max_m", cons.static_sinkage_max_m)):
            if limit is not None and key in m:
                violation.append((m[key] - limit) / limit)
        # a violation within the design problem's feasibility tolerance is none: the reduced model
        # puts an active limit on its bound, and the full model then exceeds it by the reduction's
        # error (2e-5 of a 7 mm recoil limit on the tests' problem), which rejected pass after pass
        worst = max(violation)
        return float(sum(w * metrics[t] / norm[t] for t, w in weights.items())), worst if worst > FEASIBLE_RTOL else 0.0

    J, violation = merit(ref)
    trust = _TRUST
    history, total_iter, status, success, converged = [], 0, "not run", False, False
    accepted = None     # (transcription, solution) of the pass that gave the current design
    for k in range(1, opts.refresh_max + 1):
        # positive variables (stiffness, damping) move by a factor, the others by a step of their scale
        box_lo = np.maximum(lower, np.where(lower > 0, theta / (1 + trust), theta - trust * scale))
        box_hi = np.minimum(upper, np.where(lower > 0, theta * (1 + trust), theta + trust * scale))
        tr = Transcription(red, derivs, scales, ref, cfg, scale=scale, lower=box_lo, upper=box_hi, norm=norm,
                           weights=weights)
        ip = dict(ipopt)
        if log_file is not None:
            ip.update(output_file=str(log_file), file_print_level=5, file_append="yes" if k > 1 else "no")
        # the pass's last iterate, for an interrupted design to be continued from (interrupts.RunInterrupted)
        z0 = tr.start()
        last = interrupts.LastIterate("collocation_iterate", z0, tr.nlp.n_g,
                                      decode=lambda z: np.clip(tr.decode(z)[0], box_lo, box_hi))
        solver = tr.nlp.solver(tr.objective, {"ipopt": ip, "print_time": False, "iteration_callback": last})[0]
        sol = interrupts.solve_or_interrupt(solver, last, x0=z0, lbx=tr.lbx, ubx=tr.ubx, lbg=tr.nlp.lbg, ubg=tr.nlp.ubg)
        stats = solver.stats()
        z = np.asarray(sol["x"]).ravel()
        new = np.clip(tr.decode(z)[0], box_lo, box_hi)
        move = float(np.max(np.abs(new - theta) / scale))
        total_iter += int(stats["iter_count"])
        ref_new = reference(cfg, paths, new)
        J_reduced = float(sol["f"])
        J_new, violation_new = merit(ref_new)
        # a step is kept when the full model's merit did not get worse (a violation counts 10x)
        keep = J_new + _PENALTY * violation_new <= J + _PENALTY * violation + 1e-9 * abs(J)
        # (IPOPT ends inside its bounds by about its barrier parameter: "reached" is 99 % of the way)
        bound = bool(np.any((new - box_lo <= 0.01 * (theta - box_lo)) & (box_lo > lower))
                     or np.any((box_hi - new <= 0.01 * (box_hi - theta)) & (box_hi < upper)))
        history.append({"theta": new.tolist(), "objective": J_reduced, "objective_full": J_new,
                        "violation_full": violation_new, "status": stats["return_status"],
                        "iterations": int(stats["iter_count"]), "n_variables": tr.n_z, "move": move,
                        "trust_radius": trust, "kept": bool(keep)})
        notice(f"collocation pass {k}: {tr.n_z} variables, {tr.nlp.n_g} constraints, {stats['return_status']} "
               f"after {stats['iter_count']} iterations; objective {J_reduced:.6g} (full model {J_new:.6g}), "
               f"design moved {move:.3g} (trust radius {trust:.3g}){'' if keep else ', step rejected'}")
        # the trust radius follows how well the reduced model predicted the full one's change
        predicted, mismatch = abs(J - J_reduced), abs(J_reduced - J_new)
        if not keep and accepted is not None and move <= opts.refresh_tol and not bound:
            # a fixed point: with the current design's forcing the reduced model stays within
            # refresh_tol of it; the full merit of so small a step differs by the integration's
            # noise (about rtol), which must not reject it pass after pass. The current design stays
            converged = True
            break
        if not keep:
            trust *= 0.25
            continue
        if mismatch > 0.5 * predicted:
            trust *= 0.5
        elif bound and mismatch <= 0.25 * predicted:
            trust *= 2.0
        theta, ref, J, violation = new, ref_new, J_new, violation_new
        status, success, accepted = stats["return_status"], bool(stats["success"]), (tr, z)
        if move <= opts.refresh_tol and not bound:
            converged = True
            break
    error = {}
    if accepted is not None:
        tr, z = accepted
        theta_z, q, qdot, q_rest = tr.decode(z)
        reduced = point_metrics(red, tr.ref, q, qdot, q_rest, theta_z, duration)
        full = full_metrics(red, ref, duration)
        error = {m: {"reduced": reduced[m], "full": full[m],
                     "relative": abs(reduced[m] - full[m]) / max(abs(full[m]), 1e-300)} for m in full}
    else:
        status = "No_Pass_Improved_The_Start"
    if success and not converged:
        status = "Maximum_Refreshes_Exceeded"
    return CollocationResult(theta=theta, status=status, success=success and converged, iterations=total_iter,
                             passes=len(history), wall_time_s=time.perf_counter() - t_start,
                             n_variables=history[-1]["n_variables"], reduction_error=error, history=history)
