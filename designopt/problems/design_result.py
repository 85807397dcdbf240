"""The result of a design optimization (``designopt.optimize``, `designopt optimize`): the optimum
and its certificate, checked by re-simulating it (the round trip), with ``summary()`` (what
summary.json holds) and ``save(run_dir)`` (the run directory: optimized config, summary, report,
plots)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from designopt.config import Config, reference_config
from designopt.io import plots, progress, study_plots
from designopt.io.reports import (ROBUST_DESIGNS, check_table_md, comparison_images, design_table_md, metrics_table_md,
                                  scenario_table_md, unit_of)
from designopt.io.rundir import RunDir
from designopt.problems.design_config import check_case_config, scenario_config
from designopt.problems.robust import check_cases, compare_designs
from designopt.problems.terms import SIMULATED_METRIC
from designopt.schema import replace_path, to_plain, with_values
from designopt.simulation.robot_run import Simulations, stop_warnings
from designopt.version import __version__

#: design metric (designopt.problems.terms.summarize) -> the `simulate` metric it must reproduce (the
#: muzzle's: round by round, below)
ROUND_TRIP = {k: v for k, v in SIMULATED_METRIC.items() if k != "muzzle_peak"}
#: relative agreement the round trip must reach (issue: 0.1 %)
ROUND_TRIP_RTOL = 1e-3


@dataclass
class DesignResult:
    paths: list
    lower: np.ndarray
    upper: np.ndarray
    initial: np.ndarray
    final: np.ndarray
    objective_initial: float
    objective_final: float
    metrics_initial: dict
    metrics_final: dict
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    transcription: str = "shooting"
    active_bounds: list = field(default_factory=list)
    active_constraints: list = field(default_factory=list)
    starts: list = field(default_factory=list)        # StartResult.to_dict() of every start
    n_best: int = 1                                   # starts that reached the best value
    lower_unconverged: list = field(default_factory=list)   # starts (0-based) stopped early below the best
    normalization: dict = field(default_factory=dict)
    weights: dict = field(default_factory=dict)
    collocation: Optional[dict] = None                # the collocation passes and the reduction's error
    violated: dict = field(default_factory=dict)      # constraint -> violation (its unit) at the final design
    reference: Optional[dict] = None                  # design.reference: name, set, `simulate` metrics, objective
    scenario_normalization: Optional[dict] = None     # robust: scenario -> term -> normalization
    history: list = field(default_factory=list)       # the best start's progress rows (designopt.io.progress)
    best_start: int = 0                               # its index (0: the configured start)
    cfg: Optional[Config] = None                      # the config it solved
    nominal: Optional["DesignResult"] = None          # robust: the nominal problem's optimum, for comparison
    _checked: Optional[dict] = field(default=None, repr=False)
    simulations: Simulations = field(default_factory=Simulations, repr=False)   # the report's runs, each once

    def config(self, cfg: Optional[Config] = None, theta=None) -> Config:
        """The config at ``theta`` (default: the optimum): the optimized config."""
        return with_values(self.cfg if cfg is None else cfg, self.paths, self.final if theta is None else theta)

    def design(self) -> dict:
        """path -> {initial, final, lower, upper, unit}: summary.json's design table."""
        return {p: {"initial": float(self.initial[i]), "final": float(self.final[i]), "lower": float(self.lower[i]),
                    "upper": float(self.upper[i]), "unit": unit_of(p)} for i, p in enumerate(self.paths)}

    def check(self, say=lambda *_: None) -> dict:
        """The start and the optimum re-simulated by `simulate` (what `designopt simulate
        optimized.yaml` gives), the round trip against the optimizer's metrics, and, as the config
        asks, every design in every scenario (robust) and check case. Computed once."""
        if self._checked is None:
            cfg = self.cfg
            sim = self.simulations
            start_run, optimum_run = sim(self.config(theta=self.initial)), sim(self.config())
            checks = round_trip(self.metrics_final, optimum_run.metrics)
            out = {"start_run": start_run, "optimum_run": optimum_run, "round_trip": checks,
                   "worst": max(checks.items(), key=lambda kv: kv[1]["relative"])}
            if cfg.design.scenarios:
                out["scenarios"], out["worst_case_runs"] = robust_comparison(self, say)
            if cfg.design.checks:
                say(f"designopt optimize: re-simulating {len(cfg.design.checks)} check case(s)")
                out["checks"] = check_cases(cfg, check_designs(cfg, self.config(theta=self.initial), self.config()), sim)
            self._checked = out
        return self._checked

    def summary(self, say=lambda *_: None) -> dict:
        """What summary.json holds (SI): the design, both objectives, IPOPT's status, the
        re-simulated metrics and the round trip, the starts, and the scenarios and check cases."""
        checked, ms = self.check(say), self.cfg.design.multistart
        lower = [{"start": k + 1, "objective": self.starts[k]["objective"], "status": self.starts[k]["status"],
                  "config": f"starts/{k + 1:02d}.yaml"} for k in self.lower_unconverged]
        out = {
            "objective_initial": self.objective_initial, "objective_final": self.objective_final,
            "status": self.status, "success": self.success, "iterations": self.iterations,
            "wall_time_s": self.wall_time_s, "design": self.design(),
            "metrics_initial": checked["start_run"].metrics, "metrics_final": checked["optimum_run"].metrics,
            "design_metrics_initial": _jsonable(self.metrics_initial),
            "design_metrics_final": _jsonable(self.metrics_final),
            "objective_weights": self.weights, "objective_normalization": self.normalization,
            "active_bounds": self.active_bounds, "active_constraints": self.active_constraints,
            "violated_constraints": self.violated,
            "transcription": self.transcription_text(), "collocation": self.collocation,
            "multistart": {"starts": ms.starts, "seed": ms.seed, "reached_best": self.n_best, "runs": self.starts,
                           "lower_unconverged": lower},
            "reference": self.reference,
            "round_trip": checked["round_trip"], "round_trip_max_relative": checked["worst"][1]["relative"],
            "config_sha256": None, "designopt_version": __version__,
        }
        for key in ("scenarios", "checks"):
            if key in checked:
                out[key] = checked[key]
        return out

    def transcription_text(self) -> str:
        grid = self.cfg.design.peak_grid_s
        epigraph = (f"peak epigraphs on a {grid * 1e3:g} ms grid" if grid is not None else
                    "peak epigraphs on the largest located extrema")
        return (f"single shooting, {self.cfg.integration.method}, {epigraph}" if self.transcription == "shooting"
                else "direct collocation (Radau) of the robot, weapon forcing from the full coupled simulation")

    def save(self, run_dir, *, say=lambda *_: None, force: bool = False) -> dict:
        """Write the run directory (a path, or a command's RunDir): optimized.yaml and .json (the
        optimized config, valid as a config), starts/NN.yaml (starts stopped below the best),
        summary.json, report.md and the plots. Returns the summary."""
        rundir = RunDir.for_result(run_dir, to_plain(self.cfg), force=force)
        optimized = {k: v for k, v in to_plain(self.config()).items() if v is not None}
        rundir.write_yaml("optimized.yaml", optimized)
        rundir.write_json("optimized.json", optimized)
        for k in self.lower_unconverged:   # each a complete config: its design, to continue from
            theta = np.asarray(self.starts[k]["final"])
            rundir.write_yaml(f"starts/{k + 1:02d}.yaml",
                              {key: v for key, v in to_plain(self.config(theta=theta)).items() if v is not None})
        summary = dict(self.summary(say), config_sha256=rundir.config_sha256())
        rundir.write_json("summary.json", summary)
        figs = self._figures(self.check(say))
        for name, fig in figs.items():
            rundir.save_figure(name, fig, dpi=110)
        plots.close(figs)
        if self.history:   # the best start's iterations (history_start_NN.csv: each start's, from workers)
            progress.write_rows(rundir.path / "history.csv", self.history)
        report, lower_lines = self.report(summary, figs)
        rundir.write_text("report.md", "\n".join(report))
        self._say_outcome(say, summary, lower_lines, rundir)
        return summary

    def _figures(self, checked: dict) -> dict:
        cfg = self.cfg
        figs = study_plots.overlay_plots(checked["start_run"], checked["optimum_run"])
        figs.update(study_plots.comparison_plots(compared_runs(cfg, self, checked["start_run"], checked["optimum_run"]),
                                                 wheel_load_margin_N=cfg.design.wheel_load_margin_N,
                                                 recoil_limit_m=cfg.design.constraints.recoil_travel_max_m))
        if "worst_case_runs" in checked:   # robust: the three designs in the robust optimum's worst scenario
            figs.update({f"worst_case_{name}": fig for name, fig in study_plots.comparison_plots(
                checked["worst_case_runs"], wheel_load_margin_N=cfg.design.wheel_load_margin_N,
                recoil_limit_m=cfg.design.constraints.recoil_travel_max_m).items()})
        if self.history:
            figs.update(plots.convergence_plot(self.history, self.paths,
                                               "reference design" if cfg.design.reference is not None else "start"))
        return figs

    def report(self, summary: dict, figs) -> tuple[list[str], list[str]]:
        """(report.md's lines, the notes on starts stopped below the best)."""
        cfg, ms = self.cfg, self.cfg.design.multistart
        worst = max(summary["round_trip"].items(), key=lambda kv: kv[1]["relative"])
        mrows = metrics_table_md(summary["metrics_initial"], summary["metrics_final"], self.reference)
        terms = " + ".join(f"{w:.3g} x {t} / {self.normalization[t]:.4g}" for t, w in self.weights.items())
        normalized_by = ("the reference design's value, `simulate` of " + _reference_name(self.reference)
                         if self.reference is not None else "the start's value")
        starts_line = (f"{ms.starts} starts (the configured one and a Latin hypercube, seed {ms.seed}); {self.n_best} "
                       f"reached the best value (within {1e-3:g} relative)." if ms.starts > 1 else
                       "One start (design.multistart.starts: 1): the landscape can have several local optima; "
                       "set design.multistart.starts to search more of it.")
        lower_lines = [f"Start {c['start']} stopped ({c['status']}) at a lower objective, {c['objective']:.5g}, than "
                       f"the best converged start ({self.objective_final:.5g}): a better feasible design without "
                       f"IPOPT's certificate, saved as {c['config']}; raise design.max_iter, or continue it with "
                       f"`designopt optimize {c['config']}` (its objective is then normalized by that design)."
                       for c in summary["multistart"]["lower_unconverged"]]
        convergence = (["## Convergence", "", "Every IPOPT iteration of the "
                        + (f"best start ({self.best_start + 1})" if ms.starts > 1 else "run")
                        + " is a row of history.csv (objective, violation, the peak terms' epigraphs, each constraint "
                        "group's worst margin, the design in SI units)"
                        + ("; each start's is history_start_NN.csv" if ms.starts > 1 else "") + ".", "",
                        "![convergence](convergence.png)", ""] if self.history else [])
        report = [
            "# Design optimization", "",
            f"IPOPT: {self.status} after {self.iterations} iterations, {self.wall_time_s:.1f} s "
            f"({summary['transcription']}); objective {self.objective_initial:.4g} -> {self.objective_final:.4g}"
            + (f" (the reference design: {self.reference['objective']:.4g})." if self.reference else "."), "",
            "## Side by side (re-simulated by `designopt simulate`, the optimum as `simulate optimized.yaml` gives it)",
            "", *mrows, "",
            f"Round trip: the optimizer's metrics and the re-simulation agree to {worst[1]['relative']:.2g} relative "
            f"(worst: {worst[0]}; required {ROUND_TRIP_RTOL:g}).", "",
            f"Objective: {terms} (relative weights; each term over {normalized_by}, SI units: below 1 is better "
            "than it).", "", starts_line, "",
            *(line for c in lower_lines for line in (c, "")),
            "## Design", "", *design_table_md(summary["design"]), "",
            *(scenario_table_md(summary["scenarios"]) if cfg.design.scenarios else []),
            *(check_table_md(summary["checks"]) if cfg.design.checks else []),
            "## Active bounds and constraints", "", *(f"- {a}" for a in self.active_bounds + self.active_constraints
                                                     or ["none"]), "",
            "![pitch and x](pitch_x.png)", "",
            ("The reference design, the start and the optimum" if cfg.design.reference is not None else
             "Start and optimum") + " side by side: every DOF with its peak (compare_dofs.png), the wheel loads with "
            "the required margin (compare_wheel_loads.png), the muzzle error of each round (compare_muzzle.png)"
            + (", the groups at the target (compare_target.png)." if "compare_target.png" in figs else "."), "",
            *comparison_images(figs), *convergence,
            "## Caveats", "",
            "- Exact derivatives and a quasi-Newton Hessian: a local optimum; see the multi-start line above.",
            "- The ground and tire constants are a reading of the paper's Table 1 (configs/robot_paper.yaml); a "
            "design is only as good as them.", ""]
        if self.collocation is not None:
            err = self.collocation["reduction_error"]
            report[-1:-1] = ["- Collocation uses a model reduction (the weapon's internal motion and gas force from "
                             "the full coupled simulation); its error at the optimum: "
                             + ", ".join(f"{k} {v['relative']:.2g}" for k, v in err.items()) + "."]
        return report, lower_lines

    def _say_outcome(self, say, summary: dict, lower_lines, rundir: RunDir) -> None:
        worst = max(summary["round_trip"].items(), key=lambda kv: kv[1]["relative"])
        if worst[1]["relative"] > ROUND_TRIP_RTOL:
            say(f"designopt optimize: WARNING: re-simulating the optimum differs from the optimizer's metrics by "
                f"{worst[1]['relative']:.2g} in {worst[0]} (more than {ROUND_TRIP_RTOL:g}); tighten integration.rtol")
        for line in lower_lines:
            say(f"designopt optimize: NOTE: {line}")
        for line in stop_warnings(summary["metrics_final"]):   # the optimum, re-simulated
            say(f"designopt optimize: the optimum: {line}")
        say(f"designopt optimize: {self.status}, {self.iterations} iterations, {self.wall_time_s:.1f} s; "
            f"objective {self.objective_initial:.4g} -> {self.objective_final:.4g}; run directory {rundir.path}",
            *design_table_md(summary["design"]),
            *metrics_table_md(summary["metrics_initial"], summary["metrics_final"], self.reference))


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


def check_designs(cfg: Config, start: Config, optimum: Config) -> dict:
    """The designs a report re-simulates in each check case (design.checks), label -> config."""
    designs = {"start": start, "optimized": optimum}
    return designs if cfg.design.reference is None else {"reference": reference_config(cfg), **designs}


def report_configs(cfg: Config, paths, initial, final) -> list[Config]:
    """The configs a DesignResult's report (``check`` and its figures) simulates that the start and
    the optimum alone decide: the start and the optimum, the reference design, the start and the
    optimum in every scenario, every check case of the ``check_designs``. (A robust report's
    nominal optimum in every scenario is not among them.) Simulated into a ``Simulations`` before
    the report, they are the report's runs."""
    start, optimum = with_values(cfg, paths, initial), with_values(cfg, paths, final)
    out = [start, optimum] + ([] if cfg.design.reference is None else [reference_config(cfg)])
    for i in range(len(cfg.design.scenarios)):
        out += [with_values(scenario_config(cfg, i), paths, theta) for theta in (initial, final)]
    designs = check_designs(cfg, start, optimum)
    return out + [check_case_config(cfg, d, i) for i in range(len(cfg.design.checks)) for d in designs.values()]


def _jsonable(metrics: dict) -> dict:
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in metrics.items()}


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
    return {ref.name: result.simulations(reference), **runs}


def _reference_name(reference: dict) -> str:
    changes = ", ".join(f"{k}: {v}" for k, v in reference["set"].items())
    return f"{reference['name']!r} (the config with {changes})" if changes else f"{reference['name']!r} (the config)"


def robust_comparison(result: DesignResult, say) -> tuple[dict, dict]:
    """A robust run's `scenarios` block and the runs of its worst case (label -> RobotRun): the
    baseline, nominal-optimal (``result.nominal``, solved by designopt.problems.solve.optimize)
    and robust-optimal designs re-simulated in every scenario; the worst case's improvement over
    the nominal optimum; the names of the figures of the three designs in the robust optimum's
    worst scenario."""
    cfg, nominal = result.cfg, result.nominal
    say("designopt optimize: re-simulating the baseline, the nominal and the robust optimum in every scenario")
    norms = result.scenario_normalization
    runs = {}
    designs = dict(zip(ROBUST_DESIGNS, (result.initial, nominal.final, result.final)))
    block = compare_designs(cfg, designs, norms, runs, result.simulations)
    worst_nominal, worst_robust = (block["by_design"][d]["worst"] for d in ROBUST_DESIGNS[1:])
    case = block["by_design"]["robust_optimal"]["worst_scenario"]
    block["worst_case_plots"] = {"scenario": case,
                                 "files": [f"worst_case_{name}" for name in study_plots.comparison_files(runs[case])]}
    block.update({
        "robust": cfg.design.robust, "normalization": norms,
        "nominal_optimization": {"status": nominal.status, "success": nominal.success,
                                 "iterations": nominal.iterations, "objective_final": nominal.objective_final,
                                 "final": dict(zip(nominal.paths, map(float, nominal.final)))},
        "worst_case_improvement_percent": 100.0 * (worst_nominal - worst_robust) / worst_nominal})
    return block, runs[case]
