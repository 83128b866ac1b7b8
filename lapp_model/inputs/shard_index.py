"""The training view of a dataset: the shards' rows as flat numpy arrays.

Training and evaluation both need, per sample, which state, which image and which prompt
it pairs, and its labels. Reading those once into contiguous arrays (a few bytes a
sample) makes every later step an index operation; the encoded image bytes stay encoded
until a worker decodes them (colour with ``lapp_data.image_codec.decode_colour``, depth and segmentation PNGs with
``lapp_data.image_codec.decode_depth_png``).

Per image, aligned with ``image_bytes``, come the frame's geometry (shard schema 2): its depth
and segmentation PNGs (None where the frame has none), intrinsics (``fx, fy, cx, cy`` in
``CameraSpec``'s convention, pixel centres at +0.5), the optical frame's pose in the robot
base frame (NaN where the pose is only nominal), the arm's configuration at capture (NaN where
not recorded) and the camera's width and height.

The rows come from ``lapp_data.dataset.LappDataset`` (which checks the manifest and the
schema) and are joined with vectorised key lookups (``lapp_data.columns``): no Python object
per sample, state or prompt row.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np

from lapp_data.columns import (
    KeyIndex,
    as_numpy,
    codes,
    combined,
    fixed_size_rows,
    list_column,
    nullable_fixed_size_rows,
    positions_in,
)
from lapp_data.dataset import DatasetError, LappDataset
from lapp_data.manifest import Manifest
from lapp_data.shard_schema import N_JOINTS


@dataclass
class ShardIndex:
    root: Path
    manifest: Manifest
    # per image
    image_scene: list[str]
    image_bytes: list[bytes]
    image_depth: list[bytes | None]  # 16-bit PNG, millimetres (0 = no reading)
    image_segmentation: list[bytes | None]  # 16-bit PNG: 0 background, k object k-1, 65535 robot
    image_intrinsics: np.ndarray  # I x 4 float64: fx, fy, cx, cy (pixel centres at +0.5)
    image_camera_to_base: np.ndarray  # I x 4 x 4 float64, NaN where the camera pose is unknown
    image_capture_joints: np.ndarray  # I x 7 float32, NaN where not recorded
    image_size: np.ndarray  # I x 2 int64: width, height
    # per state
    joints: np.ndarray  # S x 7 float32
    # per unique prompt text, in order of first appearance
    prompts: list[str]
    # per sample
    sample_state: np.ndarray  # int64 row into joints
    sample_image: np.ndarray  # int64 row into image lists
    sample_prompt: np.ndarray  # int64 row into prompts
    y: np.ndarray
    y_l: np.ndarray
    n_conditioned: np.ndarray
    sample_allowed: np.ndarray  # int64 bits: object k of the scene allowed by the prompt = bit k
    prompt_kind: np.ndarray  # object array of str
    split: np.ndarray  # object array of str
    scene: np.ndarray  # object array of scene ids
    scene_json: dict[str, str]  # the SceneSpec JSON of every loaded scene

    def __len__(self) -> int:
        return len(self.y)

    def select(self, splits: Sequence[str] | None = None, kinds: Sequence[str] | None = None) -> np.ndarray:
        """Sample rows in the given splits (and prompt kinds)."""
        keep = np.ones(len(self), dtype=bool)
        if splits is not None:
            keep &= np.isin(self.split, list(splits))
        if kinds is not None:
            keep &= np.isin(self.prompt_kind, list(kinds))
        return np.flatnonzero(keep)

    @cached_property
    def image_digest(self) -> list[str]:
        """Each image's sha256: what a frozen encoder's feature cache is keyed by. Computed on
        first use only, so a trainable encoder's load never hashes the images."""
        return [hashlib.sha256(data).hexdigest() for data in self.image_bytes]


def load_shard_index(root: Path | str, splits: Sequence[str] | None = None) -> ShardIndex:
    """Read a dataset's shards (optionally only some splits) into a ``ShardIndex``."""
    dataset = LappDataset.open(root)
    wanted = sorted(set(np.concatenate(dataset.scene_splits.splits).tolist()) if splits is None else set(splits))

    scenes = dataset.scenes(wanted, ["scene_id", "split", "scene_json"])
    scene_ids = combined(scenes, "scene_id")
    scene_split = as_numpy(scenes, "split")

    images = dataset.images(wanted, ["scene_id", "image_id", "data", "width", "height", "depth", "segmentation",
                                     "intrinsics", "camera_to_base", "capture_joints"])
    image_index = KeyIndex(positions_in(images.column("scene_id"), scene_ids),
                           as_numpy(images, "image_id").astype(np.int64))
    states = dataset.states(wanted, ["scene_id", "state_id", "joints"])
    state_index = KeyIndex(positions_in(states.column("scene_id"), scene_ids),
                           as_numpy(states, "state_id").astype(np.int64))

    samples = dataset.samples(wanted, ["scene_id", "state_id", "image_id", "prompt", "prompt_kind", "n_conditioned",
                                       "allowed", "y", "y_l"])
    if not samples.num_rows:
        raise DatasetError(f"{dataset.root}: no samples in splits {wanted}")
    sample_scene = positions_in(samples.column("scene_id"), scene_ids)
    sample_state = state_index.rows(sample_scene, as_numpy(samples, "state_id").astype(np.int64))
    sample_image = image_index.rows(sample_scene, as_numpy(samples, "image_id").astype(np.int64))
    missing = np.flatnonzero((sample_state < 0) | (sample_image < 0))
    if len(missing):
        r = int(missing[0])
        raise DatasetError(f"{dataset.root}: sample of scene {samples.column('scene_id')[r].as_py()} refers to a "
                           f"missing state/image ({samples.column('state_id')[r].as_py()}, "
                           f"{samples.column('image_id')[r].as_py()})")
    prompt, prompts = codes(samples, "prompt")
    kind, kinds = codes(samples, "prompt_kind")
    scene_of_sample = np.asarray(scene_ids.to_pylist(), dtype=object)[sample_scene]
    image_scene = images.column("scene_id").to_pylist()
    return ShardIndex(
        root=dataset.root, manifest=dataset.manifest, image_scene=image_scene,
        image_bytes=images.column("data").to_pylist(), image_depth=images.column("depth").to_pylist(),
        image_segmentation=images.column("segmentation").to_pylist(),
        image_intrinsics=fixed_size_rows(images, "intrinsics").astype(np.float64),
        image_camera_to_base=nullable_fixed_size_rows(images, "camera_to_base")[1].reshape(-1, 4, 4),
        image_capture_joints=nullable_fixed_size_rows(images, "capture_joints")[1].astype(np.float32),
        image_size=np.stack([as_numpy(images, "width"), as_numpy(images, "height")], axis=1).astype(np.int64),
        joints=fixed_size_rows(states, "joints").astype(np.float32).reshape(-1, N_JOINTS), prompts=prompts,
        sample_state=sample_state, sample_image=sample_image, sample_prompt=prompt,
        y=as_numpy(samples, "y").astype(bool), y_l=as_numpy(samples, "y_l").astype(bool),
        n_conditioned=as_numpy(samples, "n_conditioned").astype(np.int8),
        sample_allowed=allowed_bits(samples),
        prompt_kind=np.asarray(kinds, dtype=object)[kind], split=scene_split[sample_scene],
        scene=scene_of_sample,
        scene_json=dict(zip(scene_ids.to_pylist(), as_numpy(scenes, "scene_json"))))


MAX_ALLOWED_BIT = 62
"""``sample_allowed`` holds object indices 0..62 (a scene has at most a handful of objects)."""


def allowed_bits(samples) -> np.ndarray:
    """Each sample's ``allowed`` list as one int64 of bits, without a Python object per row."""
    lengths, flat = list_column(samples, "allowed")
    flat = flat.astype(np.int64)
    if len(flat) and (flat.min() < 0 or flat.max() > MAX_ALLOWED_BIT):
        raise DatasetError(f"samples: allowed object index {int(flat.max())} outside 0..{MAX_ALLOWED_BIT}")
    bits = np.zeros(len(lengths), np.int64)
    np.bitwise_or.at(bits, np.repeat(np.arange(len(lengths)), lengths), np.left_shift(1, flat))
    return bits


__all__ = ["DatasetError", "ShardIndex", "load_shard_index"]
