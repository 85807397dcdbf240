"""Weighted least squares by IPOPT with the Gauss-Newton Hessian, and its covariance: what the
weapon calibration (designopt.problems.calibration) and the trace fits (designopt.problems.traces)
share, with the check of their free parameters."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.io.progress import IterationRecorder
from designopt.schema import ConfigError, get_path


def check_free_parameters(cfg: Config, file: str, prefixes: tuple) -> None:
    """Each calibration.parameters path under one of ``prefixes``, naming a number within its bounds."""
    for i, fp in enumerate(cfg.calibration.parameters):
        key = f"calibration.parameters[{i}].path"
        if not fp.path.startswith(prefixes):
            raise ConfigError(file, key, fp.path, "a key path under " + " or ".join(prefixes))
        try:
            value = get_path(cfg, fp.path, file=file)
        except ConfigError as err:
            raise ConfigError(file, key, fp.path, "a config key path", reason=f"{err.reason or err.expected}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, fp.path, "the key path of a number")
        if not fp.lower <= value <= fp.upper:
            raise ConfigError(file, f"calibration.parameters[{i}]", float(value),
                              f"the starting value of {fp.path} within [{fp.lower:g}, {fp.upper:g}]")


@dataclass
class LeastSquaresFit:
    final: np.ndarray
    objective_initial: float
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    history: list = field(default_factory=list)   # progress rows (designopt.io.progress), one per iteration


def solve_least_squares(F, theta0, lower, upper, target, weight, *, name: str, max_iter: int, tol: float,
                        log_file=None, echo: bool = True, ipopt_options=None, paths=None,
                        progress=()) -> LeastSquaresFit:
    """min 1/2 |r|^2, r = weight (F(theta) - target), over lower <= theta <= upper, by IPOPT.

    F: a CasADi Function with an exact Jacobian and zero second derivatives (``ExactJacobianCallback``),
    so IPOPT's exact Hessian of 1/2 |r|^2 is the Gauss-Newton J^T J. Each parameter is scaled by
    its starting value (theta = theta_0 s): IPOPT sees variables of order 1 whatever their units.
    ``ipopt_options``: further IPOPT options (they win over these). ``progress``: sinks of a row per
    IPOPT iteration (``IterationRecorder``: the objective over its value at the start, so 1 is the
    start; the parameters, named by ``paths``, in their units); the rows are the fit's ``history``.
    """
    ref = np.where(theta0 != 0, np.abs(theta0), 1.0)
    s = ca.MX.sym("s", len(theta0))
    residual = weight * (F(s * ref) - target)
    nlp = {"x": s, "f": 0.5 * ca.sumsqr(residual)}
    objective_fn = ca.Function("objective", [s], [nlp["f"]])
    recorder, on_iteration = None, None
    if progress:
        f0 = float(objective_fn(theta0 / ref))   # the callback caches it: IPOPT's first evaluation is free
        recorder = IterationRecorder(list(paths or [f"theta_{i}" for i in range(len(theta0))]),
                                     decode=lambda x: x * ref, lbg=np.zeros(0), ubg=np.zeros(0), groups={},
                                     epigraphs={}, max_iter=max_iter, sinks=list(progress))
        on_iteration = lambda k, x, f, g: recorder(k, x, f / f0 if f0 > 0 else f, g)   # noqa: E731
    # the last iterate, for an interrupted fit to be continued from (interrupts.RunInterrupted)
    last = interrupts.LastIterate(f"{name}_iterate", theta0 / ref, 0, decode=lambda x: x * ref,
                                  on_iteration=on_iteration)
    solver = ca.nlpsol(name, "ipopt", nlp, {
        # exact Hessian of 1/2 |r|^2 with the residuals' second derivatives taken as zero: Gauss-Newton
        # a small initial barrier: the start is usually well inside the bounds and close to the fit
        "ipopt": {"hessian_approximation": "exact", "max_iter": max_iter, "tol": tol, "mu_init": 1e-6,
                  "print_level": 5 if echo else 0, "sb": "yes",
                  **({"output_file": str(log_file), "file_print_level": 5} if log_file else {}),
                  **(ipopt_options or {})},
        "print_time": False, "iteration_callback": last})
    t0 = time.perf_counter()
    sol = interrupts.solve_or_interrupt(solver, last, x0=theta0 / ref, lbx=lower / ref, ubx=upper / ref)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    return LeastSquaresFit(final=np.asarray(sol["x"]).ravel() * ref, objective_initial=float(objective_fn(theta0 / ref)),
                           objective=float(sol["f"]), status=stats["return_status"], success=bool(stats["success"]),
                           iterations=int(stats["iter_count"]), wall_time_s=wall,
                           history=recorder.rows if recorder is not None else [])


def gauss_newton_statistics(J, r) -> dict:
    """The Gauss-Newton covariance of a least-squares fit: s^2 (J^T J)^-1, s^2 = RSS / (n - p).

    J: Jacobian of the (weighted) residuals r at the fit (n x p). Returns s2, dof, the covariance,
    standard errors and the correlation matrix (lists); with n <= p, s2 and the rest are None.
    """
    J, r = np.asarray(J, dtype=float), np.asarray(r, dtype=float).ravel()
    n, p = J.shape
    dof = n - p
    if dof <= 0:
        return {"s2": None, "dof": dof, "covariance": None, "standard_errors": None, "correlation": None}
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    se = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    return {"s2": s2, "dof": dof, "covariance": cov.tolist(), "standard_errors": se.tolist(),
            "correlation": corr.tolist()}
