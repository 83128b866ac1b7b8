"""The perceived table plane as a planner constraint beside LACO.

LACO's ``y_l`` counts the table as forbidden, but the RGB-D network knows the table only as the
height of the plane its front end measured (``lapp_model.rgbd.scene_points``: the densest height of
the frame's cells), against which it learns where each link point touches from the training
states that graze it. Those are few, and on the default dataset's test scenes most plans that
LACO called free but the ground truth did not were 1-4 mm table contacts. The plane's height is
a measurement, not a guess, and the arm's shape is known (``lapp_sim.fast_collision``'s capsule
model, conservative against pybullet's meshes), so the planner keeps the arm ``margin`` above
that plane by a constraint of its own, as it keeps the arm off itself (``planning.robot``).
Objects and language stay LACO's: the plane adds nothing about them.

``WithSupportPlane`` wraps a collision function: the same ``prob`` (LACO's ``y_l``), one more
constraint row ``margin - clearance(q)`` (gradient by central differences), and ``collides``
also true below the margin, so a sampling planner's validity checker obeys it too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_sim.fast_collision import ArmCollisionModel
from lapp_sim.kinematics import check_joints
from planning.collision import ConstraintValues
from planning.robot import value_and_central_gradient
from planning.types import check_field


@dataclass(frozen=True)
class SupportPlaneConfig:
    margin: float = 0.01
    """Clearance (m) kept between the arm's capsule model and the perceived plane."""
    fd_step: float = 1e-4
    """Central finite-difference step (rad) of the clearance gradient."""

    def __post_init__(self) -> None:
        check_field(self.margin >= 0, "margin", "must be >= 0 (m)", self.margin)
        check_field(self.fd_step > 0, "fd_step", "must be > 0 (rad)", self.fd_step)


def measured_table_height(laco) -> float | None:
    """The table plane's height in the robot base frame (m) that a ``LacoCollision``'s RGB-D model
    measured in its frame; None for a model that reads no depth."""
    ctx = getattr(laco.predictor, "ctx", None)
    height = getattr(ctx, "table_height", None)
    return None if height is None else float(height.reshape(-1)[0])


class WithSupportPlane:
    """``collision`` plus the arm's clearance above a plane at ``plane_z`` (world frame, m)."""

    def __init__(self, collision, base_pose: np.ndarray, plane_z: float, config: SupportPlaneConfig | None = None):
        if not np.isfinite(plane_z):
            raise ValueError(f"WithSupportPlane: plane height {plane_z} is not finite")
        self.inner = collision
        self.config = config or SupportPlaneConfig()
        self.plane_z = float(plane_z)
        self.arm = ArmCollisionModel(base_pose=base_pose, table_top_z=self.plane_z)
        self.name = collision.name
        self.n_constraints = collision.n_constraints + 1

    @classmethod
    def for_laco(cls, laco, base_pose: np.ndarray, config: SupportPlaneConfig | None = None) -> WithSupportPlane:
        """The plane an RGB-D LACO's front end measured in its frame (its context's table height,
        in the robot base frame), for a ``planning.collision.LacoCollision``."""
        height = measured_table_height(laco)
        if height is None:
            raise ValueError("WithSupportPlane.for_laco: the model measured no table plane (an RGB model reads "
                             "no depth); plan without the support plane")
        base_pose = np.asarray(base_pose, dtype=np.float64)
        if abs(base_pose[2, 2] - 1.0) > 1e-6:
            raise ValueError("WithSupportPlane.for_laco: the robot base must be level (its z axis up)")
        return cls(laco, base_pose, float(base_pose[2, 3] + height), config)

    @property
    def calls(self) -> int:
        return self.inner.calls

    def clearance(self, q) -> np.ndarray:
        """Height (m) of the arm's lowest point above the plane, B (negative = below it)."""
        return self.arm.table_clearance(check_joints(q))

    def prob(self, q) -> np.ndarray:
        return self.inner.prob(q)

    def prob_and_grad(self, q) -> tuple[np.ndarray, np.ndarray]:
        return self.inner.prob_and_grad(q)

    def collides(self, q) -> np.ndarray:
        return self.inner.collides(q) | (self.clearance(q) < self.config.margin)

    def constraints(self, q) -> ConstraintValues:
        q = check_joints(q)
        inner = self.inner.constraints(q)
        d, grad = value_and_central_gradient(self.arm.table_clearance, q, self.config.fd_step)
        value = np.concatenate([inner.value, (self.config.margin - d)[:, None]], axis=1)
        return ConstraintValues(value=value, grad=np.concatenate([inner.grad, -grad[:, None, :]], axis=1))

    def close(self) -> None:
        """Nothing to release: the wrapped function is its owner's to close."""
