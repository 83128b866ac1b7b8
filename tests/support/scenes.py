"""Small hand-made scenes and random arm configurations."""

from __future__ import annotations

import numpy as np


def make_scene(objects=(), seed: int = 0):
    """A scene with the default table, camera and light and the given ``ObjectSpec`` s."""
    from lapp_data.scene import CameraSpec, FloorSpec, LightingSpec, Pose, RobotSpec, SceneSpec, TableSpec
    from lapp_sim.urdf import urdf_sha256
    from lapp_sim.xarm7 import HOME

    return SceneSpec(
        source="sim", seed=seed,
        robot=RobotSpec(name="xarm7", urdf_sha256=urdf_sha256(), base_pose=Pose((0.0, 0.0, 0.0)),
                        home=tuple(float(v) for v in HOME)),
        table=TableSpec(size=(1.4, 1.6, 0.05), pose=Pose((0.35, 0.0, 0.0)), rgb=(0.6, 0.5, 0.4)),
        floor=FloorSpec(rgb=(0.3, 0.3, 0.3)),
        objects=tuple(objects),
        camera=CameraSpec.look_at((1.5, 0.0, 1.5), (0.22, 0.0, 0.0), 42.0, 224, 224),
        lighting=LightingSpec(direction=(0.3, 0.2, 1.0), colour=(1.0, 1.0, 1.0), ambient=0.5, diffuse=0.6,
                              specular=0.1),
    )


def random_configs(n: int, seed: int = 0) -> np.ndarray:
    """Uniform configurations within the joint limits (continuous joints folded to +-pi)."""
    from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER

    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(JOINT_LOWER, -np.pi), np.minimum(JOINT_UPPER, np.pi), size=(n, 7))
