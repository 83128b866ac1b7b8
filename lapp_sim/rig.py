"""The rig file: a real robot set-up described in the simulator's terms (``configs/rigs/*.yaml``).

A twin dataset is only a twin if its scenes are the real rig's: its table where the real one
stands, the camera where the hand-eye calibration put it, with the real camera's intrinsics,
and the objects that are really on the table. The rig file says that once, and everything that
renders or records that rig reads it (``sim_render --split twin --rig FILE`` now; the proxy-real
generator and the real-data ingest later), so a twin scene and a recording of the rig agree
by construction. Schema (``configs/rigs/xarm7_d435_table.yaml`` is the default)::

    robot: xarm7
    table:
      size: [1.2, 1.6, 0.04]      # x (away from the robot), y, thickness (m)
      centre: [0.45, 0.0]         # centre of the top surface in the robot base frame (m)
      height: -0.012              # z of the top surface in the robot base frame (m)
    camera:
      intrinsics: {width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 320.0, cy: 240.0}
      render_size: [320, 240]     # what is rendered: the calibrated size scaled
      pose:                       # camera-to-base: the optical frame's pose in the base frame
        translation: [x, y, z]
        rotation: [x, y, z, w]
    objects:                      # what is on the table: catalog categories and your own meshes
      - spam
      - mustard
      - name: blue widget box     # your own object (lapp_sim.user_objects)
        mesh: meshes/widget.obj   # OBJ / STL / PLY / GLB, relative to this file
        scale: 0.001              # metres per mesh unit (default 1.0)
        colour: blue              # a colour name (lapp_data.colours) or RGB [r, g, b] in 0..1
        synonyms: [widget]        # other words prompts may use (default none)
        up: z                     # the mesh's up axis, z (default) or y (GLB's)

Conventions: ``intrinsics`` are the calibrated colour stream's as librealsense or a ROS
``camera_info`` give them (OpenCV: pixel 0's centre at 0; ``lapp_data.depth_alignment``'s
``PinholeIntrinsics``). ``camera.pose`` is camera-to-base (``p_base = R p_camera + t``) of the
colour camera's *optical* frame (x right, y down, z forward: ROS's
``camera_color_optical_frame``, OpenCV's), quaternion in ROS order (x, y, z, w). A calibration of
``camera_link`` (x forward, z up) must be composed with the link-to-optical rotation first.

Every field is checked on loading; an error is one line naming the file and the field path::

    configs/rigs/x.yaml: camera.pose.rotation: not a unit quaternion (norm 1.7)

An ``objects`` entry is a catalog category's name (``lapp_sim.catalog``: ``real_twin`` or ``train``,
never ``held_out``) or a mapping, one of your own objects given as a mesh (``lapp_sim.user_objects``:
collision by the catalog's convex decomposition, the mesh itself rendered, its name and synonyms joining
the vocabulary of the rig's scenes). Reading the rig reads and checks every mesh (missing, empty, not a
mesh, a bounding box over 1 m or under 1 cm: ``objects[i].mesh``, with "looks like millimetres: set scale:
0.001" where that fits) and registers the objects with the catalog (``register_user_categories``) for the
process, so ``sim_render``, ``make_proxy_real`` and ``planning.plan`` given ``--rig`` know them, and
``ingest_real``, ``build_shards`` and ``validate`` do given ``--rig`` too.

This module is in ``lapp_sim`` rather than ``lapp_data`` because a rig names catalog
categories, which only the simulator's catalog can check; nothing in the data contract needs it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lapp_data.bounds import MAX_IMAGE_SIDE
from lapp_data.depth_alignment import PinholeIntrinsics, camera_spec
from lapp_data.point_map import DepthError
from lapp_data.scene import CameraSpec, Pose
from lapp_data.specs import SpecError, document_from_dict, read_yaml
from lapp_sim.catalog import Category, get_category, register_user_categories, vocabulary
from lapp_sim.user_objects import UserObject, UserObjectError, check_names, user_category

QUATERNION_TOLERANCE = 1e-3
"""A hand-copied quaternion ([0.7071, 0, 0, 0.7071]) is renormalised when within this of unit norm;
further off it is not a rotation (a typo, or a matrix's entries), and refused."""



class RigError(SpecError):
    """A rig file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class RigTable:
    """The table the robot and the objects stand on: a level, axis-aligned box."""

    size: tuple[float, float, float]
    """Full extents (m): x (away from the robot), y, thickness."""
    centre: tuple[float, float]
    """Centre of the top surface in the robot base frame (m)."""
    height: float
    """z of the top surface in the robot base frame (m): 0 when the base stands on the table,
    below 0 when it stands on a mounting plate."""

    def __post_init__(self) -> None:
        if not all(s > 0 for s in self.size):
            raise RigError(f"size: every extent must be positive (m), got {list(self.size)}")

    @property
    def top_centre(self) -> tuple[float, float, float]:
        return (self.centre[0], self.centre[1], self.height)

    def holds(self, x: float, y: float, radius: float) -> bool:
        """Whether a footprint of ``radius`` at ``(x, y)`` lies wholly on the top surface."""
        return (abs(x - self.centre[0]) + radius <= self.size[0] / 2
                and abs(y - self.centre[1]) + radius <= self.size[1] / 2)


@dataclass(frozen=True)
class RigCameraPose:
    """A hand-eye calibration's output: camera-to-base of the optical frame (module docstring)."""

    translation: tuple[float, float, float]
    """The optical centre in the robot base frame (m)."""
    rotation: tuple[float, float, float, float]
    """Quaternion (x, y, z, w) turning optical-frame vectors into base-frame ones; renormalised
    when within ``QUATERNION_TOLERANCE`` of unit norm."""

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(c * c for c in self.rotation))  # from_dict has refused non-finite values
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise RigError(f"rotation: not a unit quaternion (norm {norm:.4g}): expected (x, y, z, w) within "
                           f"{QUATERNION_TOLERANCE:g} of norm 1, got {list(self.rotation)}")
        object.__setattr__(self, "rotation", tuple(c / norm for c in self.rotation))

    def pose(self) -> Pose:
        return Pose(self.translation, self.rotation)


@dataclass(frozen=True)
class RigCamera:
    intrinsics: PinholeIntrinsics
    """The calibrated colour stream (OpenCV convention); distortion is not rendered."""
    render_size: tuple[int, int]
    """(width, height) rendered: the calibrated size scaled by one factor, so the field of view is
    the real camera's. The default rig's 320 x 240 halves the D435's 640 x 480: about 307 px per
    radian, the angular resolution of today's 224 x 224 sim camera (292), so twin frames give the
    RGB-D model's 1.5 cm cells as many depth readings as sim frames do, at about a quarter of the
    full size's render time."""
    pose: RigCameraPose

    def __post_init__(self) -> None:
        intr = self.intrinsics
        try:
            intr.check("intrinsics")
        except DepthError as exc:
            raise RigError(str(exc)) from None
        for name, side in (("intrinsics.width", intr.width), ("intrinsics.height", intr.height),
                           ("render_size[0]", self.render_size[0]), ("render_size[1]", self.render_size[1])):
            MAX_IMAGE_SIDE.check(side, name, RigError)  # before anything renders (a huge size crashed the renderer)
        # pixel centres at 0 .. width - 1, so the image spans -0.5 .. width - 0.5 (OpenCV)
        if not (-0.5 <= intr.cx <= intr.width - 0.5 and -0.5 <= intr.cy <= intr.height - 0.5):
            raise RigError(f"intrinsics: principal point ({intr.cx:g}, {intr.cy:g}) lies outside the "
                           f"{intr.width} x {intr.height} image")
        width, height = self.render_size
        if width <= 0 or height <= 0:
            raise RigError(f"render_size: must be positive pixels, got {width} x {height}")
        if width * intr.height != height * intr.width:
            raise RigError(f"render_size: {width} x {height} does not match the intrinsics' {intr.width} x "
                           f"{intr.height} (not one scale factor: x {width / intr.width:.4g}, "
                           f"y {height / intr.height:.4g})")

    def render_intrinsics(self) -> PinholeIntrinsics:
        """The calibrated intrinsics scaled to ``render_size`` (OpenCV: the image edge at -0.5 stays put)."""
        intr = self.intrinsics
        s = self.render_size[0] / intr.width
        return PinholeIntrinsics(width=self.render_size[0], height=self.render_size[1], fx=intr.fx * s,
                                 fy=intr.fy * s, cx=(intr.cx + 0.5) * s - 0.5, cy=(intr.cy + 0.5) * s - 0.5)

    def camera_spec(self, pose: Pose | None = None) -> CameraSpec:
        """The rendered camera at ``pose`` (the calibrated pose when None), in ``CameraSpec``'s convention."""
        return camera_spec(self.render_intrinsics(), self.pose.pose() if pose is None else pose)


@dataclass(frozen=True)
class RigConfig:
    """One real set-up (module docstring): table, calibrated camera, the objects present."""

    table: RigTable
    camera: RigCamera
    objects: tuple[str | UserObject, ...]
    """One entry per physical object (list one twice for two copies): a catalog category's name, or
    one of your own objects as a mesh (``UserObject``, module docstring); a twin scene draws a subset,
    each at most once. Never a held-out class (``mug``, ...), by catalog name or as a mesh's name: twin
    scenes train the twin model, and a held-out class must stay unseen by training."""
    robot: Literal["xarm7"] = "xarm7"

    def __post_init__(self) -> None:
        if not self.objects:
            raise RigError("objects: expected at least one catalog category or mesh entry")
        mine: dict[str, UserObject] = {}
        for index, entry in enumerate(self.objects):
            if isinstance(entry, UserObject):
                self._check_own_object(index, entry, mine)
                continue
            try:
                category = get_category(entry)
            except ValueError as exc:
                raise RigError(f"objects[{index}]: {exc}") from None
            if category.split == "held_out":
                raise RigError(f"objects[{index}]: {entry!r} is a held-out class (lapp_sim.catalog, split held_out): "
                               f"twin scenes are training data, and the class is kept out of training for the "
                               f"unseen-class test; use a training or real_twin category")
        self._check_camera_sees_table()

    @staticmethod
    def _check_own_object(index: int, entry: UserObject, mine: dict[str, UserObject]) -> None:
        """No catalog phrase, and one definition per name (a repeated entry is a second copy)."""
        try:
            check_names(entry)
        except UserObjectError as exc:
            raise RigError(f"objects[{index}].{exc}") from None
        if entry.name in mine and mine[entry.name] != entry:
            raise RigError(f"objects[{index}].name: {entry.name!r} is given twice with different fields; a second "
                           f"copy repeats the entry as it is, another object needs another name")
        for other in mine.values():
            shared = set(entry.synonyms) & {other.name, *other.synonyms} if other.name != entry.name else set()
            if shared or (entry.name in other.synonyms):
                raise RigError(f"objects[{index}]: {entry.name!r} shares the phrase {min(shared or {entry.name})!r} "
                               f"with {other.name!r}; a phrase names one object")
        mine[entry.name] = entry

    @property
    def object_names(self) -> tuple[str, ...]:
        """Each entry's category name (a catalog name, or your object's ``name``)."""
        return tuple(e.name if isinstance(e, UserObject) else e for e in self.objects)

    def categories(self) -> tuple[Category, ...]:
        """Each entry's ``Category``; your own objects' as ``parse_rig`` read their meshes (registered with
        the catalog here too, so that a process handed the rig, a pool worker's, builds their worlds)."""
        own: dict[str, Category] = getattr(self, "_own_categories", {})
        missing = [e.name for e in self.objects if isinstance(e, UserObject) and e.name not in own]
        if missing:
            raise RigError(f"objects: {missing[0]!r}'s mesh was not read: a rig with mesh entries is read with "
                           f"lapp_sim.rig.load_rig (which finds meshes beside the file)")
        register_user_categories(own.values())
        return tuple(own[name] if name in own else get_category(name) for name in self.object_names)

    def read_meshes(self, folder: Path, name: str) -> None:
        """Read and check every mesh entry's file (relative to ``folder``), and register the objects;
        errors are ``RigError`` starting with ``name`` (the rig file) and ``objects[i].mesh``."""
        own: dict[str, Category] = {}
        for index, entry in enumerate(self.objects):
            if isinstance(entry, UserObject) and entry.name not in own:
                try:
                    own[entry.name] = user_category(entry, Path(folder) / entry.mesh)
                except UserObjectError as exc:
                    raise RigError(f"{name}: objects[{index}].{exc}") from None
        object.__setattr__(self, "_own_categories", own)  # not a field: the record (to_dict) holds the entries
        register_user_categories(own.values())

    def _check_camera_sees_table(self) -> None:
        """The table's centre must be in view: catches a base-to-camera pose given as camera-to-base."""
        camera = self.camera.camera_spec()
        base_from_camera = camera.pose.matrix()
        x, y, z = np.linalg.inv(base_from_camera)[:3] @ np.array([*self.table.top_centre, 1.0])
        if z > 0:
            u, v = camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy
            if 0 <= u <= camera.width and 0 <= v <= camera.height:
                return
            where = f"at pixel ({u:.0f}, {v:.0f}), outside the {camera.width} x {camera.height} image"
        else:
            where = "behind the camera"
        raise RigError(f"camera.pose: the table's centre {list(self.table.top_centre)} is {where}; "
                       f"the pose must be camera-to-base of the optical frame (x right, y down, z forward), "
                       f"not base-to-camera")


@dataclass(frozen=True)
class CameraPerturbationConfig:
    """How far each rendered frame's camera departs from the rig's calibration, as a re-calibration
    or a bumped tripod would move it: a translation of the optical centre up to ``max_translation``
    in a uniform direction, and a rotation about it up to ``max_rotation_deg`` about a uniform axis."""

    max_translation: float = 0.004
    """m."""
    max_rotation_deg: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_translation", "max_rotation_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise SpecError(f"{name}: must be a finite number >= 0, got {value}")


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def perturb_pose(pose: Pose, rng: np.random.Generator, config: CameraPerturbationConfig) -> Pose:
    """``pose`` moved by a random rigid motion within ``config``'s bounds, expressed in the camera's
    own frame (so the bounds are the optical centre's displacement and the rotation's angle)."""
    from scipy.spatial.transform import Rotation  # heavy: imported when a pose is perturbed

    offset = _unit_vector(rng) * rng.uniform(0.0, config.max_translation)
    rotvec = _unit_vector(rng) * math.radians(rng.uniform(0.0, config.max_rotation_deg))
    delta = np.eye(4)
    delta[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    delta[:3, 3] = offset
    return Pose.from_matrix(pose.matrix() @ delta)


def parse_rig(data: Any, name: str, folder: Path | None = None) -> RigConfig:
    """``RigConfig`` from parsed YAML, its meshes read from ``folder`` (default: ``name``'s folder);
    errors start with ``name`` (the file)."""
    rig = document_from_dict(RigConfig, data, name, RigError)
    rig.read_meshes(Path(name).parent if folder is None else folder, name)
    return rig


def load_rig(path: Path) -> RigConfig:
    """Read and check a rig file, and its meshes beside it; raises ``RigError`` naming the file (as given)
    and the field. A rig's own objects are registered with the catalog for the process (module docstring)."""
    return parse_rig(read_yaml(path, "rig file", error=RigError), str(path))


def read_rigs(paths: Iterable[Path]) -> tuple[RigConfig, ...]:
    """Read the rig files a stage's ``--rig`` names, registering their own objects (their names, synonyms and
    geometry) with the catalog for the process: ``ingest_real``, ``build_shards`` and ``validate`` of a rig's
    scenes need its objects' words but no rig otherwise."""
    rigs: list[RigConfig] = []
    defined: dict[str, tuple[Path, UserObject]] = {}
    for path in map(Path, paths):
        rig = load_rig(path)
        for index, entry in enumerate(rig.objects):
            if not isinstance(entry, UserObject):
                continue
            first, earlier = defined.setdefault(entry.name, (path, entry))
            if earlier != entry:
                raise RigError(f"{path}: objects[{index}].name: {entry.name!r} is also defined, differently, by {first}; "
                               f"the rigs given together must agree on each object")
        try:
            vocabulary()
        except ValueError as exc:  # a synonym of one rig's object is another rig's object's word
            raise RigError(f"{path}: objects: {exc}; the rigs given together must not share a phrase") from None
        rigs.append(rig)
    return tuple(rigs)


__all__ = ["QUATERNION_TOLERANCE", "CameraPerturbationConfig", "RigCamera", "RigCameraPose", "RigConfig", "RigError",
           "RigTable", "UserObject", "load_rig", "parse_rig", "perturb_pose", "read_rigs"]
