"""The IPOPT solve of a shooting NLP, shared by the nominal design problem (designopt.problems.
optimize.DesignProblem) and robust design (designopt.problems.robust): a subclass defines the NLP
(``nlp``, ``epigraph_start``) and how a design is measured (``evaluate``, ``objective``,
``feasible``); this class solves it from a start, reports its iterations in physical terms and hands
back the last iterate when interrupted."""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from designopt.engine import interrupts
from designopt.io.progress import IterationRecorder
from designopt.problems.results import StartResult
from designopt.problems.terms import term_value


class ShootingProblem:
    """What a shooting design problem has (set by the subclass): ``cfg``, ``paths``, ``theta0``,
    ``scale``, ``lower``, ``upper``; and does: ``nlp(term_limits)`` -> (nlp, lbg, ubg, epigraph
    terms) setting ``constraint_groups``, ``epigraph_start(metrics, terms)``, ``evaluate(theta)``,
    ``objective(metrics)``, ``feasible(metrics)``."""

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

    def solve(self, theta_start=None, *, term_limits=None, echo=True, log_file=None, progress=()) -> StartResult:
        """One IPOPT run of the shooting NLP from ``theta_start`` (default: the configured start).

        ``term_limits``: term -> largest value (the term's own unit), for epsilon-constraint studies.
        ``echo``: IPOPT's own table on stdout (its log file gets it anyway); ``progress``: sinks of
        each iteration's row in physical terms (designopt.io.progress); ``self.iteration_log``
        holds the recorder of the last solve.
        """
        design = self.cfg.design
        term_limits = dict(term_limits or {})
        theta_start = self.theta0 if theta_start is None else np.clip(np.asarray(theta_start, float),
                                                                      self.lower, self.upper)
        nlp, lbg, ubg, peak_terms = self.nlp(term_limits)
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
        tau0 = self.epigraph_start(start, peak_terms)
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
