"""Forward kinematics of the xArm7 straight from the modified-DH table, batched in numpy.

This is deliberately independent of the URDF and of pybullet: the tests compare the two,
so an error in either (a flipped sign, a swapped a/d) shows up as a disagreement. It is
also the cheap way to get end-effector positions for thousands of configurations.
"""

from __future__ import annotations

import numpy as np

from lapp_data.dh import modified_dh_frames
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
    return modified_dh_frames(DH_D, DH_A, DH_ALPHA, check_joints(q))[:, 1:]


def flange_pose(q) -> np.ndarray:
    """World-from-flange (DH frame 7) transforms, B x 4 x 4."""
    return dh_transforms(q)[:, -1]
