"""The library API, for notebooks and scripts: what the commands do, without a run directory.

    import designopt
    cfg = designopt.load_config("configs/paper_burst3_15deg.yaml", ["firing.rounds=1"])
    run = designopt.simulate(cfg)
    run.metrics["pitch_max_rad"]            # summary.json's metrics (SI)
    table = run.history()                    # name -> array: what history.csv holds (SI, no pandas)

Each function takes a validated Config (``load_config``) and returns its study's result object:
``simulate`` a Simulation, ``optimize`` a DesignResult, ``pareto`` a ParetoResult,
``sensitivity`` a SensitivityResult, ``calibrate`` a CalibrationResult or TraceFitResult. Each
result has ``summary()`` (what summary.json holds) and ``save(run_dir)`` (the run directory the
command writes: the exact config, the outputs, the plots, report.md). The config checks the
commands make first (a robot that stands, a design section that can run) are made here too,
raising designopt.errors.ConfigError. The commands (designopt.cli) are these functions, the
run directory's provenance (config.yaml with the command line) and ``save``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from designopt.config import Config
from designopt.config import load_config as _load_config
from designopt.engine.executors import default_workers, make_executor
from designopt.io.progress import Progress
from designopt.io.rundir import RunDir
from designopt.io.simulation_outputs import save_simulation
from designopt.problems import sensitivity as sens
from designopt.problems.calibration import CalibrationResult
from designopt.problems.calibration import calibrate as _calibrate
from designopt.problems.calibration import check_calibration
from designopt.problems.design_config import check_design
from designopt.problems.design_result import DesignResult
from designopt.problems.optimize import DesignProblem
from designopt.problems.pareto import Study, check_pareto, run_study, seed_problem
from designopt.problems.pareto_result import ParetoResult
from designopt.problems.sensitivity_result import SensitivityResult
from designopt.problems.solve import optimize as _optimize
from designopt.problems.trace_result import TraceFitResult
from designopt.problems.traces import check_trace_calibration, fit_traces
from designopt.schema import to_plain
from designopt.simulation import robot_run
from designopt.simulation.robot_run import RobotRun

__all__ = ["load_config", "simulate", "optimize", "pareto", "sensitivity", "calibrate", "Simulation", "DesignResult",
           "ParetoResult", "SensitivityResult", "CalibrationResult", "TraceFitResult"]


def load_config(path, overrides: Sequence[str] = ()) -> Config:
    """Read, merge (``extends:``), override (``"key.path=value"``, as ``--set``) and validate a config."""
    return _load_config(path, list(overrides))[0]


@dataclass
class Simulation:
    """A robot-weapon transient (`designopt simulate`): ``metrics`` as summary.json holds them (SI),
    ``run`` the integrator's trajectory and model (designopt.simulation.robot_run.RobotRun)."""

    run: RobotRun
    cfg: Optional[Config] = None

    @property
    def metrics(self) -> dict:
        return self.run.metrics

    def table(self) -> tuple[list[str], np.ndarray]:
        """(header with units, rows): history.csv's columns, the event and extremum rows included."""
        return robot_run.history(self.run)

    def history(self) -> dict:
        """Column name (no unit) -> array, the columns of ``table``."""
        header, rows = self.table()
        return {h.rsplit(" [", 1)[0]: rows[:, j] for j, h in enumerate(header)}

    def summary(self) -> dict:
        return dict(self.run.metrics, wall_time_s=self.run.wall_time_s)

    def save(self, run_dir, *, say=lambda *_: None, force: bool = False, config_name: str = "config.yaml",
             figures=None) -> dict:
        """Write what `designopt simulate` writes (history.csv, events.csv, the plots, summary.json,
        report.md) into ``run_dir`` (a path, or a command's RunDir); returns the summary.
        ``figures``: an executor that draws the plots meanwhile (designopt.io.simulation_outputs.figure_worker)."""
        rundir = RunDir.for_result(run_dir, to_plain(self.cfg), force=force)
        return save_simulation(self.run, self.cfg, rundir, say=say, config_name=config_name, figures=figures)


def simulate(cfg: Config) -> Simulation:
    """The robot-weapon transient of ``cfg`` (single shot or burst)."""
    robot_run.require_standing(cfg, "config")
    return Simulation(robot_run.simulate(cfg), cfg)


def optimize(cfg: Config, *, echo: bool = False, log_file=None, say=lambda *_: None, **options) -> DesignResult:
    """IPOPT's design of ``cfg.design`` (its transcription and starts); ``result.config()`` is the
    optimized config, ``result.save(run_dir)`` writes what `designopt optimize` writes. ``echo``:
    IPOPT's table on stdout; ``say``: the study's lines (multi-start, robust); ``options``: the
    progress sinks of designopt.problems.solve.optimize (``progress``, ``notice``,
    ``worker_progress``)."""
    check_design(cfg, "config")
    return _optimize(cfg, echo=echo, log_file=None if log_file is None else Path(log_file), say=say, **options)


def pareto(cfg: Config, *, workers: Optional[int] = None, existing: Optional[dict] = None, on_record=None,
           progress: Optional[Progress] = None, log_dir=None, say=lambda *_: None) -> ParetoResult:
    """The Pareto front of ``cfg.pareto`` (epsilon-constraint), on the configured executor
    (``workers`` overrides its count); ``result.save(run_dir)`` writes what `designopt pareto`
    writes after its points. A resumed study: ``existing`` (point index -> record) are kept, not
    solved again. ``on_record(record, computed)``: called as each point finishes (the command
    writes points/NNN.* there); ``progress``: the study's progress line; ``log_dir``: where each
    point's IPOPT log goes."""
    check_pareto(cfg, "config")
    t0 = time.perf_counter()
    problem = DesignProblem(cfg)
    if cfg.pareto.executor.kind == "serial":   # the points are solved in this process: on this very model
        seed_problem(cfg, problem)
    study = Study(cfg, problem.norm, problem.theta0, problem.lower, problem.upper, cfg.pareto.points,
                  log_dir=None if log_dir is None else str(log_dir))
    ex = cfg.pareto.executor
    n_workers = default_workers(workers or ex.workers)
    existing, computed = dict(existing or {}), []

    def record(rec, was_computed):
        if was_computed:
            computed.append(rec["task"]["index"])
        if on_record is not None:
            on_record(rec, was_computed)
    say(f"designopt pareto: {cfg.pareto.points} points of {' vs '.join(cfg.pareto.objectives)}, "
        f"{cfg.pareto.chains} chains, executor {ex.kind}" + ("" if ex.kind == "serial" else f" ({n_workers} workers)")
        + (f"; resuming with {len(existing)} finished points" if existing else ""))
    executor = make_executor(ex.kind, n_workers, ex.address)
    try:
        records = run_study(study, executor, existing=existing, on_record=record,
                            progress=progress or Progress(cfg.pareto.points, enabled=False))
    finally:
        executor.close()
    return ParetoResult.of(study, records, problem, wall_time_s=time.perf_counter() - t0, computed=computed,
                           reused=list(existing))


def sensitivity(cfg: Config, *, say=lambda *_: None, notice=lambda *_: None, on_local=None) -> SensitivityResult:
    """The key-parameter ranking of ``cfg`` (its ``sensitivity`` section, or every numeric
    parameter); ``result.save(run_dir)`` writes what `designopt sensitivity` writes. ``say``,
    ``notice``: the study's lines and the Sobol' progress; ``on_local(local)``: called with the
    local sensitivities before the Sobol' runs begin."""
    sens.check_sensitivity(cfg, "config")
    local, sobol = sens.rank_parameters(cfg, say=say, notice=notice, on_local=on_local)
    return SensitivityResult(cfg, local, *(sobol or (None, None)))


def calibrate(cfg: Config, config_file=None, *, echo: bool = False, log_file=None,
              progress=None) -> CalibrationResult | TraceFitResult:
    """Fit ``cfg.calibration``: the weapon's parameters to target metrics (CalibrationResult), or,
    with ``calibration.traces``, the robot's and the ground's to measured traces (TraceFitResult;
    ``config_file`` locates the trace files, relative to it). ``result.save(run_dir)`` writes what
    `designopt calibrate` writes. ``progress``: the iteration sinks (designopt.io.progress; for a
    trace fit, pass number -> sinks)."""
    if cfg.calibration is not None and cfg.calibration.traces:
        if config_file is None:
            raise ValueError("calibrate: a trace fit needs config_file, the path the trace files are relative to")
        check_trace_calibration(cfg, config_file)
        return fit_traces(cfg, config_file, echo=echo, log_file=log_file, progress=progress)
    check_calibration(cfg, "config")
    return _calibrate(cfg, echo=echo, log_file=log_file, progress=progress or ())
