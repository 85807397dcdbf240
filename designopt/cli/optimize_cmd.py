"""The `optimize` command: IPOPT design, then the run directory (optimized config, report, plots)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from designopt.cli.export_cmd import design_table_md, unit_of
from designopt.config import Config, load_config, reference_config
from designopt.engine import interrupts
from designopt.io import plots, progress, study_plots
from designopt.io.reports import comparison_images, metrics_table_md
from designopt.io.rundir import RunDir, RunDirError
from designopt.problems.design_config import without_scenarios
from designopt.problems.robust import check_cases, compare_designs
from designopt.problems.solve import optimize
from designopt.problems.terms import SIMULATED_METRIC
from designopt.schema import ConfigError, get_path, load_yaml, replace_path, to_plain
from designopt.simulation.robot_run import simulate, stop_warnings
from designopt.units import metric_label
from designopt.version import __version__

#: design metric (designopt.problems.terms.summarize) -> the `simulate` metric it must reproduce (the
#: muzzle's: round by round, below)
ROUND_TRIP = {k: v for k, v in SIMULATED_METRIC.items() if k != "muzzle_peak"}
#: relative agreement the round trip must reach (issue: 0.1 %)
ROUND_TRIP_RTOL = 1e-3


def round_trip(design_metrics: dict, simulated: dict) -> dict:
    """Each design metric against what `simulate` gives for the same design: values, relative error."""
    pairs = [(k, v) for k, v in ROUND_TRIP.items() if k in design_metrics and v in simulated]
    pairs += [(f"muzzle_error_rad_{k}", None) for k in range(len(simulated["muzzle_error_rad"]))]
    out = {}
    for key, sim_key in pairs:
        if sim_key is None:
            k = int(key.rsplit("_", 1)[1])
            a, b = design_metrics["muzzle_error_rad_by_round"][k], simulated["muzzle_error_rad"][k]
        else:
            a, b = design_metrics[key], simulated[sim_key]
        out[key] = {"optimizer": float(a), "simulate": float(b), "relative": abs(a - b) / max(abs(b), 1e-300)}
    return out


def _jsonable(metrics: dict) -> dict:
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in metrics.items()}


@interrupts.recorded
def run_optimize_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    sha = rundir.write_provenance(plain, args.config.read_text(), args.argv)
    result = None
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    # every iteration: history.csv (kept if the run stops) and, unless -q, a line on stderr;
    # IPOPT's own table goes to ipopt.log, and to the terminal with -v
    sinks = progress.command_sinks(rundir.path / "history.csv", quiet)
    in_workers = progress.WorkerProgress(lines=not quiet, history_dir=rundir.path)
    notice = (lambda line: None) if quiet else progress.notice
    try:
        notice(f"designopt optimize: building the design model and the reference ({len(cfg.design.variables)} "
               f"design variables); IPOPT's log: {rundir.path / 'ipopt.log'}")
        result = optimize(cfg, log_file=rundir.log_path("ipopt.log"), echo=verbose and not args.json, say=say,
                          progress=sinks, notice=notice, worker_progress=in_workers)
        notice("designopt optimize: re-simulating the start and the optimum for the report")
        return _write_results(cfg, rundir, args, say, sha, result)
    except (Exception, KeyboardInterrupt) as err:
        interrupt = interrupts.as_interrupt(err)
        if interrupt is None:
            raise
        raise save_last_iterate(cfg, rundir, interrupt, result) from None


def save_last_iterate(cfg: Config, rundir: RunDir, err: interrupts.Interrupted, result=None) -> interrupts.Interrupted:
    """An interrupted optimization's last iterate as the config to continue from, last_iterate.yaml
    (each design variable's ``initial`` set to it): the optimum if only the report was left, else
    the iterate IPOPT had reached, else (stopped before IPOPT began) the start. Returns ``err``
    with the line's detail and the summary's fields."""
    start = [v.initial if v.initial is not None else get_path(cfg, v.path) for v in cfg.design.variables]
    if result is not None:
        theta, iterations = result.final, result.iterations
        what = f"the optimization had finished ({result.status}), its report had not; its design"
    elif isinstance(err, interrupts.RunInterrupted):
        theta, iterations = err.last_iterate, err.iterations
        what = f"IPOPT stopped after {iterations} iteration{'s' if iterations != 1 else ''}; the last iterate"
    else:
        theta, iterations, what = start, 0, "stopped before IPOPT had an iterate; the start"
    resumed = cfg
    for i, value in enumerate(theta):
        resumed = replace_path(resumed, f"design.variables[{i}].initial", float(value))
    return interrupts.save_last_iterate(err, rundir, to_plain(resumed), "optimize",
                                        f"{what} (the design variables' initial values)", {
        "stage": "report" if result is not None else "optimization", "iterations": iterations,
        "design": {v.path: {"initial": float(start[i]), "final": float(theta[i]), "lower": v.lower, "upper": v.upper,
                            "unit": unit_of(v.path)} for i, v in enumerate(cfg.design.variables)}},
        continue_with=f"designopt optimize --resume {rundir.path}")


def resumed_config(run_dir: Path) -> tuple[str, str]:
    """(YAML text, one line saying what it continues) of the config that continues the optimization
    run ``run_dir`` (``designopt optimize --resume RUN_DIR``): the exact config it ran (config.yaml)
    with each design variable's ``initial`` at the run's last iterate, which is last_iterate.yaml's
    (the run was interrupted) or summary.json's final design (it ended: at design.max_iter,
    unconverged or converged). One start: multi-start continues its best start's iterate. Where the
    run's objective was relative to its start (no design.reference), that start becomes the
    reference, so the objective keeps its scale: 1 is still the first run's start (as `simulate`
    measures it, which the design model matches to the round trip's 1e-3). IPOPT itself starts
    afresh there (its multipliers and barrier parameter are not kept). RunDirError when
    ``run_dir`` holds no optimize run to continue."""
    run_dir = Path(run_dir)
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise RunDirError(f"--resume {run_dir}: no config.yaml there; expected the run directory of a "
                          "`designopt optimize` run")
    try:
        plain = load_yaml(config_file)
        cfg = load_config(config_file)[0]
    except ConfigError as err:
        raise RunDirError(f"--resume {run_dir}: its config.yaml does not load: {err}") from None
    if cfg.design is None or not cfg.design.variables:
        raise RunDirError(f"--resume {run_dir}: its config has no design section: not an optimize run")
    paths = [v.path for v in cfg.design.variables]
    start = [v.initial if v.initial is not None else get_path(cfg, v.path) for v in cfg.design.variables]
    last_file, summary_file = run_dir / "last_iterate.yaml", run_dir / "summary.json"
    if last_file.is_file():
        variables = (load_yaml(last_file).get("design") or {}).get("variables") or []
        theta = [var.get("initial") for var in variables]
        source = f"the last iterate of the interrupted run {run_dir} (last_iterate.yaml)"
    elif summary_file.is_file():
        try:
            design = json.loads(summary_file.read_text()).get("design") or {}
        except (OSError, ValueError) as err:
            raise RunDirError(f"--resume {run_dir}: summary.json is unreadable ({err})") from None
        theta = [(design.get(p) or {}).get("final") if isinstance(design.get(p), dict) else None for p in paths]
        source = f"the final design of the run {run_dir} (summary.json)"
    else:
        raise RunDirError(f"--resume {run_dir}: neither last_iterate.yaml (an interrupted run) nor summary.json "
                          "(a finished one) is there: nothing to continue from")
    if len(theta) != len(paths) or any(not isinstance(v, (int, float)) for v in theta):
        raise RunDirError(f"--resume {run_dir}: {source} does not give a value for each of the design "
                          f"variables {', '.join(paths)}")
    design_plain = plain["design"]
    for var, value in zip(design_plain["variables"], theta):
        var["initial"] = float(value)
    if design_plain.get("reference") is None:
        design_plain["reference"] = {"name": "first_start",
                                     "set": {p: float(v) for p, v in zip(paths, start)}}
    design_plain["multistart"] = dict(design_plain.get("multistart") or {}, starts=1)
    note = f"continues from {source}"
    header = (f"# designopt optimize --resume: {note}.\n# The design variables' initial values are that "
              "iterate; design.reference is the first run's start (the objective's 1), one start.\n")
    return header + yaml.safe_dump({k: v for k, v in plain.items() if v is not None}, sort_keys=False), note


def compared_runs(cfg: Config, result, start_run, optimum_run) -> dict:
    """The designs compare_*.png draw, label -> RobotRun: the reference design (design.reference,
    simulated here) when there is one and it is not the start, then the start and the optimum."""
    runs = {"start": start_run, "optimum": optimum_run}
    ref = cfg.design.reference
    if ref is None:
        return runs
    reference = reference_config(cfg)
    start = result.config(cfg, result.initial)
    if to_plain(reference) == to_plain(replace_path(start, "design", None)):   # the start is the reference design
        return {f"start = {ref.name}": start_run, "optimum": optimum_run}
    return {ref.name: simulate(reference), **runs}


def _write_results(cfg: Config, rundir: RunDir, args, say, sha: str, result) -> dict:
    """The run directory of a finished optimization: optimized config, re-simulation, summary, report, plots."""
    optimized = result.config(cfg)
    optimized_plain = to_plain(optimized)
    rundir.write_yaml("optimized.yaml", {k: v for k, v in optimized_plain.items() if v is not None})
    rundir.write_json("optimized.json", {k: v for k, v in optimized_plain.items() if v is not None})
    # the optimized design re-simulated by `simulate` (what `designopt simulate optimized.yaml` gives)
    baseline_run, optimized_run = (simulate(result.config(cfg, result.initial)),
                                    simulate(optimized))
    checks = round_trip(result.metrics_final, optimized_run.metrics)
    worst = max(checks.items(), key=lambda kv: kv[1]["relative"])
    design = {p: {"initial": float(result.initial[i]), "final": float(result.final[i]),
                  "lower": float(result.lower[i]), "upper": float(result.upper[i]), "unit": unit_of(p)}
              for i, p in enumerate(result.paths)}
    ms = cfg.design.multistart
    lower = []
    for k in result.lower_unconverged:   # each a complete config: its design, to continue from
        run = result.starts[k]
        name = f"starts/{k + 1:02d}.yaml"
        rundir.write_yaml(name, {key: v for key, v in to_plain(result.config(cfg, np.asarray(run["final"]))).items()
                                 if v is not None})
        lower.append({"start": k + 1, "objective": run["objective"], "status": run["status"], "config": name})
    grid = cfg.design.peak_grid_s
    epigraph = (f"peak epigraphs on a {grid * 1e3:g} ms grid" if grid is not None else
                "peak epigraphs on the largest located extrema")
    transcription = (f"single shooting, {cfg.integration.method}, {epigraph}" if result.transcription == "shooting"
                     else "direct collocation (Radau) of the robot, weapon forcing from the full coupled simulation")
    summary = {
        "objective_initial": result.objective_initial, "objective_final": result.objective_final,
        "status": result.status, "success": result.success, "iterations": result.iterations,
        "wall_time_s": result.wall_time_s, "design": design,
        "metrics_initial": baseline_run.metrics, "metrics_final": optimized_run.metrics,
        "design_metrics_initial": _jsonable(result.metrics_initial),
        "design_metrics_final": _jsonable(result.metrics_final),
        "objective_weights": result.weights, "objective_normalization": result.normalization,
        "active_bounds": result.active_bounds, "active_constraints": result.active_constraints,
        "violated_constraints": result.violated,
        "transcription": transcription, "collocation": result.collocation,
        "multistart": {"starts": ms.starts, "seed": ms.seed, "reached_best": result.n_best, "runs": result.starts,
                       "lower_unconverged": lower},
        "reference": result.reference,
        "round_trip": checks, "round_trip_max_relative": worst[1]["relative"],
        "config_sha256": sha, "designopt_version": __version__,
    }
    if cfg.design.scenarios:
        summary["scenarios"] = robust_comparison(cfg, result, rundir, say)
    if cfg.design.checks:
        say(f"designopt optimize: re-simulating {len(cfg.design.checks)} check case(s)")
        designs = {"start": result.config(cfg, result.initial), "optimized": optimized}
        if cfg.design.reference is not None:
            designs = {"reference": reference_config(cfg), **designs}
        summary["checks"] = check_cases(cfg, designs)
    rundir.write_json("summary.json", summary)
    figs = study_plots.overlay_plots(baseline_run, optimized_run)
    limits = cfg.design.constraints
    figs.update(study_plots.comparison_plots(compared_runs(cfg, result, baseline_run, optimized_run),
                                       wheel_load_margin_N=cfg.design.wheel_load_margin_N,
                                       recoil_limit_m=limits.recoil_travel_max_m))
    if result.history:   # the best start's iterations (history_start_NN.csv: each start's, from workers)
        progress.write_rows(rundir.path / "history.csv", result.history)
        figs.update(plots.convergence_plot(result.history, result.paths,
                                           "reference design" if cfg.design.reference is not None else "start"))
    for name, fig in figs.items():
        rundir.save_figure(name, fig, dpi=110)
    plots.close(figs)
    rows = design_table_md(design)
    mrows = metrics_table_md(baseline_run.metrics, optimized_run.metrics, result.reference)
    terms = " + ".join(f"{w:.3g} x {t} / {result.normalization[t]:.4g}" for t, w in result.weights.items())
    normalized_by = ("the reference design's value, `simulate` of " + _reference_name(result.reference)
                     if result.reference is not None else "the start's value")
    starts_line = (f"{ms.starts} starts (the configured one and a Latin hypercube, seed {ms.seed}); {result.n_best} "
                   f"reached the best value (within {1e-3:g} relative)." if ms.starts > 1 else
                   "One start (design.multistart.starts: 1): the landscape can have several local optima; "
                   "set design.multistart.starts to search more of it.")
    lower_lines = [f"Start {c['start']} stopped ({c['status']}) at a lower objective, {c['objective']:.5g}, than the "
                   f"best converged start ({result.objective_final:.5g}): a better feasible design without IPOPT's "
                   f"certificate, saved as {c['config']}; raise design.max_iter, or continue it with "
                   f"`designopt optimize {c['config']}` (its objective is then normalized by that design)."
                   for c in lower]
    report = [
        "# Design optimization", "",
        f"IPOPT: {result.status} after {result.iterations} iterations, {result.wall_time_s:.1f} s ({transcription}); "
        f"objective {result.objective_initial:.4g} -> {result.objective_final:.4g}"
        + (f" (the reference design: {result.reference['objective']:.4g})." if result.reference else "."), "",
        "## Side by side (re-simulated by `designopt simulate`, the optimum as `simulate optimized.yaml` gives it)", "",
        *mrows, "",
        f"Round trip: the optimizer's metrics and the re-simulation agree to {worst[1]['relative']:.2g} relative "
        f"(worst: {worst[0]}; required {ROUND_TRIP_RTOL:g}).", "",
        f"Objective: {terms} (relative weights; each term over {normalized_by}, SI units: below 1 is better "
        "than it).", "", starts_line, "",
        *(line for c in lower_lines for line in (c, "")),
        "## Design", "", *rows, "",
        "## Active bounds and constraints", "", *(f"- {a}" for a in result.active_bounds + result.active_constraints
                                                 or ["none"]), "",
        "![pitch and x](pitch_x.png)", "",
        ("The reference design, the start and the optimum" if cfg.design.reference is not None else
         "Start and optimum") + " side by side: every DOF with its peak (compare_dofs.png), the wheel loads with "
        "the required margin (compare_wheel_loads.png), the muzzle error of each round (compare_muzzle.png)"
        + (", the groups at the target (compare_target.png)." if "compare_target.png" in figs else "."), "",
        *comparison_images(figs),
        *(["## Convergence", "", "Every IPOPT iteration of the " + (f"best start ({result.best_start + 1})"
                                                                    if ms.starts > 1 else "run")
           + " is a row of history.csv (objective, violation, the peak terms' epigraphs, each constraint "
           "group's worst margin, the design in SI units)" + ("; each start's is history_start_NN.csv"
                                                             if ms.starts > 1 else "") + ".", "",
           "![convergence](convergence.png)", ""] if result.history else []),
        "## Caveats", "",
        "- Exact derivatives and a quasi-Newton Hessian: a local optimum; see the multi-start line above.",
        "- The ground and tire constants are a reading of the paper's Table 1 (configs/robot_paper.yaml); a design "
        "is only as good as them.", ""]
    if cfg.design.scenarios:
        at = report.index("## Active bounds and constraints")
        report[at:at] = scenario_table_md(summary["scenarios"])
    if cfg.design.checks:
        at = report.index("## Active bounds and constraints")
        report[at:at] = check_table_md(summary["checks"])
    if result.collocation is not None:
        err = result.collocation["reduction_error"]
        report[-1:-1] = ["- Collocation uses a model reduction (the weapon's internal motion and gas force from the "
                         "full coupled simulation); its error at the optimum: "
                         + ", ".join(f"{k} {v['relative']:.2g}" for k, v in err.items()) + "."]
    rundir.write_text("report.md", "\n".join(report))
    if worst[1]["relative"] > ROUND_TRIP_RTOL:
        say(f"designopt optimize: WARNING: re-simulating the optimum differs from the optimizer's metrics by "
            f"{worst[1]['relative']:.2g} in {worst[0]} (more than {ROUND_TRIP_RTOL:g}); tighten integration.rtol")
    for line in lower_lines:
        say(f"designopt optimize: NOTE: {line}")
    for line in stop_warnings(optimized_run.metrics):   # the optimum, re-simulated
        say(f"designopt optimize: the optimum: {line}")
    say(f"designopt optimize: {result.status}, {result.iterations} iterations, {result.wall_time_s:.1f} s; "
        f"objective {result.objective_initial:.4g} -> {result.objective_final:.4g}; run directory {rundir.path}",
        *rows, *mrows)
    return summary


def _reference_name(reference: dict) -> str:
    changes = ", ".join(f"{k}: {v}" for k, v in reference["set"].items())
    return f"{reference['name']!r} (the config with {changes})" if changes else f"{reference['name']!r} (the config)"


#: the designs a robust run compares in every scenario, in the report's column order
ROBUST_DESIGNS = ("baseline", "nominal_optimal", "robust_optimal")


def robust_comparison(cfg: Config, result, rundir: RunDir, say) -> dict:
    """A robust run's `scenarios` block: the nominal design problem (the config's own ground,
    no scenarios) solved too, and the baseline, nominal-optimal and robust-optimal designs
    re-simulated in every scenario; the worst case's improvement over the nominal optimum."""
    say("designopt optimize: solving the nominal problem (the config's own case) for comparison")
    nominal = optimize(without_scenarios(cfg), log_file=rundir.log_path("nominal/ipopt.log"), echo=False, say=say)
    norms = result.scenario_normalization
    runs = {}
    block = compare_designs(cfg, dict(zip(ROBUST_DESIGNS, (result.initial, nominal.final, result.final))), norms, runs)
    worst_nominal, worst_robust = (block["by_design"][d]["worst"] for d in ROBUST_DESIGNS[1:])
    # the three designs side by side in the robust optimum's worst scenario
    case = block["by_design"]["robust_optimal"]["worst_scenario"]
    figs = study_plots.comparison_plots(runs[case], wheel_load_margin_N=cfg.design.wheel_load_margin_N,
                                  recoil_limit_m=cfg.design.constraints.recoil_travel_max_m)
    block["worst_case_plots"] = {"scenario": case, "files": [f"worst_case_{name}" for name in figs]}
    for name, fig in figs.items():
        rundir.save_figure(f"worst_case_{name}", fig, dpi=110)
    plots.close(figs)
    block.update({
        "robust": cfg.design.robust, "normalization": norms,
        "nominal_optimization": {"status": nominal.status, "success": nominal.success,
                                 "iterations": nominal.iterations, "objective_final": nominal.objective_final,
                                 "final": dict(zip(nominal.paths, map(float, nominal.final)))},
        "worst_case_improvement_percent": 100.0 * (worst_nominal - worst_robust) / worst_nominal})
    return block


def scenario_table_md(block: dict) -> list[str]:
    """The report's side-by-side table: each scenario's objective for the three designs."""
    head = " | ".join(ROBUST_DESIGNS)
    rows = ["## Scenarios (re-simulated by `designopt simulate`)", "",
            f"Objective in each scenario, each term over the baseline design's value in that scenario; robust "
            f"objective: the {block['robust']} case.", "",
            f"| scenario | {head} |", "|---|" + "---:|" * len(ROBUST_DESIGNS)]
    for name, row in block["by_scenario"].items():
        rows.append(f"| {name} | " + " | ".join(f"{row[d]['objective']:.5g}" for d in ROBUST_DESIGNS) + " |")
    by = block["by_design"]
    rows.append("| **worst** | " + " | ".join(f"{by[d]['worst']:.5g} ({by[d]['worst_scenario']})"
                                             for d in ROBUST_DESIGNS) + " |")
    rows.append("| **mean** | " + " | ".join(f"{by[d]['mean']:.5g}" for d in ROBUST_DESIGNS) + " |")
    rows += ["", f"Worst case of the robust optimum against the nominal optimum: "
             f"{block['worst_case_improvement_percent']:.3g} % better (negative: worse).", ""]
    if "worst_case_plots" in block:
        rows += [f"The three designs in the robust optimum's worst scenario, {block['worst_case_plots']['scenario']!r}:",
                 "", *comparison_images(block["worst_case_plots"]["files"])]
    metric_keys = list(next(iter(block["by_scenario"].values()))["baseline"]["metrics"])
    rows += [f"| scenario | metric | {head} |", "|---|---|" + "---:|" * len(ROBUST_DESIGNS)]
    for name, row in block["by_scenario"].items():
        for key in metric_keys:
            label, unit, _ = metric_label(key)
            rows.append(f"| {name} | {label} [{unit}] | " + " | ".join(_cell(row[d]["metrics"][key], key)
                                                                      for d in ROBUST_DESIGNS) + " |")
    violated = {d: by[d]["violated"] for d in ROBUST_DESIGNS if by[d]["violated"]}
    rows += ["", "Constraints violated (by simulate): " + ("; ".join(
        f"{d}: " + ", ".join(f"{k} by {v:.3g}" for k, v in vs.items()) for d, vs in violated.items()) or "none"), ""]
    return rows


def check_table_md(block: dict) -> list[str]:
    """The report's check cases: each design's metrics, stop contacts and violations in each."""
    labels = list(next(iter(block.values())))
    rows = ["## Check cases (re-simulated by `designopt simulate`; design.checks)", "",
            f"| case | metric | {' | '.join(labels)} |", "|---|---|" + "---:|" * len(labels)]
    for name, by in block.items():
        keys = [k for k in by[labels[-1]] if k not in ("stop_contacts", "violations")]
        for key in keys:
            label, unit, _ = metric_label(key)
            rows.append(f"| {name} | {label} [{unit}] | " + " | ".join(_cell(by[d][key], key) if key in by[d] else "-"
                                                                      for d in labels) + " |")
        rows.append(f"| {name} | stop contacts | " + " | ".join(
            ", ".join(c["stop"] for c in by[d]["stop_contacts"]) or "none" for d in labels) + " |")
        rows.append(f"| {name} | constraints violated | " + " | ".join(
            ", ".join(by[d]["violations"]) or "none" if "violations" in by[d] else "-" for d in labels) + " |")
    return rows + [""]


def _cell(value, key: str) -> str:
    """A metric (the largest of a per-round list) in its engineering unit."""
    return f"{metric_label(key)[2] * (max(value) if isinstance(value, list) else value):.6g}"
