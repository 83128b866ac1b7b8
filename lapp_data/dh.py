"""Modified-DH forward kinematics in numpy, batched: the one implementation.

Two users need whole frames (rotation too, not only origins) from a DH table: the simulator's
xArm7 kinematics (``lapp_sim.kinematics``, checked against pybullet's URDF in the tests) and
the model package's point checker (``lapp_model.checker.point_checker``), which must not import
the simulator. Both read it from here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def modified_dh_frames(d: Sequence[float], a: Sequence[float], alpha: Sequence[float], q) -> np.ndarray:
    """Base-from-frame transforms ``B x (n + 1) x 4 x 4`` of an ``n``-joint chain (frame 0 is the base).

    Frame ``i`` follows ``RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)`` of frame ``i-1``;
    ``q`` is ``B x n`` radians."""
    q = np.asarray(q, dtype=np.float64)
    n = len(d)
    if q.ndim != 2 or q.shape[1] != n or len(a) != n or len(alpha) != n:
        raise ValueError(f"modified_dh_frames: q is {q.shape}, the table has d {len(d)}, a {len(a)}, "
                         f"alpha {len(alpha)} rows; needs q of shape (B, {n})")
    out = np.empty((len(q), n + 1, 4, 4))
    out[:, 0] = np.eye(4)
    c, s = np.cos(q), np.sin(q)
    for i in range(n):
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        step = np.zeros((len(q), 4, 4))
        step[:, 0, 0], step[:, 0, 1], step[:, 0, 3] = c[:, i], -s[:, i], a[i]
        step[:, 1, 0], step[:, 1, 1], step[:, 1, 2], step[:, 1, 3] = s[:, i] * ca, c[:, i] * ca, -sa, -sa * d[i]
        step[:, 2, 0], step[:, 2, 1], step[:, 2, 2], step[:, 2, 3] = s[:, i] * sa, c[:, i] * sa, ca, ca * d[i]
        step[:, 3, 3] = 1.0
        out[:, i + 1] = out[:, i] @ step
    return out
