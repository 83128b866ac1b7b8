"""A non-learned collision checker over one depth frame: the oracle row of Table 1.

The learned RGB-D LACO has two jobs: seeing where the surfaces are (geometry) and knowing
which of them the prompt names (grounding). This checker does the first with no learning
and is handed the second: the simulator's segmentation says which object each pixel shows,
and the sample's allowed set says which objects the prompt allows. A state collides under
a prompt iff one of the arm's primitives comes within 0 of a depth point of an object the
prompt does not allow, or the arm reaches below the table. What it scores is what one depth
image is worth; the gap between it and the learned model is what grounding (and learning
the geometry) costs.

- **The arm** is the simulator's collision model (``lapp_sim.xarm7.link_collision_parts``
  as ``lapp_sim.fast_collision.arm_segments`` lists them) written down as numbers: each
  primitive a segment in one DH frame swept by a sphere (a capsule; a sphere is a segment of
  length 0) or a flat-ended cylinder (the base housing and the tool), tested exactly against
  points. The DH link axes (``lapp_model.rgbd.scene_points._arm_axes``) cannot stand in for them:
  links 4 and 6 are L-shaped (an offset ``a`` along x, then ``d`` along the next joint axis),
  and the straight axis between their frame origins passes up to 7.5 cm from the bend. A
  test checks these numbers against ``lapp_sim`` (which ``lapp_model`` never imports).
- **The scene** is every pixel of the full-resolution depth that the mask gives to an object
  (values 1..65534; 0 is the table and floor, 65535 the arm's own pixels, both ignored),
  back-projected by ``lapp_data.point_map`` after the front end's depth median
  (``ScenePointsConfig.median_size``: stereo noise puts single pixels centimetres in front of
  a surface, where a passing link would touch them). A camera sees only the near side of an
  object, so each point is optionally extruded ``extrusion`` metres along its camera ray
  (``extrusion_steps`` more points behind it): a link passing behind a thin visible shell is
  then still inside the object. On 20 scenes of the default data (D435-like noise), the
  per-object contact flags agree with the simulator's on 98.3 % of (state, object) pairs from
  the raw depth, 98.8 % through the 5 x 5 median with 5 cm of extrusion (the defaults).
- **The table** is the half-space below ``ScenePoints.table_height`` (the front end's
  estimate of the supporting plane), tested against the moving arm's lowest point as
  ``lapp_sim.fast_collision`` does; the base stands on the table by design.

Batched numpy. Per frame and object, the bounding sphere of its points first rules out the
(state, primitive) pairs that cannot reach it; the others get exact distances to every point
from matrix products. The default data's test splits (165 frames, 383,200 samples) take about
35 s on 2 cores (``benchmarks/point_checker.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.dh import modified_dh_frames
from lapp_data.point_map import point_map
from lapp_model.core.frame import RgbdFrame
from lapp_model.core.kinematics import KinematicChain
from lapp_model.rgbd.network import XARM7_CHAIN
from lapp_model.rgbd.scene_points import ScenePointsConfig, denoised_depth, scene_points

__all__ = [
    "XARM7_PRIMITIVES",
    "ArmPrimitive",
    "FrameCheck",
    "PointChecker",
    "PointCheckerConfig",
    "PointCheckerError",
    "forbidden_contact",
]

ROBOT_MASK_VALUE = 65535
"""The segmentation value of the arm's own pixels (``lapp_data.episode.SEGMENTATION_ROBOT``)."""


class PointCheckerError(UserInputError, ValueError):
    """A frame the checker cannot use (no mask, a mask of the wrong size); the message names it."""


@dataclass(frozen=True)
class ArmPrimitive:
    """One collision primitive of the arm, fixed in DH frame ``frame`` (0 = the base)."""

    frame: int
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    """The axis' ends in that frame (m); equal for a sphere."""
    radius: float
    cylinder: bool = False
    """A flat-ended cylinder from ``p0`` to ``p1``; otherwise a capsule (the segment swept by a sphere)."""


XARM7_PRIMITIVES: tuple[ArmPrimitive, ...] = (
    ArmPrimitive(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.155), 0.065, cylinder=True),  # base housing
    ArmPrimitive(1, (0.0, 0.0, -0.112), (0.0, 0.0, 0.0), 0.060),  # column up to the shoulder
    ArmPrimitive(2, (0.0, 0.0, 0.0), (0.0, -0.293, 0.0), 0.060),  # upper arm
    ArmPrimitive(3, (0.0, 0.0, 0.0), (0.0525, 0.0, 0.0), 0.055),  # elbow offset
    ArmPrimitive(4, (0.0, 0.0, 0.0), (0.0775, 0.0, 0.0), 0.055),  # forearm: the offset ...
    ArmPrimitive(4, (0.0775, 0.0, 0.0), (0.0775, -0.3425, 0.0), 0.055),  # ... then along it
    ArmPrimitive(5, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.050),  # wrist housing
    ArmPrimitive(6, (0.0, 0.0, 0.0), (0.076, 0.0, 0.0), 0.050),  # wrist offset ...
    ArmPrimitive(6, (0.076, 0.0, 0.0), (0.076, 0.097, 0.0), 0.050),  # ... to the flange
    ArmPrimitive(7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.045),  # flange housing
    ArmPrimitive(7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.12), 0.040, cylinder=True),  # tool
)
"""The xArm7's collision model (``lapp_sim.xarm7``), primitive for primitive as
``lapp_sim.fast_collision.arm_segments`` lists them (joint housings inside a capsule left out)."""


@dataclass(frozen=True)
class PointCheckerConfig:
    chain: KinematicChain = XARM7_CHAIN
    """The DH table that places the primitives' frames (its tool and subdivisions are not used)."""
    primitives: tuple[ArmPrimitive, ...] = XARM7_PRIMITIVES
    extrusion: float = 0.05
    """How far (m) behind each seen surface point the object is taken to extend along the camera ray."""
    extrusion_steps: int = 5
    """Extra points per pixel along that ray (0: the surface points only)."""
    points: ScenePointsConfig = field(default_factory=ScenePointsConfig)
    """The front end whose ``table_height`` the table test uses, and whose depth median
    (``median_size``) the checker's points are taken through."""
    state_chunk: int = 64
    """States per batch (bounds the memory of the state x primitive x point distances)."""

    def __post_init__(self) -> None:
        if not self.primitives:
            raise ValueError("PointCheckerConfig.primitives: the arm needs at least one primitive")
        for k, primitive in enumerate(self.primitives):
            if not 0 <= primitive.frame <= self.chain.n_joints:
                raise ValueError(f"PointCheckerConfig.primitives[{k}].frame: {primitive.frame} is not a frame of "
                                 f"the {self.chain.n_joints}-joint chain (0..{self.chain.n_joints})")
            if not primitive.radius > 0:
                raise ValueError(f"PointCheckerConfig.primitives[{k}].radius must be > 0; got {primitive.radius}")
        if self.extrusion < 0 or int(self.extrusion_steps) < 0:
            raise ValueError(f"PointCheckerConfig: extrusion ({self.extrusion}) and extrusion_steps "
                             f"({self.extrusion_steps}) must be >= 0")
        if int(self.state_chunk) < 1:
            raise ValueError(f"PointCheckerConfig.state_chunk must be >= 1; got {self.state_chunk}")


def dh_frames(chain: KinematicChain, q: np.ndarray) -> np.ndarray:
    """Base-from-frame transforms ``B x (n_joints + 1) x 4 x 4`` (frame 0 is the base).

    The same modified-DH product as :class:`lapp_model.core.kinematics.LinkPoints`, which
    gives the origins only; a primitive off a link's axis needs the frame's rotation too
    (:func:`lapp_data.dh.modified_dh_frames`, which the simulator's kinematics use as well).
    """
    return modified_dh_frames(chain.d, chain.a, chain.alpha, q)


@dataclass
class FrameCheck:
    """One frame's object points, ready to check any batch of states against."""

    checker: PointChecker
    points: np.ndarray
    """N x 3 float64 base-frame points, sorted by object."""
    object_starts: np.ndarray
    """Where each object's points begin in ``points`` (one entry per object in ``objects``)."""
    objects: np.ndarray
    """The (0-based) index of each object that has points, ascending."""
    table_height: float

    @property
    def n_objects(self) -> int:
        """Columns of ``clearances``: up to the highest object index seen."""
        return int(self.objects[-1]) + 1 if len(self.objects) else 0

    def clearances(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(B x n_objects, B)``: each object's signed clearance from the arm and the moving arm's
        height above the table (negative = in contact).

        An object's clearance is exact wherever the arm comes near it (within its points'
        bounding sphere); farther away it is a positive lower bound (the distance to that
        sphere), which decides the same. Objects without points are ``inf`` apart.
        """
        checker = self.checker
        q = _joints(q, checker.config.chain.n_joints)
        objects = np.full((len(q), self.n_objects), np.inf)
        table = np.empty(len(q))
        chunk = checker.config.state_chunk
        bounds = np.append(self.object_starts, len(self.points))
        for start in range(0, len(q), chunk):
            ends = checker.primitive_ends(q[start:start + chunk])  # b x M x 2 x 3
            table[start:start + chunk] = checker.table_clearance(ends) - self.table_height
            for k, lo, hi in zip(self.objects, bounds[:-1], bounds[1:]):
                points = self.points[lo:hi]
                centre = 0.5 * (points.min(0) + points.max(0))
                spread = float(np.sqrt(((points - centre) ** 2).sum(1).max()))
                nearest = _segment_distance(ends, centre) - checker.radius - spread  # b x M, a lower bound
                near = np.nonzero(nearest <= 0.0)
                if len(near[0]):
                    m = near[1]
                    nearest[near] = _primitive_clearance(ends[near], checker.radius[m], checker.cylinder[m],
                                                         points).min(axis=1)
                objects[start:start + chunk, k] = nearest.min(axis=1)
        return objects, table

    def collides(self, q: np.ndarray, allowed: np.ndarray | int) -> np.ndarray:
        """B bool: the state touches an object not allowed, or the table. ``allowed``: object
        ``k`` allowed = bit ``k`` (one int for every state, or one per state)."""
        return forbidden_contact(*self.clearances(q), allowed)


def forbidden_contact(objects: np.ndarray, table: np.ndarray, allowed: np.ndarray | int) -> np.ndarray:
    """From ``FrameCheck.clearances``: a contact with an object not in ``allowed`` (bit ``k`` =
    object ``k``), or with the table, which no prompt allows (``lapp_data.language``)."""
    bits = np.broadcast_to(np.asarray(allowed, dtype=np.int64), (len(table),))
    allowed_mask = ((bits[:, None] >> np.arange(objects.shape[1])) & 1).astype(bool)
    return (table < 0) | ((objects < 0) & ~allowed_mask).any(axis=1)


class PointChecker:
    """The arm (``PointCheckerConfig.primitives``) against one frame's object points."""

    def __init__(self, config: PointCheckerConfig = PointCheckerConfig()) -> None:
        self.config = config
        prims = config.primitives
        self._frame = np.array([p.frame for p in prims])
        self._local = np.stack([[(*p.p0, 1.0), (*p.p1, 1.0)] for p in prims])  # M x 2 x 4
        self.radius = np.array([p.radius for p in prims])
        self.cylinder = np.array([p.cylinder for p in prims])
        self._moving = self._frame > 0

    def frame_check(self, frame: RgbdFrame, segmentation: np.ndarray) -> FrameCheck:
        """The frame's object points (the mask picks them) and its table height."""
        segmentation = np.asarray(segmentation)
        if frame.depth_mm is None or frame.camera is None:
            raise PointCheckerError("the point-cloud checker needs the frame's depth and camera pose; this frame "
                                    "has " + ("no depth" if frame.depth_mm is None else "no camera pose"))
        if segmentation.shape != np.shape(frame.depth_mm):
            raise PointCheckerError(f"segmentation is {segmentation.shape}, the depth {np.shape(frame.depth_mm)}: "
                                    "the mask must be aligned to the depth (same size)")
        table_height = scene_points(frame.colour, frame.depth_mm, frame.camera, frame.capture_joints,
                                    self.config.chain, self.config.points).table_height
        xyz, valid = point_map(denoised_depth(np.asarray(frame.depth_mm), self.config.points.median_size),
                               frame.camera)
        label = segmentation.astype(np.int64)
        keep = valid & (label >= 1) & (label != ROBOT_MASK_VALUE)
        points, label = xyz[keep], label[keep] - 1
        if self.config.extrusion_steps and self.config.extrusion > 0 and len(points):
            ray = points - np.asarray(frame.camera.pose.position, dtype=np.float64)
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            steps = np.linspace(0.0, self.config.extrusion, int(self.config.extrusion_steps) + 1)
            points = (points[None] + steps[:, None, None] * ray[None]).reshape(-1, 3)
            label = np.tile(label, len(steps))
        order = np.argsort(label, kind="stable")
        objects, starts = np.unique(label[order], return_index=True)
        return FrameCheck(self, points[order], starts, objects, float(table_height))

    def primitive_ends(self, q: np.ndarray) -> np.ndarray:
        """Base-frame ends of every primitive's axis, ``B x M x 2 x 3``."""
        frames = dh_frames(self.config.chain, q)[:, self._frame]  # B x M x 4 x 4
        return np.einsum("bmij,mkj->bmki", frames[..., :3, :], self._local)

    def table_clearance(self, ends: np.ndarray) -> np.ndarray:
        """Height of the moving arm's lowest point (B), as ``lapp_sim.fast_collision`` computes it."""
        z0, z1 = ends[:, self._moving, 0, 2], ends[:, self._moving, 1, 2]
        radius, cylinder = self.radius[self._moving], self.cylinder[self._moving]
        capsule = np.minimum(z0, z1) - radius
        length = np.linalg.norm(ends[:, self._moving, 1] - ends[:, self._moving, 0], axis=-1)
        cos = np.abs(z1 - z0) / np.maximum(length, 1e-12)  # the axis' tilt from the vertical
        flat = np.minimum(z0, z1) - radius * np.sqrt(np.clip(1.0 - cos * cos, 0.0, 1.0))
        return np.where(cylinder, flat, capsule).min(axis=1)


def _segment_distance(ends: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Distance of one point from every segment ``ends (... x 2 x 3)``."""
    a, axis = ends[..., 0, :], ends[..., 1, :] - ends[..., 0, :]
    t = np.clip(((point - a) * axis).sum(-1) / np.maximum((axis * axis).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * axis - point, axis=-1)


def _primitive_clearance(ends: np.ndarray, radius: np.ndarray, cylinder: np.ndarray,
                         points: np.ndarray) -> np.ndarray:
    """Signed distance of every point from every primitive's surface, ``C x N`` for ``C`` primitives
    (``ends`` C x 2 x 3) and ``N`` points; negative inside."""
    a, axis = ends[:, 0], ends[:, 1] - ends[:, 0]
    length2 = (axis * axis).sum(1)[:, None]
    # (p - a).axis and |p - a|^2 from matrix products: no C x N x 3 array
    ap_axis = axis @ points.T - (a * axis).sum(1)[:, None]
    ap2 = (points * points).sum(1)[None] - 2.0 * a @ points.T + (a * a).sum(1)[:, None]
    radius, cylinder = radius[:, None], cylinder[:, None]
    # capsules (and spheres): the distance to the segment's nearest point
    t = np.clip(ap_axis / np.maximum(length2, 1e-12), 0.0, 1.0)
    capsule = np.sqrt(np.maximum(ap2 - 2.0 * t * ap_axis + t * t * length2, 0.0)) - radius
    if not cylinder.any():
        return capsule
    # flat-ended cylinders: the radial and the axial excess, exact inside and out
    length = np.sqrt(length2)
    along = ap_axis / np.maximum(length, 1e-12)
    over_radius = np.sqrt(np.maximum(ap2 - along * along, 0.0)) - radius
    over_end = np.maximum(-along, along - length)
    outside = np.hypot(np.maximum(over_radius, 0.0), np.maximum(over_end, 0.0))
    flat = np.where((over_radius <= 0) & (over_end <= 0), np.maximum(over_radius, over_end), outside)
    return np.where(cylinder, flat, capsule)


def _joints(q: np.ndarray, n_joints: int) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 1:
        q = q[None]
    if q.ndim != 2 or q.shape[1] != n_joints or not np.isfinite(q).all():
        raise PointCheckerError(f"joint configurations must be B x {n_joints} finite values; got shape {q.shape}"
                                + ("" if np.isfinite(q).all() else " with non-finite entries"))
    return q
