"""``SceneSpec``: the plain-data description of one scene, enough to rebuild it exactly.

Object order in ``SceneSpec.objects`` is the object index that every label, prompt and
shard column refers to. Geometry is not stored: ``(category, instance, scale)`` rebuilds
it deterministically from the catalog, so a spec stays small and human-readable.

Camera convention: ``CameraSpec.pose`` is the pose of the camera's optical frame in the
world, OpenCV style (x right, y down, z forward), and the intrinsics are pinhole
``fx, fy, cx, cy`` in pixels; this is what ``foxglove.CameraCalibration`` expects.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lapp_data.colours import COLOUR_NAMES
from lapp_data.specs import SpecError, from_dict, parse_json, to_dict
from lapp_data.splits import DatasetSplit, RenderSplit

SCENE_SCHEMA_VERSION = 1
SceneSource = Literal["sim", "twin", "real"]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Pose:
    position: Vec3
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    """Unit quaternion (x, y, z, w)."""

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(c * c for c in self.orientation))
        if abs(norm - 1.0) > 1e-6:
            raise SpecError(f"orientation: quaternion must have unit norm, got norm {norm:.6f}")

    def matrix(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation  # heavy: scipy.spatial; lapp_data.scene stays light

        t = np.eye(4)
        t[:3, :3] = Rotation.from_quat(self.orientation).as_matrix()
        t[:3, 3] = self.position
        return t

    @staticmethod
    def from_matrix(t: np.ndarray) -> "Pose":
        from scipy.spatial.transform import Rotation  # heavy: scipy.spatial; lapp_data.scene stays light

        q = Rotation.from_matrix(np.asarray(t)[:3, :3]).as_quat()
        q = q / np.linalg.norm(q)
        return Pose(tuple(float(v) for v in np.asarray(t)[:3, 3]), tuple(float(v) for v in q))


@dataclass(frozen=True)
class RobotSpec:
    name: str
    urdf_sha256: str
    """Hash of the URDF text the scene was made with: a changed robot is a different scene."""
    base_pose: Pose
    home: tuple[float, ...]
    """The configuration the robot is rendered in (radians, joint1..joint7)."""


@dataclass(frozen=True)
class TableSpec:
    size: Vec3
    """Full extents (m); the top surface is the plane z = pose.position.z."""
    pose: Pose
    """Centre of the table's top surface."""
    rgb: Vec3
    texture: Literal["plain", "checker", "stripes", "noise"] = "plain"
    texture_seed: int = 0


@dataclass(frozen=True)
class FloorSpec:
    rgb: Vec3
    texture: Literal["plain", "checker", "stripes", "noise"] = "plain"
    texture_seed: int = 0


@dataclass(frozen=True)
class ObjectSpec:
    category: str
    instance: int
    colour: str
    """Palette colour name (``lapp_data.colours``); prompts with a colour match this."""
    rgb: Vec3
    """The rendered colour (the palette colour, possibly perturbed by domain randomisation)."""
    pose: Pose | None
    """Object frame in the world; ``None`` for a real object whose pose was not measured
    (such a scene can be learned from but not simulated)."""
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.colour not in COLOUR_NAMES:
            raise SpecError(f"colour: unknown colour {self.colour!r}; expected one of {', '.join(COLOUR_NAMES)}")
        if not self.scale > 0:
            raise SpecError(f"scale: must be positive, got {self.scale}")
        if self.instance < 0:
            raise SpecError(f"instance: must be >= 0, got {self.instance}")


@dataclass(frozen=True)
class CameraSpec:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    pose: Pose
    """Optical frame in the world (OpenCV: x right, y down, z forward)."""
    near: float = 0.05
    far: float = 5.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise SpecError(f"width/height: must be positive, got {self.width}x{self.height}")
        if not 0 < self.near < self.far:
            raise SpecError(f"near/far: need 0 < near < far, got {self.near}, {self.far}")

    @staticmethod
    def look_at(eye: Vec3, target: Vec3, vertical_fov_deg: float, width: int, height: int,
                near: float = 0.05, far: float = 5.0, world_up: Vec3 = (0.0, 0.0, 1.0)) -> "CameraSpec":
        eye_v, target_v, up_v = (np.asarray(v, dtype=np.float64) for v in (eye, target, world_up))
        forward = target_v - eye_v
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up_v)
        if np.linalg.norm(right) < 1e-9:
            raise SpecError("camera: eye-to-target direction is parallel to the world up vector")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, down, forward, eye_v
        fy = 0.5 * height / math.tan(math.radians(vertical_fov_deg) / 2.0)
        return CameraSpec(width=width, height=height, fx=fy, fy=fy, cx=width / 2.0, cy=height / 2.0,
                          pose=Pose.from_matrix(t), near=near, far=far)

    @property
    def vertical_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.fy))

    def intrinsic_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class LightingSpec:
    direction: Vec3
    """Direction towards the light (pybullet's ``lightDirection``)."""
    colour: Vec3
    ambient: float
    diffuse: float
    specular: float
    shadow: bool = True


DEFAULT_LIGHTING = LightingSpec(direction=(0.4, 0.2, 0.9), colour=(1.0, 1.0, 1.0), ambient=0.55, diffuse=0.6,
                                specular=0.1, shadow=True)
DEFAULT_FLOOR = FloorSpec(rgb=(0.45, 0.45, 0.45))
JSON_KEYS = {"render_split": "split"}
"""``SceneSpec`` fields stored under another JSON key: the key of scene schema version 1."""


@dataclass(frozen=True)
class SceneSpec:
    source: SceneSource
    seed: int
    robot: RobotSpec
    table: TableSpec
    floor: FloorSpec | None
    """``None`` where unknown (real scenes): the world then uses a neutral grey floor."""
    objects: tuple[ObjectSpec, ...]
    camera: CameraSpec
    lighting: LightingSpec | None
    """``None`` where unknown (real scenes): the renderer then uses ``DEFAULT_LIGHTING``."""
    render_split: RenderSplit = "train"
    """What the scene was made for (``lapp_data.splits``): which catalog categories and
    instances it draws, and so which dataset split it lands in. Stored under the JSON key
    ``"split"`` (see ``to_dict``)."""
    schema_version: int = SCENE_SCHEMA_VERSION
    dataset_split: DatasetSplit | None = None
    """The dataset split its recorder chose (a real recording's label file ``split``: whoever holds
    out recordings for testing decides which); ``None``, as for every rendered scene: assigned by a
    hash of the scene id (``lapp_data.shards.assign_split``). Written only when set, so the scenes
    written before the field existed stay byte-identical."""

    def __post_init__(self) -> None:
        if self.schema_version != SCENE_SCHEMA_VERSION:
            raise SpecError(f"schema_version: this code reads version {SCENE_SCHEMA_VERSION}, "
                            f"got {self.schema_version}")

    @property
    def categories(self) -> tuple[str, ...]:
        return tuple(o.category for o in self.objects)

    def to_dict(self) -> dict:
        """The JSON form. ``render_split`` is written under its version-1 key ``"split"``,
        so episodes and shards stay byte-identical to those written before the rename."""
        return {JSON_KEYS.get(key, key): value for key, value in to_dict(self).items()
                if not (key == "dataset_split" and value is None)}

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, sort_keys=False)

    @staticmethod
    def from_dict(data: dict, source_name: str = "scene") -> "SceneSpec":
        """Reads the JSON form; the render split under ``"split"`` (as written) or ``"render_split"``."""
        if isinstance(data, dict):
            for field_name, key in JSON_KEYS.items():
                if key in data:
                    if field_name in data:
                        raise SpecError(f"{source_name}: both {key!r} and {field_name!r} given; they are one field")
                    data = {field_name if k == key else k: v for k, v in data.items()}
        return from_dict(SceneSpec, data, source_name)

    @staticmethod
    def from_json(text: str, source_name: str = "scene") -> "SceneSpec":
        """Reads the JSON text (``to_json``'s); invalid JSON, one nested too deep or holding an integer
        past Python's digit limit is a ``SpecError`` naming ``source_name`` (``parse_json``)."""
        return SceneSpec.from_dict(parse_json(text, source_name), source_name)


__all__ = [
    "DEFAULT_FLOOR",
    "DEFAULT_LIGHTING",
    "SCENE_SCHEMA_VERSION",
    "CameraSpec",
    "FloorSpec",
    "LightingSpec",
    "ObjectSpec",
    "Pose",
    "RobotSpec",
    "SceneSpec",
    "SpecError",
    "TableSpec",
]
