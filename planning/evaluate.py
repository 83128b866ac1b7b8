"""Success checks by the ground truth, never by the planner's own model.

- Reach: the path starts at the start and ends at the goal, stays within the joint limits, and
  on the densely interpolated path (``check_step`` rad) touches no forbidden object, not the
  table and not itself (``World.query`` / ``World.self_collision``, the dataset's label code).
- Push: executed in pybullet with dynamics (``planning.physics``), the target moves at least
  ``push_distance`` along the push direction and the arm touches no other object; the kinematic
  check of the dense path against the other objects is reported beside it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER
from planning.path import densify
from planning.physics import PhysicsConfig, execute_path


@dataclass(frozen=True)
class JudgeConfig:
    check_step: float = 0.01
    """Largest joint step (rad) between densely checked states."""
    endpoint_tolerance: float = 1e-4
    push_distance: float = 0.05
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)


@dataclass
class Verdict:
    success: bool
    reason: str
    """``ok`` or what failed first."""
    collision_free: bool
    reached: bool
    dense_states: int
    min_forbidden_distance: float
    forbidden_hits: list[int]
    table_collision: bool
    self_collision: bool
    within_limits: bool
    push: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def judge(problem, path: np.ndarray, world, config: JudgeConfig | None = None) -> Verdict:
    """The ground truth's verdict on ``path`` for ``problem``; ``world`` is a ``World`` of its scene."""
    cfg = config or JudgeConfig()
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    reached = bool(np.abs(path[0] - problem.start).max() <= cfg.endpoint_tolerance
                   and np.abs(path[-1] - problem.goal).max() <= cfg.endpoint_tolerance)
    dense = densify(path, cfg.check_step)
    labels = world.query(dense, self_collision=True)
    forbidden = np.ones(len(problem.scene.objects), dtype=bool)
    forbidden[list(problem.allowed)] = False
    hits = labels.object_collision[:, forbidden].any(axis=0)
    forbidden_idx = np.flatnonzero(forbidden)
    min_dist = float(labels.object_distance[:, forbidden].min(initial=np.inf))
    table = bool(labels.table_collision.any())
    selfc = bool(labels.self_collision.any())
    limits = bool(np.all((dense >= JOINT_LOWER - 1e-9) & (dense <= JOINT_UPPER + 1e-9)))
    collision_free = not hits.any() and not table and not selfc
    verdict = Verdict(success=False, reason="ok", collision_free=collision_free, reached=reached,
                      dense_states=len(dense), min_forbidden_distance=min_dist,
                      forbidden_hits=[int(i) for i in forbidden_idx[hits]], table_collision=table,
                      self_collision=selfc, within_limits=limits)
    if problem.task == "push_1lang":
        outcome = execute_path(problem.scene, path, problem.target, problem.push_direction, cfg.physics)
        verdict.push = dict(displacement=outcome.displacement, other_contacts=outcome.other_contacts,
                            table_contact=outcome.table_contact, target_contact=outcome.target_contact,
                            tracking_error=outcome.tracking_error)
        checks = [(reached, "did not reach the goal"), (limits, "outside the joint limits"),
                  (not outcome.other_contacts, f"touched other objects {outcome.other_contacts}"),
                  (outcome.displacement >= cfg.push_distance,
                   f"pushed {outcome.displacement * 100:.1f} cm < {cfg.push_distance * 100:.0f} cm")]
    else:
        checks = [(reached, "did not reach the goal"), (limits, "outside the joint limits"),
                  (not hits.any(), f"hit forbidden objects {verdict.forbidden_hits}"),
                  (not table, "hit the table"), (not selfc, "self-collision")]
    for ok, why in checks:
        if not ok:
            verdict.reason = why
            return verdict
    verdict.success = True
    return verdict
