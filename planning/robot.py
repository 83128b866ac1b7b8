"""The robot's own constraints for planning: joint limits and self-collision (numpy, batched).

Collision functions answer for the scene (objects and table); whether the arm hits itself is a
fact of the robot that LACO never learned, so both planners check it here with the capsule model
of ``lapp_sim.fast_collision`` (conservative against pybullet). The limits are the xArm7's
(``lapp_sim.xarm7``): ``lower``/``upper`` as built, ``plan_lower``/``plan_upper`` with the
continuous joints folded to +-pi, the space the planners search. Also: arm geometry for drawing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_sim.fast_collision import ArmCollisionModel, arm_segments
from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER, N_JOINTS, PLAN_LOWER, PLAN_UPPER, TOOL_LENGTH


def value_and_central_gradient(fn, q: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """``fn(q)`` (B) and its joint gradient (B x 7) by central differences, in one batched call of
    ``fn`` on the 1 + 2 x 7 configurations around each row."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    eye = np.eye(N_JOINTS) * step
    batch = np.concatenate([q[:, None, :], q[:, None, :] + eye, q[:, None, :] - eye], axis=1)
    d = fn(batch.reshape(-1, N_JOINTS)).reshape(len(q), 1 + 2 * N_JOINTS)
    return d[:, 0], (d[:, 1:1 + N_JOINTS] - d[:, 1 + N_JOINTS:]) / (2 * step)


JOINT_VELOCITY_LIMIT = np.full(N_JOINTS, np.pi)
"""rad/s per joint: UFACTORY's "Maximum Joint Speed 180 deg/s" for the xArm5/6/7 (xArm user manual,
section 8.1 "Technical Specifications", xArm-Developer/ufactory_doc_usermanual), the ``velocity="3.14"``
of every joint in UFACTORY's xArm7 URDF (``lapp_sim/assets/xarm7/xarm7.urdf``)."""
JOINT_ACCELERATION_LIMIT = np.full(N_JOINTS, 20.0)
"""rad/s^2 per joint: the largest joint acceleration UFACTORY's controller accepts, the xArm Python SDK's
``_max_joint_acc`` (``xarm/x3/base.py``: ``self._min_joint_acc, self._max_joint_acc = 0.01, 20.0  #
rad/s^2``, the range of ``set_joint_maxacc``; the SDK's default motion uses 500 deg/s^2 = 8.7 rad/s^2)."""


@dataclass(frozen=True)
class RobotConfig:
    self_margin: float = 0.01
    """Required clearance (m) between link pairs checked for self-collision."""
    fd_step: float = 1e-4
    """Central finite-difference step (rad) for the self-clearance gradient."""


class RobotModel:
    """Limits, self-clearance and forward kinematics of the arm of one scene."""

    def __init__(self, spec, config: RobotConfig | None = None):
        """``spec``: the scene (its robot's base pose); None puts the base at the origin."""
        self.config = config or RobotConfig()
        self.arm = (ArmCollisionModel.from_spec(spec, margin=self.config.self_margin) if spec is not None
                    else ArmCollisionModel(margin=self.config.self_margin))
        self.lower = JOINT_LOWER.copy()
        self.upper = JOINT_UPPER.copy()
        self.plan_lower = PLAN_LOWER.copy()
        self.plan_upper = PLAN_UPPER.copy()
        self.velocity_limit = JOINT_VELOCITY_LIMIT.copy()
        self.acceleration_limit = JOINT_ACCELERATION_LIMIT.copy()

    @classmethod
    def in_base_frame(cls, config: RobotConfig | None = None) -> RobotModel:
        """The arm with its base at the origin (everything in the robot base frame), for a frame
        that comes without a scene: self-clearance, limits and kinematics need no table or world."""
        return cls(None, config)

    def self_clearance(self, q: np.ndarray) -> np.ndarray:
        """Smallest signed clearance between checked link pairs, B (negative = overlap)."""
        return self.arm.self_distance(np.atleast_2d(q)).min(axis=1)

    def self_constraint(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``self_margin - clearance`` (B) and its gradient (B x 7) by central differences."""
        d, grad = value_and_central_gradient(self.self_clearance, q, self.config.fd_step)
        return self.config.self_margin - d, -grad

    def self_collides(self, q: np.ndarray) -> np.ndarray:
        return self.self_clearance(q) < self.config.self_margin

    def within_limits(self, q: np.ndarray, plan_bounds: bool = False) -> np.ndarray:
        q = np.atleast_2d(q)
        lo, hi = (self.plan_lower, self.plan_upper) if plan_bounds else (self.lower, self.upper)
        return np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=1)

    # -- geometry ----------------------------------------------------------------------------
    def tool_tip(self, q: np.ndarray) -> np.ndarray:
        """World position of the tool's tip (flange + TOOL_LENGTH along its z), B x 3."""
        f = self.arm.frames(np.atleast_2d(q))[:, N_JOINTS]
        return f[:, :3, 3] + TOOL_LENGTH * f[:, :3, 2]

    def tool_axis(self, q: np.ndarray) -> np.ndarray:
        """World direction of the tool (flange z axis), B x 3."""
        return self.arm.frames(np.atleast_2d(q))[:, N_JOINTS, :3, 2]

    def capsules(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arm's collision primitives for one configuration: endpoints P x 3 (p0, p1), radii P."""
        frames = self.arm.frames(np.atleast_2d(q))[0]
        segs = arm_segments()
        p0 = np.array([frames[s.frame] @ np.append(s.p0, 1.0) for s in segs])[:, :3]
        p1 = np.array([frames[s.frame] @ np.append(s.p1, 1.0) for s in segs])[:, :3]
        return p0, p1, np.array([s.radius for s in segs])
