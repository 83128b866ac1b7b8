"""What every planner returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PlanResult:
    path: np.ndarray
    """K x 7 waypoints from the start to the goal (piecewise-linear in joint space)."""
    status: str
    """Planner-specific: TrajOpt ``converged`` / ``penalty_limit`` / ``solver_error``; sampling
    ``exact`` / ``approximate`` / ``failed``."""
    solved: bool
    """The planner's own verdict (by its collision function), not the ground truth's."""
    plan_time: float
    """Wall-clock seconds spent planning (conditioning a learned model excluded)."""
    iterations: list[dict] = field(default_factory=list)
    """Per-iteration metrics (TrajOpt: one row per convex solve)."""
    info: dict = field(default_factory=dict)
