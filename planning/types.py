"""What every planner returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lapp_data.specs import SpecError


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


def check_field(ok: bool, name: str, rule: str, value) -> None:
    """Refuse a config field that breaks ``rule``: one ``SpecError`` naming the field and the value.

    Raised from a config's ``__post_init__``, so a value set in code, in a ``--config`` file or
    by a command-line flag is checked by the same rule; ``lapp_data.specs.from_dict`` prefixes
    the message with the field's full path (``RunConfig.ground_truth.d_safe: ...``). Written so a
    NaN fails every comparison: pass ``value >= 0``, not ``not value < 0``.
    """
    if not ok:
        raise SpecError(f"{name}: {rule}, got {value!r}")
