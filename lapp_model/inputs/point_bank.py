"""Every image's scene points, computed once per dataset and front-end config, kept on disk.

The RGB-D network's front end (:mod:`lapp_model.rgbd.scene_points`) is not learned, so its output
for a frame never changes during training: decoding the depth, back-projecting it and
voxelising it once per image (about 80 ms each) instead of once per batch removes most of
the data cost of a step. The bank also holds, per point, the simulator mask's value at the
point (the grounding targets; -1 where a frame has no mask, e.g. real data), which the model
never reads as an input.

Cached under the data cache (``lapp_data.cache``) keyed by the images' digests and the
front-end config, like the frozen encoders' features (``lapp_model.training.feature_bank.FeatureBank``). The
ranks of a DDP run share the cache: one computes the bank (with its forked pool, which runs
inside a rank's process as in any other) while the others wait for it (``cached_tensors``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lapp_data.image_codec import decode_depth_png
from lapp_model.core.frame import RgbdFrame, frame_from_encoded
from lapp_model.core.kinematics import KinematicChain
from lapp_model.inputs.shard_index import ShardIndex
from lapp_model.inputs.tensor_cache import cached_tensors
from lapp_model.rgbd.scene_points import ScenePointsConfig, ScenePointsError, scene_points

__all__ = ["PointBank", "index_frame"]

_JOB: tuple | None = None  # (index, chain, config) inherited by forked workers
POOL_MIN_IMAGES = 64
"""This many images or fewer are computed in this process: a pool's start would cost more than it saves."""


def index_frame(index: ShardIndex, i: int) -> RgbdFrame:
    """Image ``i`` of a dataset as the frame an RGB-D model is conditioned on."""
    depth = index.image_depth[i]
    if depth is None:
        raise ScenePointsError(f"{index.root}: image {i} of scene {index.image_scene[i]} has no depth; an RGB-D "
                               "model needs RGB-D images")
    return frame_from_encoded(index.image_bytes[i], depth, index.image_intrinsics[i], index.image_camera_to_base[i],
                              index.image_capture_joints[i], f"{index.root}: image {i} of scene {index.image_scene[i]}")


def _frame_points(i: int) -> tuple[np.ndarray, ...]:
    index, chain, config = _JOB
    frame = index_frame(index, i)
    try:
        points = scene_points(frame.colour, frame.depth_mm, frame.camera, frame.capture_joints, chain, config)
    except ScenePointsError as exc:
        raise ScenePointsError(f"{index.root}: scene {index.image_scene[i]} image {i}: {exc}") from exc
    seg = index.image_segmentation[i]
    segment = (points.segment_ids(decode_depth_png(seg)) if seg is not None
               else np.full(len(points.valid), -1, np.int64))
    return points.xyz, points.rgb, points.valid, np.float32(points.table_height), segment


@dataclass
class PointBank:
    xyz: torch.Tensor
    """(I, N, 3) float32."""
    rgb: torch.Tensor
    valid: torch.Tensor
    table_height: torch.Tensor
    segment: torch.Tensor
    """(I, N) int64 mask value at each point, -1 where unknown."""

    @classmethod
    def build(cls, index: ShardIndex, chain: KinematicChain, config: ScenePointsConfig, cache_dir: Path,
              workers: int = 2) -> "PointBank":
        key = hashlib.sha256(("".join(index.image_digest) + json.dumps(asdict(config), sort_keys=True)
                              + json.dumps(asdict(chain), sort_keys=True)).encode()).hexdigest()[:20]
        path = Path(cache_dir) / f"points-{key}.pt"
        return cls(**cached_tensors(path, lambda: _compute(index, chain, config, workers)))

    def targets(self, image: torch.Tensor, allowed_mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Per point of each row's image: (labelled, on an object, on an allowed object).

        ``allowed_mask`` is each row's allowed objects as bits (object k = bit k).
        """
        seg = self.segment[image]
        labelled = seg >= 0
        is_object = (seg >= 1) & (seg < 65535)
        bit = (seg - 1).clamp(min=0, max=62)
        allowed = is_object & (((allowed_mask[:, None] >> bit) & 1) == 1)
        return labelled, is_object, allowed


def _compute(index: ShardIndex, chain: KinematicChain, config: ScenePointsConfig, workers: int) -> dict:
    """Every image's points, in forked workers that inherit the index (``_JOB``)."""
    global _JOB
    _JOB = (index, chain, config)
    n = len(index.image_bytes)
    try:
        if workers > 1 and n > POOL_MIN_IMAGES:
            with mp.get_context("fork").Pool(workers) as pool:
                rows = list(tqdm(pool.imap(_frame_points, range(n), chunksize=16), total=n,
                                 desc="scene points", unit="image"))
        else:
            rows = [_frame_points(i) for i in tqdm(range(n), desc="scene points", unit="image")]
    finally:
        _JOB = None
    xyz, rgb, valid, height, segment = (np.stack(column) for column in zip(*rows))
    return {"xyz": torch.from_numpy(xyz), "rgb": torch.from_numpy(rgb), "valid": torch.from_numpy(valid),
            "table_height": torch.from_numpy(height.astype(np.float32)), "segment": torch.from_numpy(segment)}
