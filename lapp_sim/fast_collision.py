"""A numpy collision check of the xArm7 against itself and the table, batched over configurations.

This is the hot path of joint-state sampling and motion planning (``lapp_sim.joint_states``).
pybullet answers the same questions (``World.self_collision``, ``World.query(...).table_collision``)
one configuration and one link pair at a time: about 80 us per state for both on an idle core.
Here a call costs about 100 us plus about 7 us per state, so a motion check of 20 states is one
batch of ~0.25 ms instead of ~1.6 ms of pybullet calls. For single states pybullet is as fast.

The model is the arm's own collision primitives (``xarm7.link_collision_parts``), every one a
segment swept by a sphere: a sphere is a segment of length zero, a capsule is itself, and the two
cylinders (the base housing and the tool) become capsules of the same radius and length, which
enclose them (conservative: never "free" where the cylinder touches). Joint-housing spheres lying
inside their link's first capsule add nothing and are left out (29 primitive pairs remain).
Self-collision checks the same link pairs as ``World`` (``xarm7.self_collision_pairs``) with exact
segment-segment distances. The table is the half-space below its top surface: exact over the
table, conservative beyond its edges (a link below the table plane but off the table counts as a
collision); the tool cylinder is tested exactly against it, so a tool reaching down to an object
on the table is not rejected for its rounded-off end caps. The base stands on the table by
design and is excluded there, as in ``World``. ``valid`` asks for a 2 mm clearance on top
(``margin``): pybullet's GJK distances of cylinders read up to ~1 mm deep. Against ``World`` on
uniform configurations: self-collision agrees on ~98.7%, table on ~98.6%, and every disagreement
is conservative (tests/lapp_sim/test_joint_states.py).

Objects are deliberately absent: planning for the dataset sweeps through them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from lapp_sim.geometry import quat_to_matrix
from lapp_sim.xarm7 import (DH_A, DH_ALPHA, DH_D, JOINT_LOWER, JOINT_UPPER, LINK_NAMES, N_JOINTS,
                            link_collision_parts, self_collision_pairs)

_FRAME_OF_LINK = {name: (N_JOINTS if name == "tool" else i) for i, name in enumerate(LINK_NAMES)}
"""Link name -> index into the 8 frames of ``ArmCollisionModel.frames`` (0 = base, i = DH frame i).
The tool is rigidly attached at the flange, DH frame 7."""


@dataclass(frozen=True)
class _Segment:
    link: str
    frame: int
    p0: np.ndarray
    p1: np.ndarray
    radius: float
    cylinder_half_length: float | None  # set for cylinders (exact table test)


@functools.lru_cache(maxsize=1)
def arm_segments() -> tuple[_Segment, ...]:
    """The arm's collision primitives as segments, those contained in another one left out."""
    out = []
    for link in LINK_NAMES:
        for part in link_collision_parts(link):
            centre = np.asarray(part.position, dtype=np.float64)
            if part.kind == "sphere":
                p0 = p1 = centre
            elif part.kind in ("capsule", "cylinder"):
                axis = quat_to_matrix(part.orientation)[:, 2] * (part.length / 2.0)
                p0, p1 = centre - axis, centre + axis
            else:  # pragma: no cover - the arm is made of the three kinds above
                raise ValueError(f"{link}: unsupported arm primitive {part.kind}")
            out.append(_Segment(link, _FRAME_OF_LINK[link], p0, p1, float(part.radius),
                                part.length / 2.0 if part.kind == "cylinder" else None))
    return tuple(seg for seg in out if not any(_contains(other, seg) for other in out if other is not seg))


def _contains(big: _Segment, small: _Segment) -> bool:
    """Whether ``small`` (a sphere) lies inside ``big`` (same link): then checking it adds nothing.

    The joint housings are such spheres: each sits at the start of its link's first capsule,
    with the same radius, so the capsule covers it.
    """
    if big.link != small.link or big.cylinder_half_length is not None or not np.allclose(small.p0, small.p1):
        return False
    axis = big.p1 - big.p0
    length2 = float(axis @ axis)
    t = 0.0 if length2 == 0 else float(np.clip((small.p0 - big.p0) @ axis / length2, 0.0, 1.0))
    gap = float(np.linalg.norm(big.p0 + t * axis - small.p0))
    return gap + small.radius <= big.radius + 1e-12 and (length2 > 0 or big.radius > small.radius)


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Exact distances between segments ``a0-a1`` and ``b0-b1``: arrays 3 x ... (x, y, z first).

    Ericson, Real-Time Collision Detection, 5.1.9, vectorised; zero-length segments (points)
    and parallel segments are handled by the same formulas with guarded divisions.
    Components come first because that makes every dot product one cheap reduction.
    """
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("i...,i...->...", d1, d1)
    e = np.einsum("i...,i...->...", d2, d2)
    f = np.einsum("i...,i...->...", d2, r)
    c = np.einsum("i...,i...->...", d1, r)
    b = np.einsum("i...,i...->...", d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    inv_a = 1.0 / np.maximum(a, eps)
    # Closest point of the infinite lines (s), or s = 0 where they are parallel or b is a point.
    s = np.where(denom > eps * np.maximum(a * e, eps), (b * f - c * e) / np.maximum(denom, eps), 0.0)
    np.clip(s, 0.0, 1.0, out=s)
    t = (b * s + f) / np.maximum(e, eps)  # = 0 where b is a point (b = f = 0)
    # t outside [0, 1]: clamp it and take a's closest point to that end of b.
    s = np.where(t < 0.0, -c * inv_a, np.where(t > 1.0, (b - c) * inv_a, s))
    s = np.where(e > eps, s, -c * inv_a)  # b is a point: a's closest point to it
    np.clip(s, 0.0, 1.0, out=s)
    np.clip(t, 0.0, 1.0, out=t)
    diff = r + d1 * s - d2 * t
    return np.sqrt(np.einsum("i...,i...->...", diff, diff))


class ArmCollisionModel:
    """Self- and table-collision of the xArm7 for batches of configurations (B x 7, radians).

    ``base_pose`` is the world-from-base transform (4 x 4) and ``table_top_z`` the height of the
    table's top surface in the world; both come from the scene (``from_spec``). ``margin`` (m)
    is the clearance ``valid`` asks for beyond contact: pybullet's convex (GJK) distances of
    cylinders read up to about 1 mm deeper than the exact geometry, so a state this model
    calls valid is also collision-free for ``World``.
    """

    def __init__(self, base_pose: np.ndarray | None = None, table_top_z: float = 0.0, margin: float = 0.002):
        self.base_pose = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=np.float64)
        self.table_top_z = float(table_top_z)
        self.margin = float(margin)
        segs = arm_segments()
        self._segs = segs
        # Per-joint constant part RotX(alpha) TransX(a) of each DH step.
        self._const = np.zeros((N_JOINTS, 4, 4))
        for i in range(N_JOINTS):
            ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
            self._const[i] = [[1, 0, 0, DH_A[i]], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]]
        self._const_col3 = self._const[:, :, 3] + DH_D[:, None] * self._const[:, :, 2]
        # Endpoints of every segment, flattened: point 2k is p0 of segment k, 2k+1 its p1.
        self._pt_frame = np.repeat([s.frame for s in segs], 2)
        self._pt_local = np.stack([p for s in segs for p in (s.p0, s.p1)])
        self._pt_local_h = np.hstack([self._pt_local, np.ones((len(self._pt_local), 1))])[:, :, None]
        radius = np.array([s.radius for s in segs])
        index_of = {}
        for k, s in enumerate(segs):
            index_of.setdefault(s.link, []).append(k)
        pa, pb = [], []
        for la, lb in self_collision_pairs():
            for ka in index_of[la]:
                for kb in index_of[lb]:
                    pa.append(ka)
                    pb.append(kb)
        self._pair_a, self._pair_b = np.array(pa), np.array(pb)
        self._pair_radius = radius[self._pair_a] + radius[self._pair_b]
        # Table: every moving segment but the tool cylinder is a capsule/sphere (lowest point = lower
        # endpoint - radius); the tool cylinder is tested exactly.
        moving = [k for k, s in enumerate(segs) if s.link != "link_base"]
        self._table_caps = np.array([k for k in moving if segs[k].cylinder_half_length is None])
        self._table_cyls = np.array([k for k in moving if segs[k].cylinder_half_length is not None])
        self._radius = radius
        self._cyl_half = np.array([segs[k].cylinder_half_length for k in self._table_cyls])

    @classmethod
    def from_spec(cls, spec, margin: float = 0.002) -> "ArmCollisionModel":
        """The model for a ``SceneSpec``: its robot base pose and table top height."""
        table = spec.table
        orientation = np.asarray(table.pose.orientation)
        up = quat_to_matrix(orientation)[:, 2]
        if up[2] < 1.0 - 1e-6:
            raise ValueError("scene.table.pose.orientation: the fast checker needs a level table, "
                             f"got {tuple(orientation)}")
        return cls(base_pose=spec.robot.base_pose.matrix(), table_top_z=float(table.pose.position[2]), margin=margin)

    @property
    def n_pairs(self) -> int:
        return len(self._pair_a)

    # -- kinematics ----------------------------------------------------------------------
    def frames(self, q: np.ndarray) -> np.ndarray:
        """World-from-frame transforms B x 8 x 4 x 4: the base (0) and DH frames 1..7."""
        return self._frames(np.asarray(q, dtype=np.float64)).transpose(1, 0, 2, 3)

    def _frames(self, q: np.ndarray) -> np.ndarray:
        """The same, frame-major (8 x B x 4 x 4): every per-frame slice is contiguous."""
        batch = q.shape[0]
        # Step i = [RotX(alpha) TransX(a)] RotZ(q) TransZ(d), built for all joints at once.
        c, s = np.cos(q.T)[:, :, None], np.sin(q.T)[:, :, None]  # 7 x B x 1
        const = self._const
        step = np.empty((N_JOINTS, batch, 4, 4))
        step[..., 0] = c * const[:, None, :, 0] + s * const[:, None, :, 1]
        step[..., 1] = c * const[:, None, :, 1] - s * const[:, None, :, 0]
        step[..., 2] = const[:, None, :, 2]
        step[..., 3] = self._const_col3[:, None]
        out = np.empty((N_JOINTS + 1, batch, 4, 4))
        out[0] = self.base_pose
        for i in range(N_JOINTS):
            np.matmul(out[i], step[i], out=out[i + 1])
        return out

    def flange_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions of the flange (DH frame 7), B x 3."""
        return self._frames(np.asarray(q, dtype=np.float64))[N_JOINTS, :, :3, 3]

    def _points(self, q: np.ndarray) -> np.ndarray:
        """World positions of every segment endpoint, 3 x B x 2P (components first)."""
        f = self._frames(q)[self._pt_frame, :, :3, :]  # 2P x B x 3 x 4
        return np.moveaxis((f @ self._pt_local_h[:, None])[..., 0], -1, 0).transpose(0, 2, 1)

    # -- queries -------------------------------------------------------------------------
    def self_distance(self, q: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Signed clearance of every checked primitive pair, B x n_pairs (negative = overlap)."""
        pts = self._points(np.asarray(q, dtype=np.float64)) if points is None else points
        a2, b2 = 2 * self._pair_a, 2 * self._pair_b
        return segment_distances(pts[:, :, a2], pts[:, :, a2 + 1], pts[:, :, b2], pts[:, :, b2 + 1]) - self._pair_radius

    def table_clearance(self, q: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Height of the lowest point of the moving arm above the table plane, B (negative = below)."""
        pts = self._points(np.asarray(q, dtype=np.float64)) if points is None else points
        z = pts[2] - self.table_top_z
        caps = self._table_caps
        low = np.minimum(z[:, 2 * caps], z[:, 2 * caps + 1]) - self._radius[caps]
        cyl = self._table_cyls
        z0, z1 = z[:, 2 * cyl], z[:, 2 * cyl + 1]
        half = self._cyl_half
        uz = np.abs(z1 - z0) / (2.0 * half)  # |cos| of the axis to the vertical
        low_cyl = (z0 + z1) / 2.0 - half * uz - self._radius[cyl] * np.sqrt(np.clip(1.0 - uz * uz, 0.0, 1.0))
        return np.minimum(low.min(axis=1), low_cyl.min(axis=1))

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        return (self.self_distance(q) < 0.0).any(axis=1)

    def table_collision(self, q: np.ndarray) -> np.ndarray:
        return self.table_clearance(q) < 0.0

    def valid(self, q: np.ndarray, lower: np.ndarray | None = JOINT_LOWER,
              upper: np.ndarray | None = JOINT_UPPER) -> np.ndarray:
        """Valid for planning: within ``lower..upper`` (skipped when None), clear of the table and
        of itself by ``margin`` (B bool)."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        pts = self._points(q)
        ok = self.table_clearance(q, pts) >= self.margin
        ok &= (self.self_distance(q, pts) >= self.margin).all(axis=1)
        if lower is not None:
            ok &= np.all(q >= lower, axis=1)
        if upper is not None:
            ok &= np.all(q <= upper, axis=1)
        return ok
