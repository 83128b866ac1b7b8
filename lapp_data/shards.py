"""Episodes -> Parquet shards + manifest: the training tables of a LAPP dataset.

One episode becomes rows of the four tables (``shard_schema``). Everything derived here is
a pure function of the episodes and the config: the split of each scene comes from a hash
of its id (or from the held-out split it was rendered for), and its prompts from a
generator seeded by that id, so rebuilding gives byte-identical tables.

Columns are assembled as numpy arrays and turned into Arrow arrays in one step per shard;
building rows in Python would be two orders of magnitude slower at paper scale.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lapp_data.bounds import MAX_SCENES
from lapp_data.episode import Episode, EpisodeImage
from lapp_data.image_codec import encode_depth_png
from lapp_data.language import Vocabulary, collision_labels
from lapp_data.prompts import Prompt, PromptConfig, augmented_prompts, evaluation_prompts, training_prompts
from lapp_data.scene import SceneSource
from lapp_data.shard_schema import (
    DEPTH_UNITS_M,
    ENCODED_COLUMNS,
    N_JOINTS,
    ROW_GROUP_ROWS,
    SCHEMAS,
    SHARD_SCHEMA_VERSION,
)
from lapp_data.splits import EVAL_SPLITS, HELD_OUT_SPLITS, DatasetSplit, RenderSplit

CAMERA_POSE_SOURCE = "camera_pose_source"
"""The producer-metadata key of a real episode that says where its camera pose came from."""
NOMINAL_CAMERA_POSE = "nominal"
"""Its value when the pose is the rig's nominal one, not measured: such frames get no ``camera_to_base``
(a model that places depth points in the base frame must not trust it). Sim episodes lack the key: their
pose is exact."""


@dataclass(frozen=True)
class SplitConfig:
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    salt: str = "lapp-split-v1"
    """Changing the salt reshuffles which scenes land in which split."""


@dataclass(frozen=True)
class ShardConfig:
    scenes_per_shard: int = 500
    seed: int = 0
    """Seeds prompt sampling (together with each scene id)."""
    prompts: PromptConfig = field(default_factory=PromptConfig)
    splits: SplitConfig = field(default_factory=SplitConfig)
    compression: str = "zstd"
    """A Parquet codec pyarrow has here (zstd, snappy, gzip, brotli, lz4, none)."""

    def __post_init__(self) -> None:
        if self.scenes_per_shard < 1:
            raise ValueError(f"scenes_per_shard must be >= 1, got {self.scenes_per_shard}")
        MAX_SCENES.check(self.scenes_per_shard, "scenes_per_shard", ValueError)
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        try:  # checked before any episode is read, not when the first shard is written
            known = self.compression == "none" or pa.Codec.is_available(self.compression)
        except ValueError:
            known = False
        if not known:
            raise ValueError(f"compression {self.compression!r} is not a Parquet codec pyarrow has here "
                             f"(zstd, snappy, gzip, brotli, lz4, none)")

    def to_dict(self) -> dict:
        return asdict(self)

    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _unit_hash(text: str) -> float:
    return int(hashlib.sha256(text.encode()).hexdigest()[:12], 16) / float(16**12)


def assign_split(scene_id: str, render_split: RenderSplit, source: SceneSource, config: SplitConfig,
                 chosen: DatasetSplit | None = None) -> DatasetSplit:
    """The dataset split of a scene: held-out renders keep theirs, a split its recorder chose
    (``SceneSpec.dataset_split``) is kept, the rest split by hash."""
    prefix = {"sim": "", "twin": "twin_", "real": "real_"}[source]
    if render_split in HELD_OUT_SPLITS:
        if chosen is not None and chosen != HELD_OUT_SPLITS[render_split]:
            raise ValueError(f"scene {scene_id}: dataset_split {chosen!r}, but a {render_split!r} render belongs "
                             f"to {HELD_OUT_SPLITS[render_split]!r}")
        return HELD_OUT_SPLITS[render_split]
    if chosen is not None:
        allowed = tuple(prefix + base for base in ("train", "val", "test"))
        if chosen not in allowed:
            raise ValueError(f"scene {scene_id}: dataset_split {chosen!r} is not one of a {source} scene's splits "
                             f"({', '.join(allowed)})")
        return chosen
    u = _unit_hash(f"{config.salt}:{scene_id}")
    base = "test" if u < config.test_fraction else "val" if u < config.test_fraction + config.val_fraction else "train"
    return prefix + base


@dataclass
class SceneRows:
    """One scene's rows for every table, as column arrays."""

    scene_id: str
    split: DatasetSplit
    scenes: dict
    images: dict
    states: dict
    samples: dict
    n_samples: int
    camera_pose_known: bool


def scene_prompts(episode: Episode, split: DatasetSplit, vocab: Vocabulary, config: ShardConfig,
                  scene_id: str) -> list[Prompt]:
    spec = episode.scene
    categories = [o.category for o in spec.objects]
    colours = [o.colour for o in spec.objects]
    rng = np.random.default_rng([config.seed, zlib.crc32(scene_id.encode())])
    prompts = training_prompts(categories, colours, vocab, rng, config.prompts)
    if split in EVAL_SPLITS:
        prompts += evaluation_prompts(categories, colours, vocab, rng, config.prompts)
    else:
        prompts += augmented_prompts(categories, colours, vocab, rng, config.prompts)
    return prompts


def episode_rows(episode: Episode, scene_id: str, episode_name: str, vocab: Vocabulary,
                 config: ShardConfig) -> SceneRows:
    spec = episode.scene
    split = assign_split(scene_id, spec.render_split, spec.source, config.splits, spec.dataset_split)
    n_states, n_obj = episode.object_collision.shape
    n_images = len(episode.images)
    prompts = scene_prompts(episode, split, vocab, config, scene_id)

    scenes = {"scene_id": [scene_id], "split": [split], "source": [spec.source], "seed": [spec.seed],
              "n_objects": [n_obj], "categories": [[o.category for o in spec.objects]],
              "colours": [[o.colour for o in spec.objects]], "instances": [[o.instance for o in spec.objects]],
              "scene_json": [spec.to_json()], "episode": [episode_name], "episode_sha256": [episode.sha256]}
    camera_pose_known = episode.producer.get(CAMERA_POSE_SOURCE) != NOMINAL_CAMERA_POSE
    images = image_columns(episode.images, scene_id, camera_pose_known)
    states = {"state_id": np.arange(n_states, dtype=np.int32),
              "joints": episode.joints.astype(np.float32).reshape(-1),
              "object_collision": episode.object_collision.reshape(-1),
              "object_distance": episode.object_distance.astype(np.float32).reshape(-1),
              "n_objects": n_obj, "table_collision": episode.table_collision,
              "table_distance": episode.table_distance.astype(np.float32)}

    n_prompts = len(prompts)
    state_ids = np.tile(np.arange(n_states, dtype=np.int32), n_prompts)
    prompt_index = np.repeat(np.arange(n_prompts), n_states)
    y = np.empty(n_states * n_prompts, dtype=bool)
    y_l = np.empty_like(y)
    for k, prompt in enumerate(prompts):
        y[k * n_states:(k + 1) * n_states], y_l[k * n_states:(k + 1) * n_states] = collision_labels(
            episode.object_collision, episode.table_collision, prompt.allowed)
    samples = {"state_id": state_ids, "image_id": ((state_ids + prompt_index) % max(n_images, 1)).astype(np.int32),
               "prompts": prompts, "y": y, "y_l": y_l}
    return SceneRows(scene_id, split, scenes, images, states, samples, n_states * n_prompts, camera_pose_known)


def image_columns(images: Sequence[EpisodeImage], scene_id: str, camera_pose_known: bool) -> dict[str, list]:
    """One scene's ``images`` rows (``shard_schema``), column by column; None where a value is null."""
    def png(pixels: np.ndarray | None) -> bytes | None:
        return None if pixels is None else encode_depth_png(pixels)

    return {"scene_id": [scene_id] * len(images), "image_id": [im.frame_index for im in images],
            "format": [im.format for im in images], "width": [im.camera.width for im in images],
            "height": [im.camera.height for im in images], "data": [im.data for im in images],
            "depth": [png(im.depth_mm) for im in images],
            "depth_units": [None if im.depth_mm is None else DEPTH_UNITS_M for im in images],
            "segmentation": [png(im.segmentation) for im in images],
            "intrinsics": [[im.camera.fx, im.camera.fy, im.camera.cx, im.camera.cy] for im in images],
            "camera_to_base": [im.camera.pose.matrix().reshape(-1).tolist() if camera_pose_known else None
                               for im in images],
            "capture_joints": [None if im.capture_joints is None else im.capture_joints.tolist() for im in images],
            "capture_time_offset_ns": [im.capture_time_offset_ns for im in images]}


def _list_array(values: np.ndarray, lengths: np.ndarray, value_type: pa.DataType) -> pa.Array:
    offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values, type=value_type))


def _repeat_per_row(values: list, counts: Sequence[int], value_type: pa.DataType) -> pa.Array:
    """``values[i]`` repeated ``counts[i]`` times, as one Arrow array.

    Strings and lists repeat per state (scene ids) and per sample (prompt text, kind and
    allowed set): converting each Python value once and letting Arrow ``take`` copy it is
    far cheaper than converting every repetition.
    """
    return pa.array(values, type=value_type).take(pa.array(np.repeat(np.arange(len(values)), counts)))


def _states_table(rows: Sequence[SceneRows]) -> pa.Table:
    n_states = [len(r.states["state_id"]) for r in rows]
    n_obj = np.repeat([r.states["n_objects"] for r in rows], n_states).astype(np.int32)
    cat = lambda key: np.concatenate([r.states[key] for r in rows])  # noqa: E731
    joints = pa.FixedSizeListArray.from_arrays(pa.array(cat("joints"), type=pa.float32()), N_JOINTS)
    columns = {
        "scene_id": _repeat_per_row([r.scene_id for r in rows], n_states, pa.string()),
        "state_id": pa.array(cat("state_id"), type=pa.int32()),
        "joints": joints,
        "object_collision": _list_array(cat("object_collision"), n_obj, pa.bool_()),
        "object_distance": _list_array(cat("object_distance"), n_obj, pa.float32()),
        "table_collision": pa.array(cat("table_collision"), type=pa.bool_()),
        "table_distance": pa.array(cat("table_distance"), type=pa.float32(), from_pandas=True),
    }
    return pa.table(columns, schema=SCHEMAS["states"])


def _samples_table(rows: Sequence[SceneRows]) -> pa.Table:
    # Samples are contiguous blocks of one prompt (a scene's states in order), so every
    # per-prompt column is that prompt's value repeated over the scene's states.
    prompts = [p for r in rows for p in r.samples["prompts"]]
    block = [len(r.states["state_id"]) for r in rows for _ in r.samples["prompts"]]
    cat = lambda key: np.concatenate([r.samples[key] for r in rows])  # noqa: E731
    columns = {
        "scene_id": _repeat_per_row([r.scene_id for r in rows], [r.n_samples for r in rows], pa.string()),
        "state_id": pa.array(cat("state_id"), type=pa.int32()),
        "image_id": pa.array(cat("image_id"), type=pa.int32()),
        "prompt": _repeat_per_row([p.text for p in prompts], block, pa.string()),
        "prompt_kind": _repeat_per_row([p.kind for p in prompts], block, pa.string()),
        "allowed": _repeat_per_row([p.allowed for p in prompts], block, pa.list_(pa.int32())),
        "n_conditioned": pa.array(np.repeat([p.n_conditioned for p in prompts], block).astype(np.int8)),
        "y": pa.array(cat("y"), type=pa.bool_()),
        "y_l": pa.array(cat("y_l"), type=pa.bool_()),
    }
    return pa.table(columns, schema=SCHEMAS["samples"])


def _plain_table(name: str, rows: Sequence[SceneRows]) -> pa.Table:
    schema = SCHEMAS[name]
    columns = {f.name: [v for r in rows for v in getattr(r, name)[f.name]] for f in schema}
    return pa.table({f.name: pa.array(columns[f.name], type=f.type) for f in schema}, schema=schema)


def shard_tables(rows: Sequence[SceneRows]) -> dict[str, pa.Table]:
    return {"scenes": _plain_table("scenes", rows), "images": _plain_table("images", rows),
            "states": _states_table(rows), "samples": _samples_table(rows)}


def write_table(table: pa.Table, path: Path, name: str, compression: str) -> None:
    """Write one shard file; the caller places it atomically (the whole build is staged)."""
    encoded = [c for c in table.column_names if c in ENCODED_COLUMNS] if name == "images" else []
    pq.write_table(table, path, compression={c: "none" if c in encoded else compression for c in table.column_names},
                   use_dictionary=[c for c in table.column_names if c not in encoded],
                   row_group_size=ROW_GROUP_ROWS[name], write_statistics=True)


@dataclass
class DatasetStats:
    """Running counts for the manifest."""

    scenes: dict = field(default_factory=dict)
    states: dict = field(default_factory=dict)
    samples: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    rgbd_images: dict = field(default_factory=dict)
    """Images with depth and a known camera_to_base: what a model that lifts depth to the base frame can use."""
    images_with_segmentation: dict = field(default_factory=dict)
    episodes_without_camera_pose: list = field(default_factory=list)
    """``folder/file.mcap`` of every episode whose camera pose is nominal, in build order."""
    by_n_conditioned: dict = field(default_factory=dict)
    by_prompt_kind: dict = field(default_factory=dict)
    y: int = 0
    y_l: int = 0
    state_object_contact: int = 0

    def add(self, rows: SceneRows) -> None:
        split = rows.split
        self.scenes[split] = self.scenes.get(split, 0) + 1
        n_states = len(rows.states["state_id"])
        self.states[split] = self.states.get(split, 0) + n_states
        self.samples[split] = self.samples.get(split, 0) + rows.n_samples
        images = rows.images
        with_depth = sum(d is not None for d in images["depth"])
        for counts, n in ((self.images, len(images["image_id"])),
                          (self.rgbd_images, with_depth if rows.camera_pose_known else 0),
                          (self.images_with_segmentation, sum(m is not None for m in images["segmentation"]))):
            counts[split] = counts.get(split, 0) + n
        if not rows.camera_pose_known:
            self.episodes_without_camera_pose.append(rows.scenes["episode"][0])
        counts = self.by_n_conditioned.setdefault(split, {})
        kinds = self.by_prompt_kind.setdefault(split, {})
        for prompt in rows.samples["prompts"]:
            counts[str(prompt.n_conditioned)] = counts.get(str(prompt.n_conditioned), 0) + n_states
            kinds[prompt.kind] = kinds.get(prompt.kind, 0) + n_states
        self.y += int(rows.samples["y"].sum())
        self.y_l += int(rows.samples["y_l"].sum())
        n_obj = rows.states["n_objects"]
        contact = rows.states["object_collision"].reshape(n_states, n_obj) if n_obj else np.zeros((n_states, 0), bool)
        self.state_object_contact += int(contact.any(axis=1).sum())

    def to_dict(self) -> dict:
        total_samples = sum(self.samples.values())
        total_states = sum(self.states.values())
        return {"scenes": self.scenes, "states": self.states, "samples": self.samples, "images": self.images,
                "rgbd_images": self.rgbd_images, "images_with_segmentation": self.images_with_segmentation,
                "samples_by_n_conditioned": self.by_n_conditioned, "samples_by_prompt_kind": self.by_prompt_kind,
                "collision_rate": {"y": self.y / max(total_samples, 1), "y_l": self.y_l / max(total_samples, 1),
                                   "states_touching_an_object": self.state_object_contact / max(total_states, 1)}}


def manifest(config: ShardConfig, stats: DatasetStats, shards: list[dict], vocabulary: dict, producer: dict,
             skipped: Iterable[dict]) -> dict:
    """The dataset card. Nothing in it depends on the run (no timestamps, no host paths: skip
    reasons name episodes as ``folder/file.mcap``), so rebuilding gives a byte-identical file."""
    return {"schema_version": SHARD_SCHEMA_VERSION, "producer": producer, "config": config.to_dict(),
            "config_hash": config.hash(), "counts": stats.to_dict(), "vocabulary": vocabulary, "shards": shards,
            "skipped_episodes": list(skipped), "episodes_without_camera_pose": list(stats.episodes_without_camera_pose)}
