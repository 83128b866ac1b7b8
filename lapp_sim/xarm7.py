"""UFACTORY xArm7: the manufacturer's kinematic facts and our collision model of it.

Kinematics are UFACTORY's published modified (Craig) DH parameters. Row ``i`` gives the
transform from frame ``i-1`` to frame ``i`` as ``RotX(alpha_i) TransX(a_i) RotZ(theta_i)
TransZ(d_i)``, with ``theta_i`` the joint angle (offset 0). Joint signs, zero pose and
limits are UFACTORY's own (the same convention as their SDK and URDF): at zero the upper
arm stands vertical, the forearm points forward (+x) horizontally and the flange points
down. The paper's home configuration is given in that same convention and is used as is.

Collision geometry: a capsule per link segment (the straight pieces between joint
axes), radius 5–6 cm, enclosing the real links, plus a gripper-sized tool on the flange.
Primitives keep checks exact and fast, and identical in pybullet and FCL.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_data.episode.schema import JOINT_NAMES  # noqa: F401  (re-exported: the URDF names its joints so)
from lapp_sim.geometry import Primitive

N_JOINTS = 7
LINK_NAMES: tuple[str, ...] = ("link_base",) + tuple(f"link{i}" for i in range(1, N_JOINTS + 1)) + ("tool",)

# Modified DH, UFACTORY xArm7 (d, a in metres; alpha in radians; theta offset 0).
DH_D = np.array([0.267, 0.0, 0.293, 0.0, 0.3425, 0.0, 0.097])
DH_A = np.array([0.0, 0.0, 0.0, 0.0525, 0.0775, 0.0, 0.076])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2])

_DEG = np.pi / 180.0
JOINT_LOWER = np.array([-360, -118, -360, -11, -360, -97, -360], dtype=np.float64) * _DEG
JOINT_UPPER = np.array([360, 120, 360, 225, 360, 180, 360], dtype=np.float64) * _DEG
PLAN_LOWER = np.maximum(JOINT_LOWER, -np.pi)
PLAN_UPPER = np.minimum(JOINT_UPPER, np.pi)
"""Joint bounds for planning and uniform sampling: the limits, with the continuous joints
(J1, J3, J5, J7: +-360 deg) restricted to +-pi, which covers every orientation once."""

HOME = np.array([0.000625, -0.591169, -0.001118, 0.176431, -0.003432, 0.767861, 0.002054])
"""The paper's public-code home configuration (UFACTORY convention): upper arm tilted
back 34 deg, forearm nearly horizontal, wrist pitched so the tool points forward-down;
the flange is about 0.55 m above the table, well clear of objects on it."""

# Collision model -----------------------------------------------------------------------
BASE_RADIUS = 0.065
BASE_HEIGHT = 0.155
"""The fixed base housing below joint 1's motor (a cylinder standing on the table)."""
LINK_RADII = {"link1": 0.060, "link2": 0.060, "link3": 0.055, "link4": 0.055,
              "link5": 0.050, "link6": 0.050, "link7": 0.045}
TOOL_RADIUS = 0.040
TOOL_LENGTH = 0.12
"""A gripper-sized cylinder on the flange, along +z of frame 7 (it is part of the arm)."""
TOOL_MASS = 0.8

LINK_MASSES = {"link_base": 2.7, "link1": 2.4, "link2": 2.3, "link3": 2.0, "link4": 1.7,
               "link5": 1.5, "link6": 1.2, "link7": 0.4}


def joint_origin(i: int) -> tuple[np.ndarray, float]:
    """Position (in the parent frame) and roll of joint ``i`` (1-based) for a URDF joint.

    ``RotX(alpha) TransX(a) RotZ(theta) TransZ(d)`` equals ``Trans(a, -d sin(alpha),
    d cos(alpha)) RotX(alpha) RotZ(theta)`` because translations along an axis commute
    with rotations about that axis; the URDF joint then rotates about its local z.
    """
    d, a, alpha = DH_D[i - 1], DH_A[i - 1], DH_ALPHA[i - 1]
    return np.array([a, -d * np.sin(alpha), d * np.cos(alpha)]), float(alpha)


def _segment_capsule(p0: np.ndarray, p1: np.ndarray, radius: float) -> Primitive | None:
    """A capsule whose axis runs from ``p0`` to ``p1`` (both in the link frame)."""
    from scipy.spatial.transform import Rotation  # heavy: scipy.spatial, only when link capsules are built

    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return None
    z = np.array([0.0, 0.0, 1.0])
    rot, _ = Rotation.align_vectors([axis / length], [z])
    q = rot.as_quat()
    return Primitive(kind="capsule", position=tuple((p0 + p1) / 2.0), orientation=tuple(float(v) for v in q),
                     radius=radius, length=length)


def link_collision_parts(link: str) -> tuple[Primitive, ...]:
    """The collision primitives of one link, in that link's URDF frame.

    Link ``i`` carries the segments leading to joint ``i+1``'s origin: first ``a`` along
    its x axis, then ``d`` along the next joint's axis (see ``joint_origin``). Each joint
    also gets a sphere housing so the capsules' ends are covered where the arm bends.
    """
    if link == "link_base":
        return (Primitive(kind="cylinder", position=(0.0, 0.0, BASE_HEIGHT / 2.0), radius=BASE_RADIUS,
                          length=BASE_HEIGHT),)
    if link == "tool":
        return (Primitive(kind="cylinder", position=(0.0, 0.0, TOOL_LENGTH / 2.0), radius=TOOL_RADIUS,
                          length=TOOL_LENGTH),)
    i = int(link.removeprefix("link"))
    radius = LINK_RADII[link]
    parts: list[Primitive] = [Primitive(kind="sphere", radius=radius)]
    if link == "link1":
        # The column from the base housing up to the shoulder (frame 1 is at shoulder height).
        cap = _segment_capsule(np.array([0.0, 0.0, BASE_HEIGHT - DH_D[0]]), np.zeros(3), radius)
        parts.append(cap)
    if i < N_JOINTS:
        d, a, alpha = DH_D[i], DH_A[i], DH_ALPHA[i]
        corner = np.array([a, 0.0, 0.0])
        end, _ = joint_origin(i + 1)
        for p0, p1 in ((np.zeros(3), corner), (corner, end)):
            cap = _segment_capsule(p0, p1, radius)
            if cap is not None:
                parts.append(cap)
        del d, alpha
    return tuple(parts)


# Link pairs whose geometry touches by construction (they meet at a shared joint housing
# or sit within one short link of each other); checking them would always report contact.
def self_collision_pairs() -> tuple[tuple[str, str], ...]:
    """Link pairs checked for self-collision: at least three joints apart along the chain."""
    chain = LINK_NAMES
    return tuple((chain[i], chain[j]) for i in range(len(chain)) for j in range(i + 3, len(chain)))


@dataclass(frozen=True)
class JointLimits:
    lower: np.ndarray
    upper: np.ndarray


LIMITS = JointLimits(JOINT_LOWER.copy(), JOINT_UPPER.copy())
