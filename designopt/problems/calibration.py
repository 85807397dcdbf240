"""Calibration of the weapon model to target metrics by IPOPT, with exact derivatives.

Least squares on relative errors: minimise 1/2 sum_i w_i ((m_i(theta) - target_i) / target_i)^2
over theta within bounds, with IPOPT on the Gauss-Newton Hessian J^T J. Each parameter is scaled by its starting value (theta = theta_0 s), so
IPOPT sees variables of order 1 whatever their units. m(theta) and its Jacobian come from a
``HybridFunction``: one simulation per iterate, event times differentiated exactly.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.schema import ConfigError, replace_path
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


def calibrate(cfg: Config, *, log=print) -> CalibrationResult:
    cal = cfg.calibration
    if cal is None:
        raise ConfigError("config", "calibration", None, "a calibration section (parameters, targets)",
                          reason="missing required section; `designopt calibrate` needs calibration.parameters and "
                                 "calibration.targets")
    for name in list(cal.targets) + list(cal.weights):
        if name not in METRIC_NAMES:
            import difflib
            close = difflib.get_close_matches(name, METRIC_NAMES, n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"valid: {', '.join(METRIC_NAMES)}"
            raise ConfigError("config", f"calibration.targets.{name}", name, "a metric name",
                              reason=f"unknown metric '{name}'; {hint}")
    paths = [fp.path for fp in cal.parameters]
    model = WeaponModel.build(cfg, paths)
    names = list(cal.targets)
    target = np.array([cal.targets[n] for n in names])
    weight = np.array([cal.weights.get(n, 1.0) for n in names])
    F = model.metric_function(names)

    theta0 = model.theta
    lower = np.array([fp.lower for fp in cal.parameters])
    upper = np.array([fp.upper for fp in cal.parameters])
    for i, path in enumerate(paths):
        if not lower[i] <= theta0[i] <= upper[i]:
            raise ConfigError("config", f"calibration.parameters[{i}]", theta0[i],
                              f"the starting value of {path} within [{lower[i]:g}, {upper[i]:g}]")
    ref = np.where(theta0 != 0, np.abs(theta0), 1.0)
    s = ca.MX.sym("s", len(paths))
    residual = np.sqrt(weight) * (F(s * ref) - target) / np.abs(target)
    nlp = {"x": s, "f": 0.5 * ca.sumsqr(residual)}
    solver = ca.nlpsol("calibration", "ipopt", nlp, {
        # exact Hessian of 1/2 |r|^2 with the residuals' second derivatives taken as zero: Gauss-Newton
        "ipopt": {"hessian_approximation": "exact", "max_iter": cal.max_iter, "tol": cal.tol,
                  "print_level": 5, "sb": "yes"},
        "print_time": False})
    objective_fn = ca.Function("objective", [s], [nlp["f"]])
    t0 = time.perf_counter()
    sol = solver(x0=theta0 / ref, lbx=lower / ref, ubx=upper / ref)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    final = np.asarray(sol["x"]).ravel() * ref
    achieved0 = dict(zip(names, np.asarray(F(theta0)).ravel().tolist()))
    achieved = dict(zip(names, np.asarray(F(final)).ravel().tolist()))
    res = CalibrationResult(
        paths=paths, lower=lower, upper=upper, initial=theta0, final=final, targets=dict(cal.targets),
        achieved_initial=achieved0, achieved=achieved,
        objective_initial=float(objective_fn(theta0 / ref)), objective=float(sol["f"]),
        status=stats["return_status"], success=bool(stats["success"]), iterations=int(stats["iter_count"]),
        wall_time_s=wall)
    res.standard_errors = _gauss_newton_errors(F, final, target, weight, len(names))
    return res


def _gauss_newton_errors(F, theta, target, weight, n_res) -> dict:
    """Standard errors from the Gauss-Newton covariance s^2 (J^T J)^-1 of the relative residuals.

    With as many targets as parameters the fit is exact and s^2 is undefined: reported as None.
    """
    J = F.jacobian_at(theta) * (np.sqrt(weight) / np.abs(target))[:, None]
    r = np.sqrt(weight) * (np.asarray(F(theta)).ravel() - target) / np.abs(target)
    dof = n_res - theta.size
    if dof <= 0:
        return {"note": "as many targets as parameters: the fit is exact, standard errors are undefined"}
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    return {"sigma": np.sqrt(np.diag(cov)).tolist()}
