"""An independent collision engine for checking the ground-truth labels.

It shares nothing with ``lapp_sim.world`` but the geometry description: link poses come
from the numpy modified-DH forward kinematics (not from pybullet or the URDF), and the
collision tests run in FCL (not Bullet). Agreement between the two is what gives us
confidence that the labels are right.
"""

from __future__ import annotations

import fcl
import numpy as np

from lapp_data.scene import SceneSpec
from lapp_sim.geometry import Primitive, pose_matrix
from lapp_sim.kinematics import dh_transforms
from lapp_sim.world import object_geometry
from lapp_sim.xarm7 import LINK_NAMES, link_collision_parts


def _fcl_geometry(part: Primitive):
    if part.kind == "box":
        return fcl.Box(*(2.0 * np.asarray(part.half_extents)))
    if part.kind == "cylinder":
        return fcl.Cylinder(part.radius, part.length)
    if part.kind == "capsule":
        return fcl.Capsule(part.radius, part.length)
    if part.kind == "sphere":
        return fcl.Sphere(part.radius)
    import trimesh

    hull = trimesh.convex.convex_hull(part.vertices)
    faces = np.hstack([np.full((len(hull.faces), 1), 3), hull.faces]).ravel()
    return fcl.Convex(np.asarray(hull.vertices, dtype=np.float64), len(hull.faces), faces)


def _objects(parts, world_from_body: np.ndarray) -> list[fcl.CollisionObject]:
    out = []
    for part in parts:
        t = world_from_body @ pose_matrix(part.position, part.orientation)
        out.append(fcl.CollisionObject(_fcl_geometry(part), fcl.Transform(t[:3, :3], t[:3, 3])))
    return out


class FclScene:
    """The scene's objects and table in FCL, and the arm posed by the DH kinematics."""

    def __init__(self, spec: SceneSpec):
        self.spec = spec
        self.objects = [_objects(object_geometry(o).parts, o.pose.matrix()) for o in spec.objects]
        table = spec.table
        top = table.pose.matrix()
        centre = top @ pose_matrix((0.0, 0.0, -table.size[2] / 2.0), (0, 0, 0, 1))
        self.table = fcl.CollisionObject(fcl.Box(*table.size), fcl.Transform(centre[:3, :3], centre[:3, 3]))
        self.base = spec.robot.base_pose.matrix()
        self._link_parts = {name: link_collision_parts(name) for name in LINK_NAMES}

    def arm(self, q: np.ndarray) -> dict[str, list[fcl.CollisionObject]]:
        frames = dh_transforms(q)[0]
        poses = {"link_base": self.base}
        for i in range(7):
            poses[f"link{i + 1}"] = self.base @ frames[i]
        poses["tool"] = poses["link7"]
        return {name: _objects(self._link_parts[name], poses[name]) for name in LINK_NAMES}

    @staticmethod
    def _collide(a: list, b: list) -> bool:
        request = fcl.CollisionRequest()
        return any(fcl.collide(x, y, request, fcl.CollisionResult()) for x in a for y in b)

    @staticmethod
    def _distance(a: list, b: list) -> float:
        request = fcl.DistanceRequest()
        return min(fcl.distance(x, y, request, fcl.DistanceResult()) for x in a for y in b)

    def labels(self, q: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
        """(per-object collision flags, table collision, per-object distance) for one config."""
        arm = self.arm(q)
        arm_parts = [o for parts in arm.values() for o in parts]
        moving = [o for name, parts in arm.items() if name != "link_base" for o in parts]
        flags = np.array([self._collide(arm_parts, obj) for obj in self.objects], dtype=bool)
        dist = np.array([self._distance(arm_parts, obj) for obj in self.objects])
        return flags, self._collide(moving, [self.table]), dist
