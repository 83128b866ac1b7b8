"""Rigid geometry as a list of exact primitives.

Every collision engine we use (pybullet for labels, FCL for the independent check, trimesh
for bounds and previews) understands boxes, cylinders, spheres, capsules and convex hulls
natively. Describing each object as such parts, rather than as one triangle soup, keeps the
collision labels exact and identical across engines, which is the whole point of the
ground truth.

Conventions (shared by the catalog, the world and the scene sampler):
- lengths in metres; quaternions as (x, y, z, w), the order pybullet uses;
- cylinders and capsules are aligned with their local z axis, centred at their position;
  a capsule's ``length`` is the distance between its two sphere centres (pybullet's
  convention), so its total extent along z is ``length + 2 * radius``;
- an object's frame has its origin at the centre of its footprint on the table, z up:
  an object posed with ``z = 0`` rests on the table surface.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

PrimitiveKind = Literal["box", "cylinder", "sphere", "capsule", "convex"]

IDENTITY_QUAT: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Primitive:
    """One convex part of a rigid body, posed in the body's frame.

    ``box``: ``half_extents``; ``cylinder``/``capsule``: ``radius`` and ``length``;
    ``sphere``: ``radius``; ``convex``: ``vertices`` (N x 3, in the part's frame), whose
    convex hull is the part.
    """

    kind: PrimitiveKind
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = IDENTITY_QUAT
    half_extents: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    vertices: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        required = {
            "box": ("half_extents",),
            "cylinder": ("radius", "length"),
            "capsule": ("radius", "length"),
            "sphere": ("radius",),
            "convex": ("vertices",),
        }
        if self.kind not in required:
            raise ValueError(f"Primitive.kind: unknown kind {self.kind!r}; expected one of {sorted(required)}")
        for name in required[self.kind]:
            if getattr(self, name) is None:
                raise ValueError(f"Primitive({self.kind}).{name}: required for a {self.kind}")
        if self.kind == "convex":
            verts = np.asarray(self.vertices, dtype=np.float64)
            if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 4:
                raise ValueError("Primitive(convex).vertices: need an N x 3 array with N >= 4")
            object.__setattr__(self, "vertices", verts)
        for name in ("radius", "length"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and np.isfinite(value)):
                raise ValueError(f"Primitive({self.kind}).{name}: must be positive and finite, got {value}")
        if self.half_extents is not None and not all(h > 0 for h in self.half_extents):
            raise ValueError(f"Primitive(box).half_extents: must be positive, got {self.half_extents}")

    def scaled(self, factor: float) -> "Primitive":
        """The same part with every length multiplied by ``factor`` about the body origin."""
        return Primitive(
            kind=self.kind,
            position=tuple(float(c) * factor for c in self.position),
            orientation=self.orientation,
            half_extents=None if self.half_extents is None else tuple(h * factor for h in self.half_extents),
            radius=None if self.radius is None else self.radius * factor,
            length=None if self.length is None else self.length * factor,
            vertices=None if self.vertices is None else self.vertices * factor,
        )

    def volume(self) -> float:
        """Exact volume (m^3); used for masses, so it must not depend on a triangulation."""
        if self.kind == "box":
            return float(8.0 * np.prod(self.half_extents))
        if self.kind == "cylinder":
            return float(np.pi * self.radius**2 * self.length)
        if self.kind == "capsule":
            return float(np.pi * self.radius**2 * self.length + 4.0 / 3.0 * np.pi * self.radius**3)
        if self.kind == "sphere":
            return float(4.0 / 3.0 * np.pi * self.radius**3)
        from scipy.spatial import ConvexHull  # heavy: scipy.spatial, only for a convex part's volume

        return float(ConvexHull(self.vertices).volume)

    def to_trimesh(self):
        """A triangle mesh of this part in the body frame (for bounds, previews, FCL meshes)."""
        import trimesh  # heavy: trimesh (~1 s), only for meshes of parts

        if self.kind == "box":
            mesh = trimesh.creation.box(extents=2.0 * np.asarray(self.half_extents))
        elif self.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=self.radius, height=self.length, sections=32)
        elif self.kind == "capsule":
            mesh = trimesh.creation.capsule(radius=self.radius, height=self.length, count=[16, 16])
        elif self.kind == "sphere":
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=self.radius)
        else:
            mesh = trimesh.convex.convex_hull(self.vertices)
        mesh.apply_transform(pose_matrix(self.position, self.orientation))
        return mesh

    def fingerprint(self) -> bytes:
        parts = [self.kind, repr(self.position), repr(self.orientation), repr(self.half_extents),
                 repr(self.radius), repr(self.length)]
        digest = "|".join(parts).encode()
        if self.vertices is not None:
            digest += np.ascontiguousarray(self.vertices, dtype=np.float64).tobytes()
        return digest


@dataclass(frozen=True)
class ObjectGeometry:
    """A rigid object: its convex parts in the object frame (see module docstring)."""

    parts: tuple[Primitive, ...]

    def __post_init__(self) -> None:
        if not self.parts:
            raise ValueError("ObjectGeometry.parts: an object needs at least one collision part")

    def scaled(self, factor: float) -> "ObjectGeometry":
        if not (factor > 0 and np.isfinite(factor)):
            raise ValueError(f"scale: must be positive and finite, got {factor}")
        return ObjectGeometry(tuple(p.scaled(factor) for p in self.parts))

    def to_trimesh(self):
        import trimesh  # heavy: trimesh (~1 s), only for meshes of parts

        return trimesh.util.concatenate([p.to_trimesh() for p in self.parts])

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds (2 x 3) of the object in its own frame."""
        return self.to_trimesh().bounds

    def extents(self) -> np.ndarray:
        b = self.bounds()
        return b[1] - b[0]

    def footprint_radius(self) -> float:
        """Radius of the smallest origin-centred circle in the table plane enclosing the object."""
        verts = self.to_trimesh().vertices
        return float(np.max(np.hypot(verts[:, 0], verts[:, 1])))

    def fingerprint(self) -> str:
        h = hashlib.sha256()
        for p in self.parts:
            h.update(p.fingerprint())
        return h.hexdigest()


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in q)
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        raise ValueError(f"quaternion: zero-length quaternion {q}")
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2.0)), float(np.cos(yaw / 2.0)))


def pose_matrix(position, orientation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(orientation)
    t[:3, 3] = np.asarray(position, dtype=np.float64)
    return t
