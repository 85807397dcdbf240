"""designopt: firing-stability design of a weapon-carrying combat robot.

A model is data (a YAML config bound to typed parameter sets with units) plus pure
functions that build CasADi expressions; problems compose models; the CLI is thin. The library
API (designopt.api) is re-exported here:

    import designopt
    cfg = designopt.load_config("configs/paper_single_15deg.yaml")
    run = designopt.simulate(cfg)
"""
from designopt.api import (CalibrationResult, DesignResult, ParetoResult, SensitivityResult, Simulation, TraceFitResult,
                           calibrate, load_config, optimize, pareto, sensitivity, simulate)
from designopt.version import __version__

__all__ = ["__version__", "load_config", "simulate", "optimize", "pareto", "sensitivity", "calibrate", "Simulation",
           "DesignResult", "ParetoResult", "SensitivityResult", "CalibrationResult", "TraceFitResult"]
