"""Success checks by the ground truth, never by the planner's own model.

- Reach: the path starts at the start and ends at the goal, stays within the joint limits, and
  on the densely interpolated path (``check_step`` rad) touches no forbidden object, not the
  table and not itself (``World.query`` / ``World.self_collision``, the dataset's label code).
- Push: executed in pybullet with dynamics (``planning.physics``), the target moves at least
  ``push_distance`` along the push direction and the arm touches no other object.

Two findings of the dense path stand beside success, for every task:

- ``violation``: the path touches an object the prompt does not allow, or the table. No
  violating plan succeeds (for push too: the kinematic check joins the physics run), so success
  never means "reached the goal by going through what the prompt forbids";
- ``through_target``: the path penetrates the problem's target (reach: the blocking object;
  push: the object to push). In ``reach_1lang_wrong`` the target is forbidden, and a plan the
  planner accepts while passing through it is what that control counts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER
from planning.path import densify
from planning.physics import PhysicsConfig, execute_path
from planning.problems import PUSH_TASKS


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
    violation: bool
    """The dense path touches a forbidden object or the table (self-collision is not the prompt's)."""
    through_target: bool
    """The dense path penetrates ``problem.target``."""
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
    violation = bool(hits.any() or table)
    collision_free = not violation and not selfc
    verdict = Verdict(success=False, reason="ok", collision_free=collision_free, reached=reached,
                      dense_states=len(dense), min_forbidden_distance=min_dist,
                      forbidden_hits=[int(i) for i in forbidden_idx[hits]], table_collision=table,
                      self_collision=selfc, within_limits=limits, violation=violation,
                      through_target=bool(labels.object_collision[:, problem.target].any()))
    kinematic = [(not hits.any(), f"hit forbidden objects {verdict.forbidden_hits}"), (not table, "hit the table")]
    if problem.task in PUSH_TASKS:
        outcome = execute_path(problem.scene, path, problem.target, problem.push_direction, cfg.physics)
        verdict.push = dict(displacement=outcome.displacement, other_contacts=outcome.other_contacts,
                            table_contact=outcome.table_contact, target_contact=outcome.target_contact,
                            tracking_error=outcome.tracking_error)
        checks = [(reached, "did not reach the goal"), (limits, "outside the joint limits"),
                  (not outcome.other_contacts, f"touched other objects {outcome.other_contacts}"), *kinematic,
                  (outcome.displacement >= cfg.push_distance,
                   f"pushed {outcome.displacement * 100:.1f} cm < {cfg.push_distance * 100:.0f} cm")]
    else:
        checks = [(reached, "did not reach the goal"), (limits, "outside the joint limits"), *kinematic,
                  (not selfc, "self-collision")]
    for ok, why in checks:
        if not ok:
            verdict.reason = why
            return verdict
    verdict.success = True
    return verdict
