"""The library API, for notebooks and scripts: what the commands do, without a run directory.

    import designopt
    cfg = designopt.load_config("configs/paper_burst3_15deg.yaml", ["firing.rounds=1"])
    run = designopt.simulate(cfg)
    run.metrics["pitch_max_rad"]            # summary.json's metrics (SI)
    table = run.history()                    # name -> array: what history.csv holds (SI, no pandas)

Each function takes a validated Config (``load_config``) and returns its study's result object:
``simulate`` a Simulation, ``optimize`` a DesignResult, ``pareto`` a ParetoResult,
``sensitivity`` a SensitivityResult, ``calibrate`` a CalibrationResult or TraceFitResult. The
config checks the commands make first (a robot that stands, a design section that can run) are
made here too, raising designopt.errors.ConfigError. The commands (designopt.cli) add the run
directory, the plots and the report to these.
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
from designopt.problems import sensitivity as sens
from designopt.problems.calibration import CalibrationResult
from designopt.problems.calibration import calibrate as _calibrate
from designopt.problems.calibration import check_calibration
from designopt.problems.design_config import check_design
from designopt.problems.design_result import DesignResult
from designopt.problems.optimize import DesignProblem
from designopt.problems.pareto import Progress, Study, check_pareto, run_study
from designopt.problems.pareto_result import ParetoResult
from designopt.problems.solve import optimize as _optimize
from designopt.problems.traces import TraceFitResult, check_trace_calibration, fit_traces
from designopt.simulation import robot_run
from designopt.simulation.robot_run import RobotRun

__all__ = ["load_config", "simulate", "optimize", "pareto", "sensitivity", "calibrate", "Simulation", "ParetoResult",
           "SensitivityResult"]


def load_config(path, overrides: Sequence[str] = ()) -> Config:
    """Read, merge (``extends:``), override (``"key.path=value"``, as ``--set``) and validate a config."""
    return _load_config(path, list(overrides))[0]


@dataclass
class Simulation:
    """A robot-weapon transient (`designopt simulate`): ``metrics`` as summary.json holds them (SI),
    ``run`` the integrator's trajectory and model (designopt.simulation.robot_run.RobotRun)."""

    run: RobotRun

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


def simulate(cfg: Config) -> Simulation:
    """The robot-weapon transient of ``cfg`` (single shot or burst)."""
    robot_run.require_standing(cfg, "config")
    return Simulation(robot_run.simulate(cfg))


def optimize(cfg: Config, *, echo: bool = False, log_file=None, say=lambda *_: None, **options) -> DesignResult:
    """IPOPT's design of ``cfg.design`` (its transcription and starts); ``result.config()`` is the
    optimized config, ``result.save(run_dir)`` writes what `designopt optimize` writes. ``echo``:
    IPOPT's table on stdout; ``say``: the study's lines (multi-start, robust); ``options``: the
    progress sinks of designopt.problems.solve.optimize (``progress``, ``notice``,
    ``worker_progress``)."""
    check_design(cfg, "config")
    return _optimize(cfg, echo=echo, log_file=None if log_file is None else Path(log_file), say=say, **options)


def pareto(cfg: Config, *, workers: Optional[int] = None) -> ParetoResult:
    """The Pareto front of ``cfg.pareto`` (epsilon-constraint), on the configured executor;
    ``result.save(run_dir)`` writes what `designopt pareto` writes after its points."""
    check_pareto(cfg, "config")
    problem = DesignProblem(cfg)
    study = Study(cfg, problem.norm, problem.theta0, problem.lower, problem.upper, cfg.pareto.points)
    ex = cfg.pareto.executor
    executor = make_executor(ex.kind, default_workers(workers or ex.workers), ex.address)
    t0 = time.perf_counter()
    try:
        records = run_study(study, executor, existing={}, on_record=lambda *_: None,
                            progress=Progress(cfg.pareto.points, enabled=False))
    finally:
        executor.close()
    return ParetoResult.of(study, records, problem, wall_time_s=time.perf_counter() - t0, computed=sorted(records))


@dataclass
class SensitivityResult:
    """Exact local sensitivities d ln J / d ln p of every metric (``local``), and Sobol' indices
    when ``cfg.sensitivity.sobol`` asks for them (``sobol``)."""

    local: sens.LocalSensitivity
    sobol: Optional[sens.SobolResult] = None

    def ranking(self, metric: str) -> list:
        """[(parameter path, elasticity)] of ``metric``, the largest |e| first."""
        return self.local.ranking(metric)


def sensitivity(cfg: Config) -> SensitivityResult:
    """The key-parameter ranking of ``cfg`` (its ``sensitivity`` section, or every numeric parameter)."""
    sens.check_sensitivity(cfg, "config")
    local, sobol = sens.rank_parameters(cfg)
    return SensitivityResult(local, None if sobol is None else sobol[0])


def calibrate(cfg: Config, config_file=None) -> CalibrationResult | TraceFitResult:
    """Fit ``cfg.calibration``: the weapon's parameters to target metrics (CalibrationResult), or,
    with ``calibration.traces``, the robot's and the ground's to measured traces (TraceFitResult;
    ``config_file`` locates the trace files, relative to it)."""
    if cfg.calibration is not None and cfg.calibration.traces:
        if config_file is None:
            raise ValueError("calibrate: a trace fit needs config_file, the path the trace files are relative to")
        check_trace_calibration(cfg, config_file)
        return fit_traces(cfg, config_file, echo=False)
    check_calibration(cfg, "config")
    return _calibrate(cfg, echo=False)
