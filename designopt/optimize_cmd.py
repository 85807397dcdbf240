"""The `optimize` command: IPOPT design, then the run directory (optimized config, report, plots)."""
from __future__ import annotations

from designopt import __version__, plots
from designopt.config import Config
from designopt.problems.optimize import optimize
from designopt.robot_run import simulate
from designopt.rundir import RunDir
from designopt.schema import to_plain


def _unit(path: str) -> str:
    leaf = path.rsplit(".", 1)[-1]
    for suffix, unit in (("_N_s_m", "N s/m"), ("_N_m1_5", "N/m^1.5"), ("_N_m", "N/m"), ("_kg", "kg"), ("_m", "m"),
                         ("_deg", "deg"), ("_Pa", "Pa"), ("_N", "N")):
        if leaf.endswith(suffix):
            return unit
    return "-"


def run_optimize_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    sha = rundir.write_provenance(plain, args.config.read_text(), args.argv)
    result = optimize(cfg, log_file=rundir.log_path("ipopt.log"), echo=not args.json)
    optimized = result.config(cfg)
    optimized_plain = to_plain(optimized)
    rundir.write_yaml("optimized.yaml", {k: v for k, v in optimized_plain.items() if v is not None})
    rundir.write_json("optimized.json", {k: v for k, v in optimized_plain.items() if v is not None})
    # the optimized design re-simulated by `simulate` (what `designopt simulate optimized.yaml` gives)
    baseline_run, optimized_run = simulate(result.config(cfg, result.initial)), simulate(optimized)
    design = {p: {"initial": float(result.initial[i]), "final": float(result.final[i]),
                  "lower": float(result.lower[i]), "upper": float(result.upper[i]), "unit": _unit(p)}
              for i, p in enumerate(result.paths)}
    summary = {
        "objective_initial": result.objective_initial, "objective_final": result.objective_final,
        "status": result.status, "success": result.success, "iterations": result.iterations,
        "wall_time_s": result.wall_time_s, "design": design,
        "metrics_initial": baseline_run.metrics, "metrics_final": optimized_run.metrics,
        "design_metrics_initial": result.metrics_initial, "design_metrics_final": result.metrics_final,
        "active_bounds": result.active_bounds, "active_constraints": result.active_constraints,
        "transcription": f"single shooting, {cfg.integration.method}",
        "config_sha256": sha, "designopt_version": __version__,
    }
    rundir.write_json("summary.json", summary)
    figs = plots.overlay_plots(baseline_run, optimized_run)
    for name, fig in figs.items():
        rundir.save_figure(name, fig, dpi=110)
    plots.close(figs)
    rows = ["| parameter | unit | baseline | optimized | change | bounds |", "|---|---|---:|---:|---:|---|"]
    for p, d in design.items():
        change = 100 * (d["final"] - d["initial"]) / d["initial"] if d["initial"] else float("nan")
        rows.append(f"| {p} | {d['unit']} | {d['initial']:.6g} | {d['final']:.6g} | {change:+.1f} % "
                    f"| [{d['lower']:g}, {d['upper']:g}] |")
    mrows = ["| metric | baseline | optimized |", "|---|---:|---:|"]
    for key in ("pitch_max_rad", "x_max_m", "z_max_m", "roll_max_rad", "recoil_max_m", "wheel_load_min_N",
                "settle_time_s"):
        mrows.append(f"| {key} | {baseline_run.metrics[key]:.6g} | {optimized_run.metrics[key]:.6g} |")
    report = [
        "# Design optimization", "",
        f"IPOPT: {result.status} after {result.iterations} iterations, {result.wall_time_s:.1f} s; objective "
        f"{result.objective_initial:.4g} -> {result.objective_final:.4g} (weighted peaks, each normalized by the "
        "baseline's).", "",
        "## Design", "", *rows, "", "## Metrics (re-simulated)", "", *mrows, "",
        "## Active bounds and constraints", "", *(f"- {a}" for a in result.active_bounds + result.active_constraints
                                                 or ["none"]), "",
        "![pitch and x](pitch_x.png)", "",
        "## Caveats", "",
        "- Single shooting with exact derivatives; the landscape can have several local optima, and this run "
        "started from one point only.",
        "- The ground and tire constants are a reading of the paper's Table 1 (configs/robot_paper.yaml); a design "
        "is only as good as them.", ""]
    rundir.write_text("report.md", "\n".join(report))
    say(f"designopt optimize: {result.status}, {result.iterations} iterations, {result.wall_time_s:.1f} s; "
        f"objective {result.objective_initial:.4g} -> {result.objective_final:.4g}; run directory {rundir.path}",
        *rows, *mrows)
    return summary

