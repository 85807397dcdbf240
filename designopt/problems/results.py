"""The results of a design optimization: one IPOPT start (StartResult) and the study's (DesignResult)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from designopt.config import Config
from designopt.schema import with_values


@dataclass
class StartResult:
    """One IPOPT run of the design NLP."""
    start: np.ndarray
    theta: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    feasible: bool
    error: Optional[str] = None
    history: list = field(default_factory=list)   # progress rows of its IPOPT iterations (not in to_dict)

    def to_dict(self) -> dict:
        return {"start": self.start.tolist(), "final": self.theta.tolist(), "objective": self.objective,
                "status": self.status, "success": self.success, "iterations": self.iterations,
                "wall_time_s": self.wall_time_s, "feasible": self.feasible, "error": self.error}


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

    def config(self, cfg: Config, theta=None) -> Config:
        theta = self.final if theta is None else theta
        return with_values(cfg, self.paths, theta)
