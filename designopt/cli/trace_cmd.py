"""`designopt calibrate` with calibration.traces: fit the robot transient to measured traces."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.io import plots, progress
from designopt.io.rundir import RunDir
from designopt.problems.trace_files import ANGLE_UNITS, LENGTH_UNITS, trace_path
from designopt.problems.traces import dense_displacements, fit_traces
from designopt.schema import to_plain
from designopt.version import __version__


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


def run_trace_fit_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    sha = rundir.write_provenance(plain, args.config.read_text(), args.argv)
    # the measured data beside the results; calibrated.yaml and last_iterate.yaml refer to these
    # copies (run-dir relative)
    copies = []
    for k, tr in enumerate(cfg.calibration.traces):
        name = f"traces/{k}_{Path(tr.file).name}"
        rundir.write_text(name, trace_path(args.config, tr.file).read_text(encoding="utf-8"))
        copies.append(name)
    calibration = dict(plain["calibration"], traces=[dict(t, file=copies[k]) for k, t in
                                                     enumerate(plain["calibration"]["traces"])])
    # a progress line per IPOPT iteration on stderr, history.csv (history_pass2.csv for a second
    # pass, beside ipopt_pass2.log); IPOPT's own log in the run directory, on the terminal with -v
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)

    def sinks(k: int) -> list:
        return progress.command_sinks(rundir.path / ("history.csv" if k == 1 else f"history_pass{k}.csv"), quiet,
                                      prefix=f"pass {k}: ")
    try:
        result = fit_traces(cfg, args.config, log_file=rundir.log_path("ipopt.log"), echo=verbose and not args.json,
                            progress=sinks)
    except interrupts.RunInterrupted as err:   # the config at the last iterate, to continue from
        raise interrupts.save_calibration_iterate(cfg, dict(plain, calibration=calibration), rundir, err) from None
    for k, rows in enumerate(result.histories, start=1):
        progress.save_convergence(rundir, rows, result.paths, "convergence.png" if k == 1 else f"convergence_pass{k}.png")
    m = result.measurements
    labels = result.column_labels()
    calibrated_plain = to_plain(result.calibrated_config(cfg))
    calibrated_plain["calibration"] = calibration
    rundir.write_yaml("calibrated.yaml", {k: v for k, v in calibrated_plain.items() if v is not None})
    rms0, rms1 = result.residual_rms(result.model_initial), result.residual_rms(result.model_final)
    t = m.times_s[m.time_index]
    rundir.write_csv("fit.csv", ["column_index", "time_s", "measured_SI", "model_initial_SI", "model_fitted_SI",
                                 "residual_over_sigma"],
                     np.column_stack([m.column, t, m.values, result.model_initial, result.model_final,
                                      (result.model_final - m.values) / np.asarray(result.sigma)[m.column]]))
    rundir.write_text("report.md", "\n".join(_report(result, rms0, rms1, labels)))
    quantities = sorted({q for _, q in m.columns})
    t0_model, dense0 = dense_displacements(result.design_model, result.function, result.initial, quantities)
    t1_model, dense1 = dense_displacements(result.design_model, result.function, result.final, quantities)
    panels = []
    for c, (k, q) in enumerate(m.columns):
        rows = m.column == c
        unit = result.traces[k].units[q]
        factor = 1.0 / {**LENGTH_UNITS, **ANGLE_UNITS}[unit]
        # the model curves on the time grid of the fit (the start's grid differs: interpolated onto it)
        panels.append({"label": labels[c], "unit": unit, "factor": factor, "t_s": t[rows], "measured": m.values[rows],
                       "t_model_s": t1_model, "initial": np.interp(t1_model, t0_model, dense0[q]),
                       "fitted": dense1[q], "residual": (result.model_final - m.values)[rows]})
    figs = plots.trace_fit_plots(panels)
    for name, fig in figs.items():
        rundir.save_figure(name, fig, dpi=110)
    plots.close(figs)
    st = result.statistics
    se = st["standard_errors"]
    summary = {
        "kind": "traces", "status": result.status, "success": result.success, "iterations": result.iterations,
        "passes": result.passes, "wall_time_s": result.wall_time_s, "objective_initial": result.objective_initial,
        "objective_final": result.objective, "n_measurements": int(m.values.size),
        "parameters": {p: {"lower": float(result.lower[i]), "initial": float(result.initial[i]),
                           "final": float(result.final[i]), "upper": float(result.upper[i]),
                           "standard_error": None if se is None else se[i]}
                       for i, p in enumerate(result.paths)},
        "s2": st["s2"], "dof": st["dof"], "correlation": st["correlation"], "covariance": st["covariance"],
        "columns": {label: {"samples": int(np.sum(m.column == c)), "sigma_SI": result.sigma[c],
                            "sigma_source": result.sigma_source[c], "residual_rms_initial_SI": rms0[c],
                            "residual_rms_SI": rms1[c]} for c, label in enumerate(labels)},
        "config_sha256": sha, "designopt_version": __version__,
    }
    rundir.write_json("summary.json", summary)
    say(*_report(result, rms0, rms1, labels), f"calibrated config: {rundir.path / 'calibrated.yaml'}")
    return summary
