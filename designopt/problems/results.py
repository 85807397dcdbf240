"""One IPOPT start of a design optimization (StartResult); the study's: designopt.problems.design_result."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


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
