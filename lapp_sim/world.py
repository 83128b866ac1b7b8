"""A headless pybullet world built from a ``SceneSpec``, and its ground-truth queries.

These queries are the collision labels of the whole project: per object, whether a robot
configuration touches it and how far away it is; whether it touches the table; whether
the arm hits itself; and, for the ground-truth planner, the gradient of each distance
with respect to the joints from the link Jacobians.

Each ``World`` owns its own pybullet client (``DIRECT`` mode), so several can live in one
process and worker processes never share state.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from lapp_data.cache import cache_dir
from lapp_data.files import write_text_atomic
from lapp_data.scene import DEFAULT_FLOOR, ObjectSpec, SceneSpec
from lapp_data.specs import SpecError
from lapp_sim.catalog import get_category
from lapp_sim.geometry import ObjectGeometry, Primitive
from lapp_sim.kinematics import check_joints
from lapp_sim.urdf import URDF_PATH, urdf_sha256
from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER, LINK_NAMES, N_JOINTS, self_collision_pairs

log = logging.getLogger(__name__)

BASE_LINK = -1
"""pybullet's index for a body's base link (``link_base`` of the robot)."""


@dataclass(frozen=True)
class WorldConfig:
    distance_cap: float = 0.25
    """Signed distances are exact below this (m) and reported as this value above it:
    far-away pairs cost time and carry no information for labels or planning."""
    object_density: float = 400.0
    """kg/m^3 for object masses (toy-like plastic and cardboard); only dynamics use it."""
    object_friction: float = 0.6


@dataclass(frozen=True)
class ContactLabels:
    """Ground truth for a batch of B configurations against the N objects of a scene."""

    object_collision: np.ndarray  # B x N bool
    object_distance: np.ndarray  # B x N float32, signed (negative = penetration), capped
    table_collision: np.ndarray  # B bool
    table_distance: np.ndarray  # B float32
    self_collision: np.ndarray | None = None  # B bool, when asked for


@dataclass(frozen=True)
class DistanceGradients:
    """Signed distances (B x N, capped) and their gradients w.r.t. the joints (B x N x 7)."""

    distance: np.ndarray
    gradient: np.ndarray


def _convex_obj_path(part: Primitive) -> str:
    """pybullet builds compound shapes from files only, so convex parts go to a cached OBJ."""
    digest = hashlib.sha256(part.vertices.tobytes()).hexdigest()[:24]
    path = cache_dir("convex_v2") / f"{digest}.obj"
    if not path.exists():
        import trimesh  # heavy: trimesh (~1 s), only when a convex part's OBJ is not cached yet

        # pybullet's OBJ reader keeps only vertices that faces use, and the renderer needs
        # outward faces with normals, so write the hull itself (collision is the hull anyway).
        hull = trimesh.convex.convex_hull(part.vertices)
        lines = ["o hull"] + [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in hull.vertices]
        lines += [f"vn {x:.6g} {y:.6g} {z:.6g}" for x, y, z in hull.face_normals]
        lines += [f"f {a + 1}//{k + 1} {b + 1}//{k + 1} {c + 1}//{k + 1}" for k, (a, b, c) in enumerate(hull.faces)]
        write_text_atomic(path, "\n".join(lines) + "\n")
    return str(path)


_PB_SHAPE = {"box": pb.GEOM_BOX, "cylinder": pb.GEOM_CYLINDER, "sphere": pb.GEOM_SPHERE,
             "capsule": pb.GEOM_CAPSULE, "convex": pb.GEOM_MESH}


def _shape_arrays(geometry: ObjectGeometry) -> dict:
    arrays = {"shapeTypes": [], "radii": [], "halfExtents": [], "lengths": [], "fileNames": [],
              "meshScales": [], "framePositions": [], "frameOrientations": []}
    for part in geometry.parts:
        arrays["shapeTypes"].append(_PB_SHAPE[part.kind])
        arrays["radii"].append(part.radius or 0.0)
        arrays["halfExtents"].append(list(part.half_extents or (0.0, 0.0, 0.0)))
        arrays["lengths"].append(part.length or 0.0)
        arrays["fileNames"].append(_convex_obj_path(part) if part.kind == "convex" else "")
        arrays["meshScales"].append([1.0, 1.0, 1.0])
        arrays["framePositions"].append(list(part.position))
        arrays["frameOrientations"].append(list(part.orientation))
    return arrays


def object_geometry(obj: ObjectSpec) -> ObjectGeometry:
    """The exact geometry of a scene object, rebuilt from the catalog (a rig's own object's once its rig
    is read: ``lapp_sim.rig.load_rig``)."""
    return get_category(obj.category).build(obj.instance).scaled(obj.scale)


class World:
    """The robot, the table and the objects of one scene in a private pybullet client."""

    def __init__(self, spec: SceneSpec, config: WorldConfig | None = None):
        self.spec = spec
        self.config = config or WorldConfig()
        self._check_spec(spec)
        self.client = pb.connect(pb.DIRECT)
        try:
            self._build()
        except Exception:
            pb.disconnect(self.client)
            raise

    # -- construction ------------------------------------------------------------------
    @staticmethod
    def _check_spec(spec: SceneSpec) -> None:
        if spec.robot.name != "xarm7":
            raise SpecError(f"scene.robot.name: only 'xarm7' is modelled, got {spec.robot.name!r}")
        if len(spec.robot.home) != N_JOINTS:
            raise SpecError(f"scene.robot.home: expected {N_JOINTS} joint values, got {len(spec.robot.home)}")
        current = urdf_sha256()
        if spec.robot.urdf_sha256 != current:
            log.warning("scene seed %s was made with URDF %s, this build has %s: labels may differ",
                        spec.seed, spec.robot.urdf_sha256[:12], current[:12])

    def _build(self) -> None:
        c = self.client
        spec = self.spec
        base = spec.robot.base_pose
        self.robot = pb.loadURDF(str(URDF_PATH), basePosition=base.position, baseOrientation=base.orientation,
                                 useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS,
                                 physicsClientId=c)
        self.joint_indices = list(range(N_JOINTS))
        self.link_indices = [BASE_LINK] + list(range(pb.getNumJoints(self.robot, physicsClientId=c)))
        self.link_index_by_name = dict(zip(LINK_NAMES, self.link_indices))

        table = spec.table
        half = [s / 2.0 for s in table.size]
        top = table.pose.position
        table_centre = [top[0], top[1], top[2] - half[2]]
        self.table = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c),
            baseVisualShapeIndex=pb.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                                      rgbaColor=[*table.rgb, 1.0], physicsClientId=c),
            basePosition=table_centre, baseOrientation=table.pose.orientation, physicsClientId=c)
        floor = spec.floor or DEFAULT_FLOOR
        floor_z = top[2] - table.size[2] - 0.02
        self.floor = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[4, 4, 0.02], physicsClientId=c),
            baseVisualShapeIndex=pb.createVisualShape(pb.GEOM_BOX, halfExtents=[4, 4, 0.02],
                                                      rgbaColor=[*floor.rgb, 1.0], physicsClientId=c),
            basePosition=[0, 0, floor_z], physicsClientId=c)

        self.geometries: list[ObjectGeometry] = []
        self.objects: list[int] = []
        for index, obj in enumerate(spec.objects):
            if obj.pose is None:
                raise SpecError(f"scene.objects[{index}].pose: the object ({obj.category}) has no measured pose, "
                                "so this scene cannot be simulated")
            try:
                geometry = object_geometry(obj)
            except ValueError as exc:
                raise SpecError(f"scene.objects[{index}].category: {exc}") from exc
            self.geometries.append(geometry)
            self.objects.append(self._add_object(obj, geometry))
        self.set_joints(np.asarray(spec.robot.home))

    def _add_object(self, obj: ObjectSpec, geometry: ObjectGeometry) -> int:
        c = self.client
        a = _shape_arrays(geometry)
        collision = pb.createCollisionShapeArray(
            shapeTypes=a["shapeTypes"], radii=a["radii"], halfExtents=a["halfExtents"], lengths=a["lengths"],
            fileNames=a["fileNames"], meshScales=a["meshScales"], collisionFramePositions=a["framePositions"],
            collisionFrameOrientations=a["frameOrientations"], physicsClientId=c)
        drawn = get_category(obj.category).visual_mesh  # a rig's own object: its mesh, not its hulls
        if drawn is not None:
            visual = pb.createVisualShape(pb.GEOM_MESH, fileName=drawn, meshScale=[obj.scale] * 3, physicsClientId=c)
        else:
            visual = pb.createVisualShapeArray(
                shapeTypes=a["shapeTypes"], radii=a["radii"], halfExtents=a["halfExtents"], lengths=a["lengths"],
                fileNames=a["fileNames"], meshScales=a["meshScales"], visualFramePositions=a["framePositions"],
                visualFrameOrientations=a["frameOrientations"], physicsClientId=c)
        volume = sum(p.volume() for p in geometry.parts)  # overlaps make this a slight overestimate
        body = pb.createMultiBody(baseMass=max(volume * self.config.object_density, 0.01),
                                  baseCollisionShapeIndex=collision, baseVisualShapeIndex=visual,
                                  basePosition=obj.pose.position, baseOrientation=obj.pose.orientation,
                                  physicsClientId=c)
        pb.changeVisualShape(body, -1, rgbaColor=[*obj.rgb, 1.0], physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=self.config.object_friction, physicsClientId=c)
        return body

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state ---------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        pb.resetJointStatesMultiDof(self.robot, self.joint_indices, [[float(v)] for v in q],
                                    physicsClientId=self.client)

    @staticmethod
    def within_limits(q) -> np.ndarray:
        q = check_joints(q)
        return np.all((q >= JOINT_LOWER) & (q <= JOINT_UPPER), axis=1)

    # -- queries -------------------------------------------------------------------------
    def _min_distance(self, body: int, cap: float, exclude_base: bool = False) -> float:
        points = pb.getClosestPoints(self.robot, body, cap, physicsClientId=self.client)
        best = cap
        for point in points:
            if exclude_base and point[3] == BASE_LINK:
                continue
            if point[8] < best:
                best = point[8]
        return best

    def query(self, q, self_collision: bool = False) -> ContactLabels:
        """Ground-truth labels for configurations ``q`` (B x 7 or 7,), in radians."""
        q = check_joints(q)
        cap = self.config.distance_cap
        n_obj = len(self.objects)
        distance = np.empty((len(q), n_obj), dtype=np.float32)
        table_distance = np.empty(len(q), dtype=np.float32)
        selfc = np.zeros(len(q), dtype=bool) if self_collision else None
        for row, config in enumerate(q):
            self.set_joints(config)
            for col, body in enumerate(self.objects):
                distance[row, col] = self._min_distance(body, cap)
            # The base stands on the table by design; only the moving links can hit it.
            table_distance[row] = self._min_distance(self.table, cap, exclude_base=True)
            if selfc is not None:
                selfc[row] = self._in_self_collision()
        self.set_joints(np.asarray(self.spec.robot.home))
        return ContactLabels(object_collision=distance < 0.0, object_distance=distance,
                             table_collision=table_distance < 0.0, table_distance=table_distance,
                             self_collision=selfc)

    def _in_self_collision(self) -> bool:
        for a, b in self._self_pairs:
            for point in pb.getClosestPoints(self.robot, self.robot, 0.0, a, b, physicsClientId=self.client):
                if point[8] < 0.0:
                    return True
        return False

    @property
    def _self_pairs(self) -> list[tuple[int, int]]:
        return [(self.link_index_by_name[a], self.link_index_by_name[b]) for a, b in self_collision_pairs()]

    def self_collision(self, q) -> np.ndarray:
        """Whether each configuration makes the arm (tool included) hit itself."""
        q = check_joints(q)
        out = np.empty(len(q), dtype=bool)
        for row, config in enumerate(q):
            self.set_joints(config)
            out[row] = self._in_self_collision()
        self.set_joints(np.asarray(self.spec.robot.home))
        return out

    def distance_gradients(self, q, bodies: list[int] | None = None) -> DistanceGradients:
        """Signed distance from the arm to each body and its gradient w.r.t. the joints.

        For the closest pair (point ``p`` on robot link ``k``, normal ``n`` from the other
        body towards the robot), ``d dist / dq = n . J_k(p)``: moving ``p`` along ``n``
        grows the distance one for one. Beyond the cap the gradient is zero.
        """
        q = check_joints(q)
        bodies = self.objects if bodies is None else bodies
        cap = self.config.distance_cap
        dist = np.full((len(q), len(bodies)), cap, dtype=np.float64)
        grad = np.zeros((len(q), len(bodies), N_JOINTS), dtype=np.float64)
        for row, config in enumerate(q):
            self.set_joints(config)
            joints = [float(v) for v in config]
            frames: dict[int, tuple] = {}
            for col, body in enumerate(bodies):
                points = pb.getClosestPoints(self.robot, body, cap, physicsClientId=self.client)
                points = [pt for pt in points if pt[3] != BASE_LINK]
                if not points:
                    continue
                best = min(points, key=lambda pt: pt[8])
                dist[row, col] = best[8]
                grad[row, col] = self.contact_gradient(best, joints, frames)
        self.set_joints(np.asarray(self.spec.robot.home))
        return DistanceGradients(distance=dist, gradient=grad)

    def contact_gradient(self, point: tuple, joints: list[float], frames: dict[int, tuple]) -> np.ndarray:
        """``d dist / dq`` of one ``getClosestPoints`` result whose body A is the robot.

        ``n . J_k(p)`` with ``p`` on robot link ``k`` and ``n`` the normal from the other body
        towards the robot. The robot must be set to ``joints``; ``frames`` caches each link's
        inverse centre-of-mass pose for this configuration (pass a fresh dict per config).
        """
        link = point[3]
        if link not in frames:
            state = pb.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
            frames[link] = pb.invertTransform(state[0], state[1])
        inv_pos, inv_orn = frames[link]
        local, _ = pb.multiplyTransforms(inv_pos, inv_orn, point[5], [0, 0, 0, 1])
        zeros = [0.0] * N_JOINTS
        jac, _ = pb.calculateJacobian(self.robot, link, list(local), joints, zeros, zeros, physicsClientId=self.client)
        return np.asarray(point[7]) @ np.asarray(jac)
