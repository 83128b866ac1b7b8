"""A numpy collision check of the xArm7 against itself and the table, batched over configurations.

This is the hot path of configuration sampling and motion planning (``lapp_sim.configurations``):
pybullet answers the same questions (``World.self_collision``, ``World.query(...).table_collision``)
one configuration and one link pair at a time, which costs about a millisecond per state; here a
whole motion segment of dozens of states is one batch of array operations.

The model is the arm's own collision primitives (``xarm7.link_collision_parts``), every one a
segment swept by a sphere: a sphere is a segment of length zero, a capsule is itself, and the two
cylinders (the base housing and the tool) become capsules of the same radius and length, which
enclose them (a conservative answer: never "free" where the cylinder touches). Self-collision
checks the same link pairs as ``World`` (``xarm7.self_collision_pairs``) with exact
segment-segment distances. The table is the half-space below its top surface: exact over the
table, conservative beyond its edges (a link below the table plane but off the table counts as a
collision); the tool cylinder is tested exactly against it, so a tool that reaches down to an
object standing on the table is not rejected for its rounded-off end caps. The base stands on the
table by design and is excluded there, as in ``World``.

Objects are deliberately absent: planning for the dataset sweeps through them.
"""

from __future__ import annotations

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


def _segments() -> list[_Segment]:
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
    return out


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Exact distances between segments ``a0-a1`` and ``b0-b1`` (arrays ... x 3, broadcast).

    Ericson, Real-Time Collision Detection, 5.1.9, vectorised; zero-length segments (points) are
    handled by the same formulas with guarded divisions.
    """
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    a_safe = np.where(a > eps, a, 1.0)
    e_safe = np.where(e > eps, e, 1.0)
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_safe
    s = np.where(t < 0.0, np.clip(-c / a_safe, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    diff = (a0 + d1 * s[..., None]) - (b0 + d2 * t[..., None])
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


class ArmCollisionModel:
    """Self- and table-collision of the xArm7 for batches of configurations (B x 7, radians).

    ``base_pose`` is the world-from-base transform (4 x 4) and ``table_top_z`` the height of the
    table's top surface in the world; both come from the scene (``from_spec``).
    """

    def __init__(self, base_pose: np.ndarray | None = None, table_top_z: float = 0.0):
        self.base_pose = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=np.float64)
        self.table_top_z = float(table_top_z)
        segs = _segments()
        self._segs = segs
        # Per-joint constant part RotX(alpha) TransX(a) of each DH step.
        self._const = np.zeros((N_JOINTS, 4, 4))
        for i in range(N_JOINTS):
            ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
            self._const[i] = [[1, 0, 0, DH_A[i]], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]]
        # Endpoints of every segment, flattened: point 2k is p0 of segment k, 2k+1 its p1.
        self._pt_frame = np.repeat([s.frame for s in segs], 2)
        self._pt_local = np.stack([p for s in segs for p in (s.p0, s.p1)])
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

    @classmethod
    def from_spec(cls, spec) -> "ArmCollisionModel":
        """The model for a ``SceneSpec``: its robot base pose and table top height."""
        table = spec.table
        orientation = np.asarray(table.pose.orientation)
        up = quat_to_matrix(orientation)[:, 2]
        if up[2] < 1.0 - 1e-6:
            raise ValueError(f"scene.table.pose.orientation: the fast checker needs a level table, got {tuple(orientation)}")
        return cls(base_pose=spec.robot.base_pose.matrix(), table_top_z=float(table.pose.position[2]))

    @property
    def n_pairs(self) -> int:
        return len(self._pair_a)

    # -- kinematics ----------------------------------------------------------------------
    def frames(self, q: np.ndarray) -> np.ndarray:
        """World-from-frame transforms B x 8 x 4 x 4: the base (0) and DH frames 1..7."""
        q = np.asarray(q, dtype=np.float64)
        batch = q.shape[0]
        out = np.empty((batch, N_JOINTS + 1, 4, 4))
        out[:, 0] = self.base_pose
        cos, sin = np.cos(q), np.sin(q)
        t = np.broadcast_to(self.base_pose, (batch, 4, 4))
        for i in range(N_JOINTS):
            t = t @ self._const[i]  # then RotZ(q_i) TransZ(d_i), as column operations
            c, s = cos[:, i, None], sin[:, i, None]
            nxt = out[:, i + 1]
            x, y = t[:, :, 0], t[:, :, 1]
            nxt[:, :, 0] = c * x + s * y
            nxt[:, :, 1] = c * y - s * x
            nxt[:, :, 2] = t[:, :, 2]
            nxt[:, :, 3] = t[:, :, 3] + DH_D[i] * t[:, :, 2]
            t = nxt
        return out

    def _points(self, frames: np.ndarray) -> np.ndarray:
        f = frames[:, self._pt_frame]  # B x 2P x 4 x 4
        return np.einsum("bkij,kj->bki", f[:, :, :3, :3], self._pt_local) + f[:, :, :3, 3]

    # -- queries -------------------------------------------------------------------------
    def self_distance(self, q: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Signed clearance of every checked primitive pair, B x n_pairs (negative = overlap)."""
        pts = self._points(self.frames(q)) if points is None else points
        p0, p1 = pts[:, 0::2], pts[:, 1::2]
        a, b = self._pair_a, self._pair_b
        return segment_distances(p0[:, a], p1[:, a], p0[:, b], p1[:, b]) - self._pair_radius

    def table_clearance(self, q: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Height of the lowest point of the moving arm above the table plane, B (negative = below)."""
        pts = self._points(self.frames(q)) if points is None else points
        z = pts[..., 2] - self.table_top_z
        caps = self._table_caps
        low = np.minimum(z[:, 2 * caps], z[:, 2 * caps + 1]) - self._radius[caps]
        cyl = self._table_cyls
        zc = (z[:, 2 * cyl] + z[:, 2 * cyl + 1]) / 2.0
        axis = pts[:, 2 * cyl + 1] - pts[:, 2 * cyl]  # length = cylinder length
        half = np.array([self._segs[k].cylinder_half_length for k in cyl])
        uz = np.abs(axis[..., 2]) / (2.0 * half)
        low_cyl = zc - half * uz - self._radius[cyl] * np.sqrt(np.clip(1.0 - uz * uz, 0.0, 1.0))
        return np.minimum(low.min(axis=1), low_cyl.min(axis=1))

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        return (self.self_distance(q) < 0.0).any(axis=1)

    def table_collision(self, q: np.ndarray) -> np.ndarray:
        return self.table_clearance(q) < 0.0

    def valid(self, q: np.ndarray, lower: np.ndarray = JOINT_LOWER, upper: np.ndarray = JOINT_UPPER) -> np.ndarray:
        """Valid for planning: within ``lower..upper``, clear of the table and of itself (B bool)."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        pts = self._points(self.frames(q))
        ok = np.all((q >= lower) & (q <= upper), axis=1)
        ok &= self.table_clearance(q, pts) >= 0.0
        ok &= (self.self_distance(q, pts) >= 0.0).all(axis=1)
        return ok
