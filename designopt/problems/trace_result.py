"""The result of a fit of the robot transient to measured traces (``designopt.calibrate`` with
``calibration.traces``, `designopt calibrate`): the fitted parameters with their Gauss-Newton
standard errors and correlations, and ``summary()`` and ``save(run_dir)`` (calibrated.yaml and
the trace copies it refers to, fit.csv, trace_fit.png, the convergence plots, report.md,
summary.json)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from designopt.config import Config
from designopt.io import plots
from designopt.io.progress import save_convergence
from designopt.io.rundir import RunDir
from designopt.model import coupled
from designopt.problems.trace_files import ANGLE_UNITS, LENGTH_UNITS, trace_path
from designopt.schema import to_plain, with_values
from designopt.version import __version__


def dense_displacements(dm, F, theta, quantities) -> tuple[np.ndarray, dict]:
    """(t, quantity -> displacement from rest) along the numeric pass's dense output at theta (plots)."""
    model = dm.model
    theta = np.asarray(theta, dtype=float).ravel()
    traj = F.trajectory(theta)
    x_rest = np.asarray(model.x0(theta)).ravel()
    signals = coupled.signals_along(model, traj, theta) if any(q not in model.states for q in quantities) else None
    rest_signals = np.asarray(model.signals["settle"](x_rest, theta)).ravel()
    out = {}
    for q in quantities:
        if q in model.states:
            out[q] = traj.x[model.index(q)] - x_rest[model.index(q)]
        else:
            r = model.signal_names.index(q)
            out[q] = signals[r] - rest_signals[r]
    return traj.t, out


def trace_copies(cfg: Config, config_file, plain: dict) -> tuple[dict, dict]:
    """(run-dir name -> the text of each trace file, ``plain``'s calibration section with its
    traces' files renamed to those copies): a fit's run directory holds the measured data its
    calibrated.yaml and last_iterate.yaml refer to."""
    copies = {f"traces/{k}_{Path(tr.file).name}": trace_path(config_file, tr.file).read_text(encoding="utf-8")
              for k, tr in enumerate(cfg.calibration.traces)}
    calibration = dict(plain["calibration"], traces=[dict(t, file=name) for t, name in
                                                     zip(plain["calibration"]["traces"], copies)])
    return copies, calibration


def _report(result, rms0, rms1, labels) -> list[str]:
    st = result.statistics
    se = st["standard_errors"] or [None] * len(result.paths)
    lines = ["# Fit to measured traces", "",
             f"IPOPT status: {result.status} ({'success' if result.success else 'NOT converged'}), "
             f"{result.iterations} iterations in {result.passes} pass(es), {result.wall_time_s:.1f} s. "
             f"{result.measurements.values.size} measurements, {len(result.paths)} parameters; "
             f"s^2 = RSS / (n - p) = {st['s2']:.4g} (about 1 when the sigmas are the noise's)." if st["s2"] is not None
             else "too few measurements for standard errors", "",
             "Standard errors: the Gauss-Newton covariance s^2 (J^T J)^-1 of the residuals (model - measured) / sigma, "
             "J exact (through the event-driven transient).", "",
             "| parameter | lower | initial | fitted | standard error | rel. SE | upper |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for i, path in enumerate(result.paths):
        s = "n/a" if se[i] is None else f"{se[i]:.4g}"
        rel = "n/a" if se[i] is None else f"{100 * se[i] / abs(result.final[i]):.3g} %"
        lines.append(f"| {path} | {result.lower[i]:.6g} | {result.initial[i]:.6g} | {result.final[i]:.8g} | {s} "
                     f"| {rel} | {result.upper[i]:.6g} |")
    if st["correlation"] is not None:
        lines += ["", "Correlation matrix:", "", "| | " + " | ".join(result.paths) + " |",
                  "|---|" + "---:|" * len(result.paths)]
        for i, path in enumerate(result.paths):
            lines.append(f"| {path} | " + " | ".join(f"{c:.4f}" for c in st["correlation"][i]) + " |")
    lines += ["", "| column | samples | sigma (SI) | sigma from | residual RMS at the start (SI) | at the fit (SI) |",
              "|---|---:|---:|---|---:|---:|"]
    m = result.measurements
    for c, label in enumerate(labels):
        lines.append(f"| {label} | {int(np.sum(m.column == c))} | {result.sigma[c]:.4g} | {result.sigma_source[c]} "
                     f"| {rms0[c]:.4g} | {rms1[c]:.4g} |")
    return lines + [""]


@dataclass
class TraceFitResult:
    paths: list
    lower: np.ndarray
    upper: np.ndarray
    initial: np.ndarray
    final: np.ndarray
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    objective_initial: float
    objective: float
    traces: list                 # Trace per file
    measurements: object         # designopt.problems.traces.Measurements
    sigma: list                  # per column (SI)
    sigma_source: list           # per column: "given" or "estimated"
    model_initial: np.ndarray    # (n,) model at the start
    model_final: np.ndarray      # (n,) model at the fit
    statistics: dict             # gauss_newton_statistics of the weighted residuals at the fit
    passes: int
    histories: list = field(default_factory=list)   # per pass, a progress row per IPOPT iteration
    design_model: object = None
    function: object = None
    cfg: Optional[Config] = None          # the config it fitted
    config_file: object = None            # its file: the trace files are relative to it

    def column_labels(self) -> list[str]:
        return [f"{Path(self.traces[k].file).name}:{q}" for k, q in self.measurements.columns]

    def residual_rms(self, model_values) -> list[float]:
        """RMS of model - measured per column (SI)."""
        m = self.measurements
        d = model_values - m.values
        return [float(np.sqrt(np.mean(d[m.column == c] ** 2))) for c in range(len(m.columns))]

    def calibrated_config(self, cfg: Optional[Config] = None) -> Config:
        return with_values(self.cfg if cfg is None else cfg, self.paths, self.final)

    def summary(self) -> dict:
        m, st, labels = self.measurements, self.statistics, self.column_labels()
        se = st["standard_errors"]
        rms0, rms1 = self.residual_rms(self.model_initial), self.residual_rms(self.model_final)
        return {
            "kind": "traces", "status": self.status, "success": self.success, "iterations": self.iterations,
            "passes": self.passes, "wall_time_s": self.wall_time_s, "objective_initial": self.objective_initial,
            "objective_final": self.objective, "n_measurements": int(m.values.size),
            "parameters": {p: {"lower": float(self.lower[i]), "initial": float(self.initial[i]),
                               "final": float(self.final[i]), "upper": float(self.upper[i]),
                               "standard_error": None if se is None else se[i]}
                           for i, p in enumerate(self.paths)},
            "s2": st["s2"], "dof": st["dof"], "correlation": st["correlation"], "covariance": st["covariance"],
            "columns": {label: {"samples": int(np.sum(m.column == c)), "sigma_SI": self.sigma[c],
                                "sigma_source": self.sigma_source[c], "residual_rms_initial_SI": rms0[c],
                                "residual_rms_SI": rms1[c]} for c, label in enumerate(labels)},
            "config_sha256": None, "designopt_version": __version__}

    def save(self, run_dir, *, say=lambda *_: None, force: bool = False) -> dict:
        """Write the run directory (a path, or a command's RunDir); returns the summary."""
        plain = to_plain(self.cfg)
        rundir = RunDir.for_result(run_dir, plain, force=force)
        copies, calibration = trace_copies(self.cfg, self.config_file, plain)
        for name, text in copies.items():
            rundir.write_text(name, text)
        for k, rows in enumerate(self.histories, start=1):
            save_convergence(rundir, rows, self.paths, "convergence.png" if k == 1 else f"convergence_pass{k}.png")
        calibrated = dict(to_plain(self.calibrated_config()), calibration=calibration)
        rundir.write_yaml("calibrated.yaml", {k: v for k, v in calibrated.items() if v is not None})
        m, labels = self.measurements, self.column_labels()
        rms0, rms1 = self.residual_rms(self.model_initial), self.residual_rms(self.model_final)
        t = m.times_s[m.time_index]
        rundir.write_csv("fit.csv", ["column_index", "time_s", "measured_SI", "model_initial_SI", "model_fitted_SI",
                                     "residual_over_sigma"],
                         np.column_stack([m.column, t, m.values, self.model_initial, self.model_final,
                                          (self.model_final - m.values) / np.asarray(self.sigma)[m.column]]))
        rundir.write_text("report.md", "\n".join(_report(self, rms0, rms1, labels)))
        figs = plots.trace_fit_plots(self.plot_panels())
        for name, fig in figs.items():
            rundir.save_figure(name, fig, dpi=110)
        plots.close(figs)
        summary = dict(self.summary(), config_sha256=rundir.config_sha256())
        rundir.write_json("summary.json", summary)
        say(*_report(self, rms0, rms1, labels), f"calibrated config: {rundir.path / 'calibrated.yaml'}")
        return summary

    def plot_panels(self) -> list[dict]:
        """trace_fit.png's panels: each column measured, at the start and fitted, and its residual."""
        m, labels = self.measurements, self.column_labels()
        t = m.times_s[m.time_index]
        quantities = sorted({q for _, q in m.columns})
        t0_model, dense0 = dense_displacements(self.design_model, self.function, self.initial, quantities)
        t1_model, dense1 = dense_displacements(self.design_model, self.function, self.final, quantities)
        panels = []
        for c, (k, q) in enumerate(m.columns):
            rows = m.column == c
            unit = self.traces[k].units[q]
            # the model curves on the time grid of the fit (the start's grid differs: interpolated onto it)
            panels.append({"label": labels[c], "unit": unit, "factor": 1.0 / {**LENGTH_UNITS, **ANGLE_UNITS}[unit],
                           "t_s": t[rows], "measured": m.values[rows], "t_model_s": t1_model,
                           "initial": np.interp(t1_model, t0_model, dense0[q]), "fitted": dense1[q],
                           "residual": (self.model_final - m.values)[rows]})
        return panels
