"""Primitive constructors and the exact "rest it on the table" normalisation.

Builders describe an object in whatever units are convenient and then call ``finish``,
which (1) translates the parts so the footprint centre is at the origin and the lowest
point is at z = 0, and (2) scales the object so its largest extent equals a size drawn
from the category's ``size_range``. Doing both in one place means every category satisfies
the frame convention of ``lapp_sim.geometry`` and its advertised size range by construction,
instead of each builder getting it approximately right.

Bounds are computed analytically from the primitives (``exact_bounds``), not from their
triangulations: a triangulated cylinder or capsule is inscribed in the true shape, so mesh
bounds would put a tilted part's lowest point a hair above the table.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from lapp_sim.geometry import IDENTITY_QUAT, ObjectGeometry, Primitive, quat_to_matrix

Vec3 = tuple[float, float, float]

_PARALLEL_EPS = 1e-12
"""Below this, a direction is treated as (anti)parallel to +z when building a quaternion."""


def _vec(v: Iterable[float]) -> Vec3:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def quat_z_to(direction: Sequence[float]) -> tuple[float, float, float, float]:
    """The shortest-arc rotation taking local +z onto ``direction`` (x, y, z, w)."""
    d = np.asarray(direction, dtype=np.float64)
    norm = np.linalg.norm(d)
    if norm < _PARALLEL_EPS:
        raise ValueError(f"direction: zero-length direction {tuple(direction)}")
    d = d / norm
    if d[2] < -1.0 + _PARALLEL_EPS:
        return (1.0, 0.0, 0.0, 0.0)  # half turn about x
    axis = np.cross([0.0, 0.0, 1.0], d)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + d[2]])
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# Axis-aligned orientations used for wheels, rails and handles. A rotation of a quarter turn
# keeps the triangulated mesh's extreme vertices on the true extremes (see module docstring).
ALONG_X = quat_z_to((1.0, 0.0, 0.0))
ALONG_Y = quat_z_to((0.0, 1.0, 0.0))
ALONG_Z = IDENTITY_QUAT


def box(centre: Sequence[float], size: Sequence[float],
        orientation: tuple[float, float, float, float] = IDENTITY_QUAT) -> Primitive:
    """A box given its full ``size`` (not half extents)."""
    return Primitive("box", position=_vec(centre), orientation=orientation,
                     half_extents=_vec(0.5 * float(s) for s in size))


def cylinder(centre: Sequence[float], radius: float, length: float,
             orientation: tuple[float, float, float, float] = ALONG_Z) -> Primitive:
    return Primitive("cylinder", position=_vec(centre), orientation=orientation,
                     radius=float(radius), length=float(length))


def sphere(centre: Sequence[float], radius: float) -> Primitive:
    return Primitive("sphere", position=_vec(centre), radius=float(radius))


def capsule_between(a: Sequence[float], b: Sequence[float], radius: float) -> Primitive:
    """A capsule whose two sphere centres are ``a`` and ``b``."""
    a_, b_ = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    length = float(np.linalg.norm(b_ - a_))
    if length <= 0.0:
        raise ValueError(f"capsule_between: end points coincide at {tuple(a_)}")
    return Primitive("capsule", position=_vec((a_ + b_) / 2.0), orientation=quat_z_to(b_ - a_),
                     radius=float(radius), length=length)


def convex(points: np.ndarray) -> Primitive:
    """The convex hull of ``points`` (body frame) as a part posed at the points' centroid.

    Only the hull's own vertices are kept, so later consumers (pybullet, FCL, OBJ export)
    get the smallest exact description of the same solid.
    """
    from scipy.spatial import ConvexHull  # heavy: scipy.spatial, only for a convex part (the catalog stays light)

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
        raise ValueError(f"convex: need an N x 3 point array with N >= 4, got shape {pts.shape}")
    hull = ConvexHull(pts)
    verts = pts[hull.vertices]
    centre = verts.mean(axis=0)
    return Primitive("convex", position=_vec(centre), vertices=verts - centre)


def arc_points(centre: Sequence[float], radius_u: float, radius_v: float, u_axis: Sequence[float],
               v_axis: Sequence[float], start: float, stop: float, count: int) -> np.ndarray:
    """``count`` points on an elliptical arc ``centre + ru cos(t) u + rv sin(t) v``."""
    t = np.linspace(start, stop, count)
    c, u, v = (np.asarray(x, dtype=np.float64) for x in (centre, u_axis, v_axis))
    return c + radius_u * np.cos(t)[:, None] * u + radius_v * np.sin(t)[:, None] * v


def capsule_chain(points: np.ndarray, radius: float) -> list[Primitive]:
    """Consecutive capsules through ``points``: a handle or a rail bent along a curve."""
    return [capsule_between(points[i], points[i + 1], radius) for i in range(len(points) - 1)]


def part_bounds(part: Primitive) -> np.ndarray:
    """Exact axis-aligned bounds (2 x 3) of one part in the body frame."""
    rot = quat_to_matrix(part.orientation)
    centre = np.asarray(part.position, dtype=np.float64)
    if part.kind == "convex":
        world = part.vertices @ rot.T + centre
        return np.stack([world.min(axis=0), world.max(axis=0)])
    axis = rot[:, 2]
    if part.kind == "box":
        half = np.abs(rot) @ np.asarray(part.half_extents, dtype=np.float64)
    elif part.kind == "sphere":
        half = np.full(3, part.radius)
    elif part.kind == "cylinder":
        # The extreme of a disc of radius r with normal a along axis e is r * sqrt(1 - (a.e)^2).
        half = 0.5 * part.length * np.abs(axis) + part.radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, None))
    else:  # capsule
        half = 0.5 * part.length * np.abs(axis) + part.radius
    return np.stack([centre - half, centre + half])


def exact_bounds(parts: Iterable[Primitive] | ObjectGeometry) -> np.ndarray:
    """Exact axis-aligned bounds (2 x 3) of a set of parts or an object."""
    items = parts.parts if isinstance(parts, ObjectGeometry) else tuple(parts)
    if not items:
        raise ValueError("exact_bounds: no parts")
    all_bounds = np.stack([part_bounds(p) for p in items])
    return np.stack([all_bounds[:, 0].min(axis=0), all_bounds[:, 1].max(axis=0)])


def translated(part: Primitive, offset: Sequence[float]) -> Primitive:
    return Primitive(part.kind, position=_vec(np.asarray(part.position) + np.asarray(offset, dtype=np.float64)),
                     orientation=part.orientation, half_extents=part.half_extents, radius=part.radius,
                     length=part.length, vertices=part.vertices)


def rest_on_table(parts: Iterable[Primitive]) -> tuple[Primitive, ...]:
    """Translate parts so the bounds' xy centre is the origin and the lowest point is z = 0."""
    items = tuple(parts)
    lo, hi = exact_bounds(items)
    offset = (-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2])
    return tuple(translated(p, offset) for p in items)


def largest_extent(parts: Iterable[Primitive] | ObjectGeometry) -> float:
    lo, hi = exact_bounds(parts)
    return float(np.max(hi - lo))


def finish(parts: Iterable[Primitive], size_range: tuple[float, float], rng: np.random.Generator) -> ObjectGeometry:
    """Rest ``parts`` on the table and scale them to a largest extent drawn from ``size_range``."""
    lo, hi = size_range
    target = float(rng.uniform(lo, hi))
    return fit_to_size(parts, target)


def fit_to_size(parts: Iterable[Primitive], target: float) -> ObjectGeometry:
    """Rest ``parts`` on the table and scale them uniformly so the largest extent is ``target``."""
    rested = rest_on_table(parts)
    factor = target / largest_extent(rested)
    # Scaling about the origin keeps the xy centre and z = 0; resting again only removes
    # floating-point drift from the multiplication.
    return ObjectGeometry(rest_on_table(p.scaled(factor) for p in rested))
