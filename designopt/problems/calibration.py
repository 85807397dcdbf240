"""Calibration of the weapon model to target metrics by IPOPT, with exact derivatives.

Least squares on relative errors: minimise 1/2 sum_i w_i ((m_i(theta) - target_i) / target_i)^2
over theta within bounds, with IPOPT on the Gauss-Newton Hessian J^T J. Each parameter is scaled by its starting value (theta = theta_0 s), so
IPOPT sees variables of order 1 whatever their units. m(theta) and its Jacobian come from a
``HybridFunction``: one simulation per iterate, event times differentiated exactly.
"""
from __future__ import annotations

import difflib
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from designopt import interrupts
from designopt.config import Config
from designopt.schema import ConfigError, get_path, replace_path
from designopt.weapon_run import ROUND_METRICS, WeaponModel

METRIC_NAMES = tuple(name for name, _, _ in ROUND_METRICS)


@dataclass
class CalibrationResult:
    paths: list
    lower: np.ndarray
    upper: np.ndarray
    initial: np.ndarray
    final: np.ndarray
    targets: dict
    achieved_initial: dict
    achieved: dict
    objective_initial: float
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    standard_errors: dict = field(default_factory=dict)

    def calibrated_config(self, cfg: Config) -> Config:
        for path, value in zip(self.paths, self.final):
            cfg = replace_path(cfg, path, float(value))
        return cfg


def check_calibration(cfg: Config, file: str = "config") -> None:
    """Reject a config `calibrate` cannot run, before anything is written (ConfigError)."""
    cal = cfg.calibration
    if cal is None:
        raise ConfigError(file, "calibration", None, "a calibration section (parameters, targets)",
                          reason="missing required section; `designopt calibrate` needs calibration.parameters and "
                                 "calibration.targets")
    if cal.traces:   # fitting the robot transient to measured traces (designopt.problems.traces)
        from designopt.problems.traces import check_trace_calibration
        check_trace_calibration(cfg, file)
        return
    if not cal.targets:
        raise ConfigError(file, "calibration.targets", {}, "target metrics (or calibration.traces)",
                          reason="nothing to fit: give calibration.targets (weapon metrics) or calibration.traces "
                                 "(measured robot traces)")
    for kind, names in (("targets", cal.targets), ("weights", cal.weights)):
        for name in names:
            if name not in METRIC_NAMES:
                close = difflib.get_close_matches(name, METRIC_NAMES, n=1)
                hint = f"did you mean '{close[0]}'?" if close else f"valid: {', '.join(METRIC_NAMES)}"
                raise ConfigError(file, f"calibration.{kind}.{name}", name, "a metric name",
                                  reason=f"unknown metric '{name}'; {hint}")
    check_free_parameters(cfg, file, ("weapon.",))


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


def calibrate(cfg: Config, *, log_file=None, echo: bool = True) -> CalibrationResult:
    """Fit ``cfg.calibration.parameters`` to ``cfg.calibration.targets``.

    ``log_file``: where IPOPT writes its iteration log; ``echo``: also print it to stdout.
    """
    check_calibration(cfg)
    cal = cfg.calibration
    paths = [fp.path for fp in cal.parameters]
    model = WeaponModel.build(cfg, paths)
    names = list(cal.targets)
    target = np.array([cal.targets[n] for n in names])
    weight = np.array([cal.weights.get(n, 1.0) for n in names])
    F = model.metric_function(names)

    theta0 = model.theta
    lower = np.array([fp.lower for fp in cal.parameters])
    upper = np.array([fp.upper for fp in cal.parameters])
    fit = solve_least_squares(F, theta0, lower, upper, target, np.sqrt(weight) / np.abs(target), name="calibration",
                              max_iter=cal.max_iter, tol=cal.tol, log_file=log_file, echo=echo)
    final = fit.final
    achieved0 = dict(zip(names, np.asarray(F(theta0)).ravel().tolist()))
    achieved = dict(zip(names, np.asarray(F(final)).ravel().tolist()))
    res = CalibrationResult(
        paths=paths, lower=lower, upper=upper, initial=theta0, final=final, targets=dict(cal.targets),
        achieved_initial=achieved0, achieved=achieved,
        objective_initial=fit.objective_initial, objective=fit.objective,
        status=fit.status, success=fit.success, iterations=fit.iterations, wall_time_s=fit.wall_time_s)
    res.standard_errors = _gauss_newton_errors(F, final, target, weight, len(names))
    return res


def _gauss_newton_errors(F, theta, target, weight, n_res) -> dict:
    """Standard errors from the Gauss-Newton covariance s^2 (J^T J)^-1 of the relative residuals.

    With as many targets as parameters the fit is exact and s^2 is undefined: reported as None.
    """
    w = np.sqrt(weight) / np.abs(target)
    if n_res - theta.size <= 0:
        return {"note": "as many targets as parameters: the fit is exact, standard errors are undefined"}
    stats = gauss_newton_statistics(F.jacobian_at(theta) * w[:, None], w * (np.asarray(F(theta)).ravel() - target))
    return {"sigma": stats["standard_errors"]}


@dataclass
class LeastSquaresFit:
    final: np.ndarray
    objective_initial: float
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float


def solve_least_squares(F, theta0, lower, upper, target, weight, *, name: str, max_iter: int, tol: float,
                        log_file=None, echo: bool = True, ipopt_options=None) -> LeastSquaresFit:
    """min 1/2 |r|^2, r = weight (F(theta) - target), over lower <= theta <= upper, by IPOPT.

    F: a CasADi Function with an exact Jacobian and zero second derivatives (``ExactJacobianCallback``),
    so IPOPT's exact Hessian of 1/2 |r|^2 is the Gauss-Newton J^T J. Each parameter is scaled by
    its starting value (theta = theta_0 s): IPOPT sees variables of order 1 whatever their units.
    ``ipopt_options``: further IPOPT options (they win over these).
    """
    ref = np.where(theta0 != 0, np.abs(theta0), 1.0)
    s = ca.MX.sym("s", len(theta0))
    residual = weight * (F(s * ref) - target)
    nlp = {"x": s, "f": 0.5 * ca.sumsqr(residual)}
    # the last iterate, for an interrupted fit to be continued from (interrupts.RunInterrupted)
    last = interrupts.LastIterate(f"{name}_iterate", theta0 / ref, 0, decode=lambda x: x * ref)
    solver = ca.nlpsol(name, "ipopt", nlp, {
        # exact Hessian of 1/2 |r|^2 with the residuals' second derivatives taken as zero: Gauss-Newton
        # a small initial barrier: the start is usually well inside the bounds and close to the fit
        "ipopt": {"hessian_approximation": "exact", "max_iter": max_iter, "tol": tol, "mu_init": 1e-6,
                  "print_level": 5 if echo else 0, "sb": "yes",
                  **({"output_file": str(log_file), "file_print_level": 5} if log_file else {}),
                  **(ipopt_options or {})},
        "print_time": False, "iteration_callback": last})
    objective_fn = ca.Function("objective", [s], [nlp["f"]])
    t0 = time.perf_counter()
    sol = interrupts.solve_or_interrupt(solver, last, x0=theta0 / ref, lbx=lower / ref, ubx=upper / ref)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    return LeastSquaresFit(final=np.asarray(sol["x"]).ravel() * ref, objective_initial=float(objective_fn(theta0 / ref)),
                           objective=float(sol["f"]), status=stats["return_status"], success=bool(stats["success"]),
                           iterations=int(stats["iter_count"]), wall_time_s=wall)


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
