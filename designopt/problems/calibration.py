"""Calibration of the weapon model to target metrics by IPOPT, with exact derivatives.

Least squares on relative errors: minimise 1/2 sum_i w_i ((m_i(theta) - target_i) / target_i)^2
over theta within bounds, with IPOPT on the Gauss-Newton Hessian J^T J. Each parameter is scaled by its starting value (theta = theta_0 s), so
IPOPT sees variables of order 1 whatever their units. m(theta) and its Jacobian come from a
``HybridFunction``: one simulation per iterate, event times differentiated exactly.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from designopt.config import Config
from designopt.io.progress import save_convergence
from designopt.io.rundir import RunDir
from designopt.problems.least_squares import check_free_parameters, gauss_newton_statistics, solve_least_squares
from designopt.problems.traces import check_trace_calibration
from designopt.schema import ConfigError, to_plain, with_values
from designopt.simulation.weapon_run import ROUND_METRICS, WeaponModel
from designopt.units import metric_label
from designopt.version import __version__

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
    history: list = field(default_factory=list)   # a progress row per IPOPT iteration

    cfg: Optional[Config] = None                  # the config it calibrated

    def calibrated_config(self, cfg: Optional[Config] = None) -> Config:
        return with_values(self.cfg if cfg is None else cfg, self.paths, self.final)

    def tables_md(self) -> tuple[list[str], list[str]]:
        """(targets, parameters): report.md's two tables, the targets in engineering units."""
        rows = ["| metric | target | initial | calibrated | rel. error |", "|---|---:|---:|---:|---:|"]
        for name, target in self.targets.items():
            label, unit, f = metric_label(name)   # (summary.json: SI)
            rows.append(f"| {label} [{unit}] | {f * target:.6g} | {f * self.achieved_initial[name]:.6g} "
                        f"| {f * self.achieved[name]:.6g} | {100 * (self.achieved[name] - target) / target:.4f} % |")
        prows = ["| parameter | lower | initial | calibrated | upper |", "|---|---:|---:|---:|---:|"]
        for i, path in enumerate(self.paths):
            prows.append(f"| {path} | {self.lower[i]:.6g} | {self.initial[i]:.6g} | {self.final[i]:.8g} "
                         f"| {self.upper[i]:.6g} |")
        return rows, prows

    def summary(self) -> dict:
        return {
            "status": self.status, "success": self.success, "iterations": self.iterations,
            "wall_time_s": self.wall_time_s, "objective_initial": self.objective_initial,
            "objective_final": self.objective,
            "parameters": {p: {"lower": float(self.lower[i]), "initial": float(self.initial[i]),
                               "final": float(self.final[i]), "upper": float(self.upper[i])}
                           for i, p in enumerate(self.paths)},
            "targets": self.targets, "achieved_initial": self.achieved_initial, "achieved": self.achieved,
            "standard_errors": self.standard_errors, "config_sha256": None, "designopt_version": __version__}

    def save(self, run_dir, *, say=lambda *_: None, force: bool = False) -> dict:
        """Write calibrated.yaml (the calibrated config, its calibration section kept), the
        convergence plot, report.md and summary.json into ``run_dir`` (a path, or a command's
        RunDir); returns the summary."""
        plain = to_plain(self.cfg)
        rundir = RunDir.for_result(run_dir, plain, force=force)
        save_convergence(rundir, self.history, self.paths)
        calibrated = dict(to_plain(self.calibrated_config()), calibration=plain.get("calibration"))
        rundir.write_yaml("calibrated.yaml", {k: v for k, v in calibrated.items() if v is not None})
        rows, prows = self.tables_md()
        rundir.write_text("report.md", "\n".join(
            ["# Calibration", "", f"IPOPT status: {self.status}, {self.iterations} iterations, "
             f"{self.wall_time_s:.1f} s.", "", *rows, "", *prows, "",
             *(["![convergence](convergence.png)", ""] if (rundir.path / "convergence.png").exists() else [])]))
        summary = dict(self.summary(), config_sha256=rundir.config_sha256())
        rundir.write_json("summary.json", summary)
        say(*rows, *prows, f"calibrated config: {rundir.path / 'calibrated.yaml'}")
        return summary


def check_calibration(cfg: Config, file: str = "config") -> None:
    """Reject a config `calibrate` cannot run, before anything is written (ConfigError)."""
    cal = cfg.calibration
    if cal is None:
        raise ConfigError(file, "calibration", None, "a calibration section (parameters, targets)",
                          reason="missing required section; `designopt calibrate` needs calibration.parameters and "
                                 "calibration.targets")
    if cal.traces:   # fitting the robot transient to measured traces (designopt.problems.traces)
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


def calibrate(cfg: Config, *, log_file=None, echo: bool = True, progress=()) -> CalibrationResult:
    """Fit ``cfg.calibration.parameters`` to ``cfg.calibration.targets``.

    ``log_file``: where IPOPT writes its iteration log; ``echo``: also print it to stdout;
    ``progress``: sinks of a row per IPOPT iteration (``solve_least_squares``; the result's ``history``).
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
                              max_iter=cal.max_iter, tol=cal.tol, log_file=log_file, echo=echo, paths=paths,
                              progress=progress)
    final = fit.final
    achieved0 = dict(zip(names, np.asarray(F(theta0)).ravel().tolist()))
    achieved = dict(zip(names, np.asarray(F(final)).ravel().tolist()))
    res = CalibrationResult(
        paths=paths, lower=lower, upper=upper, initial=theta0, final=final, targets=dict(cal.targets),
        achieved_initial=achieved0, achieved=achieved,
        objective_initial=fit.objective_initial, objective=fit.objective,
        status=fit.status, success=fit.success, iterations=fit.iterations, wall_time_s=fit.wall_time_s,
        history=fit.history, cfg=cfg)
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
