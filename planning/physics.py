"""Executing a path in pybullet with dynamics: the push task's success check.

A fresh ``World`` of the scene gets gravity; the arm starts at the path's first configuration and
follows the path under position control (``setJointMotorControlArray(POSITION_CONTROL)``), the
targets interpolated along the path at ``joint_speed`` and stepped at ``hz``. Before the motion
the objects settle with the arm holding still; after it the arm holds the goal while they come
to rest. The outcome: how far the target moved along the push direction, and which other
objects (and whether the table) the arm touched at any step (``getContactPoints``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from lapp_data.bounds import MAX_PHYSICS_STEPS
from lapp_data.specs import SpecError
from lapp_sim.world import World
from lapp_sim.xarm7 import N_JOINTS
from planning.path import densify


@dataclass(frozen=True)
class PhysicsConfig:
    hz: float = 240.0
    joint_speed: float = 0.5
    """Largest joint velocity (rad/s) along the path."""
    settle_time: float = 0.3
    hold_time: float = 0.5
    max_force: float = 300.0
    """Joint motor force limit (N m): the arm must not yield to the pushed object."""
    position_gain: float = 0.3
    gravity: float = -9.81
    contact_distance: float = 0.0
    """Contact points with distance <= this (m) count as touching."""

    def __post_init__(self) -> None:
        for name in ("settle_time", "hold_time"):  # steps stepped one by one: refused before a world is built
            steps = getattr(self, name) * self.hz
            MAX_PHYSICS_STEPS.check(int(steps) if math.isfinite(steps) else steps, name, SpecError)


@dataclass
class PushOutcome:
    displacement: float
    """Target movement (m) along the push direction, from before the motion to after the hold."""
    other_contacts: list[int] = field(default_factory=list)
    """Indices of other objects the arm touched."""
    table_contact: bool = False
    target_contact: bool = False
    tracking_error: float = 0.0
    """Largest joint deviation (rad) from the commanded target during the motion."""
    steps: int = 0


def execute_path(spec, path: np.ndarray, target: int, direction, config: PhysicsConfig | None = None) -> PushOutcome:
    """Run ``path`` (K x 7) in physics and measure the push of object ``target`` along ``direction``."""
    cfg = config or PhysicsConfig()
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    u = np.asarray(direction, dtype=np.float64)
    with World(spec) as world:
        c = world.client
        pb.setGravity(0.0, 0.0, cfg.gravity, physicsClientId=c)
        pb.setTimeStep(1.0 / cfg.hz, physicsClientId=c)
        robot, joints = world.robot, world.joint_indices
        world.set_joints(path[0])
        forces = [cfg.max_force] * N_JOINTS
        gains = [cfg.position_gain] * N_JOINTS

        def command(q: np.ndarray) -> None:
            pb.setJointMotorControlArray(robot, joints, pb.POSITION_CONTROL, targetPositions=[float(v) for v in q],
                                         forces=forces, positionGains=gains, physicsClientId=c)

        def step() -> None:
            pb.stepSimulation(physicsClientId=c)
            for k, body in enumerate(world.objects):
                if any(pt[8] <= cfg.contact_distance for pt in pb.getContactPoints(robot, body, physicsClientId=c)):
                    touched.add(k)
            if any(pt[8] <= cfg.contact_distance for pt in pb.getContactPoints(robot, world.table, physicsClientId=c)):
                table[0] = True

        touched: set[int] = set()
        table = [False]
        command(path[0])
        for _ in range(int(cfg.settle_time * cfg.hz)):
            step()
        touched.clear()
        table[0] = False
        before = np.asarray(pb.getBasePositionAndOrientation(world.objects[target], physicsClientId=c)[0])
        dense = densify(path, cfg.joint_speed / cfg.hz)
        err = 0.0
        for q in dense[1:]:
            command(q)
            step()
            actual = np.array([s[0] for s in pb.getJointStates(robot, joints, physicsClientId=c)])
            err = max(err, float(np.abs(actual - q).max()))
        for _ in range(int(cfg.hold_time * cfg.hz)):
            step()
        after = np.asarray(pb.getBasePositionAndOrientation(world.objects[target], physicsClientId=c)[0])
    return PushOutcome(displacement=float((after - before) @ u), other_contacts=sorted(k for k in touched if k != target),
                       table_contact=table[0], target_contact=target in touched, tracking_error=err,
                       steps=len(dense) - 1 + int(cfg.hold_time * cfg.hz))
