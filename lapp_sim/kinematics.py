"""Forward kinematics of the xArm7 straight from the modified-DH table, batched in numpy.

This is deliberately independent of the URDF and of pybullet: the tests compare the two,
so an error in either (a flipped sign, a swapped a/d) shows up as a disagreement. It is
also the cheap way to get end-effector positions for thousands of configurations.
"""

from __future__ import annotations

import numpy as np

from lapp_sim.xarm7 import DH_A, DH_ALPHA, DH_D, N_JOINTS


def check_joints(q, name: str = "q") -> np.ndarray:
    """Validate a batch (B x 7) or one (7,) configuration; returns a float64 B x 7 array."""
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS:
        raise ValueError(f"{name}: expected shape (B, {N_JOINTS}) or ({N_JOINTS},), got {np.shape(q)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"{name}: non-finite joint value at row {row}, joint{col + 1}: {arr[row, col]}")
    return arr


def dh_transforms(q) -> np.ndarray:
    """World-from-frame transforms of DH frames 1..7: array B x 7 x 4 x 4.

    Frame ``i`` follows ``RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)`` of frame
    ``i-1``; frame 0 is the robot base frame.
    """
    q = check_joints(q)
    batch = q.shape[0]
    out = np.empty((batch, N_JOINTS, 4, 4))
    t = np.broadcast_to(np.eye(4), (batch, 4, 4)).copy()
    for i in range(N_JOINTS):
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        a, d = DH_A[i], DH_D[i]
        step = np.zeros((batch, 4, 4))
        step[:, 0, 0], step[:, 0, 1], step[:, 0, 3] = ct, -st, a
        step[:, 1, 0], step[:, 1, 1], step[:, 1, 2], step[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
        step[:, 2, 0], step[:, 2, 1], step[:, 2, 2], step[:, 2, 3] = st * sa, ct * sa, ca, ca * d
        step[:, 3, 3] = 1.0
        t = t @ step
        out[:, i] = t
    return out


def flange_pose(q) -> np.ndarray:
    """World-from-flange (DH frame 7) transforms, B x 4 x 4."""
    return dh_transforms(q)[:, -1]
