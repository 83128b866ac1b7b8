"""The scenes, images and states rows: each checked, then indexed for the samples to join.

Scenes are checked one row at a time against their own ``scene_json`` and their split is
recomputed (``assign_split``); images must decode as their format says, with their depth,
segmentation and camera checked by ``image_channels``; states must hold one collision flag and
distance per scene object. What comes back (``Scenes``, ``Images``, ``States``) is what the
samples checks look their rows up in and the counts recount.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lapp_data import columns
from lapp_data.episode.schema import IMAGE_FORMATS
from lapp_data.manifest import MANIFEST
from lapp_data.scene import SceneSpec
from lapp_data.shards import ShardConfig, assign_split
from lapp_data.specs import SpecError
from lapp_data.validation.image_channels import ImageChannels, check_image_channels
from lapp_data.validation.manifest_checks import Shard
from lapp_data.validation.report import ValidationReport
from lapp_data.validation.shard_files import read_checked

PIL_FORMAT = {"png": "PNG", "jpeg": "JPEG"}
"""An image row's ``format`` -> the format PIL must recognise in its bytes."""


def _row_locations(shard_sizes: list[tuple[str, int]]) -> Callable[[int], str]:
    """Global row -> "SHARD row R", for a table read as the concatenation of its shards."""
    starts = columns.offsets(np.array([n for _, n in shard_sizes], dtype=np.int64))

    def location(i: int) -> str:
        k = int(np.searchsorted(starts, i, side="right")) - 1
        return f"{shard_sizes[k][0]} row {i - starts[k]}"

    return location


# ----------------------------------------------------------------------------- scenes


@dataclass
class Scenes:
    ids: pa.Array
    split_code: np.ndarray
    split_names: list[str]
    n_objects: np.ndarray
    lists_agree: np.ndarray
    """Per scene: categories, colours and instances have n_objects entries (else reported)."""
    shard: np.ndarray
    categories: list[list[str]]
    colours: list[list[str]]
    episodes: list[str]

    def index_of(self, table: pa.Table, shard: Shard, report: ValidationReport) -> np.ndarray:
        """Each row's scene (index into the scenes), -1 (reported) for a scene id the scenes table lacks."""
        scene_ids = columns.combined(table, "scene_id")
        index = pc.index_in(scene_ids, value_set=self.ids).fill_null(-1).to_numpy(zero_copy_only=False)
        index = index.astype(np.int64)
        report.error_rows(np.flatnonzero(index < 0), lambda r: f"{shard.name} row {r}: scene_id "
                                                                f"{scene_ids[r].as_py()!r} not in the scenes table")
        elsewhere = np.flatnonzero((index >= 0) & (self.shard[np.maximum(index, 0)] != shard.index))
        report.error_rows(elsewhere, lambda r: f"{shard.name} row {r}: scene {scene_ids[r].as_py()!r} is in "
                                               f"scenes-{self.shard[index[r]]:05d}.parquet, not in this shard index")
        return index


def _lists_agree(row: dict) -> bool:
    return len(row["categories"]) == len(row["colours"]) == len(row["instances"]) == row["n_objects"]


def _scene_problems(row: dict, config: ShardConfig | None) -> list[str]:
    """What is wrong with one scenes row: its columns against its scene_json, and its split."""
    if not _lists_agree(row):
        return [(f"categories/colours/instances lengths {len(row['categories'])}/{len(row['colours'])}/"
                 f"{len(row['instances'])} but n_objects {row['n_objects']}")]
    try:
        spec = SceneSpec.from_json(row["scene_json"], "scene_json")
    except SpecError as exc:
        return [str(exc)]
    derived = {"source": spec.source, "seed": spec.seed, "n_objects": len(spec.objects),
               "categories": [o.category for o in spec.objects], "colours": [o.colour for o in spec.objects],
               "instances": [o.instance for o in spec.objects]}
    problems = [f"{key} {row[key]!r}, scene_json says {value!r}" for key, value in derived.items() if row[key] != value]
    if PurePosixPath(row["episode"]).stem != row["scene_id"]:
        problems.append(f"episode {row['episode']!r} is not the scene's episode ({row['scene_id']}.mcap)")
    if config is not None:
        try:
            split = assign_split(row["scene_id"], spec.render_split, spec.source, config.splits, spec.dataset_split)
        except ValueError as exc:
            return [str(exc)]
        if row["split"] != split:
            problems.append(f"split {row['split']!r}, recomputed {split!r} from the scene id, render split "
                            f"{spec.render_split!r} and {MANIFEST} config.splits")
    return problems


def read_scenes(shards: list[Shard], config: ShardConfig | None, report: ValidationReport) -> Scenes | None:
    rows, first_seen, shard_of = [], {}, []
    for shard in shards:
        table = read_checked(shard, report)
        if table is None:
            return None
        for r, row in enumerate(table.to_pylist()):
            sid = row["scene_id"]
            if sid in first_seen:
                report.error(f"{shard.name} row {r}: scene_id {sid!r} appears twice (also {first_seen[sid]})")
                continue
            first_seen[sid] = f"{shard.name} row {r}"
            for problem in _scene_problems(row, config):
                report.error(f"{shard.name} row {r}: scene {sid}: {problem}")
            rows.append(row)
            shard_of.append(shard.index)
    split_names = sorted({row["split"] for row in rows})
    code = {name: i for i, name in enumerate(split_names)}
    return Scenes(ids=pa.array([row["scene_id"] for row in rows], type=pa.string()),
                   split_code=np.array([code[row["split"]] for row in rows], dtype=np.int64),
                   split_names=split_names, n_objects=np.array([row["n_objects"] for row in rows], dtype=np.int64),
                   lists_agree=np.array([_lists_agree(row) for row in rows], dtype=bool),
                   shard=np.array(shard_of, dtype=np.int64), categories=[row["categories"] for row in rows],
                   colours=[row["colours"] for row in rows], episodes=[row["episode"] for row in rows])


# ----------------------------------------------------------------------------- images


def _image_problem(data: bytes, fmt: str) -> str | None:
    """Why an image row would not decode as its format says (training decodes every one), or None.

    The width / height columns are the camera's; test episodes pair small images with a
    full-size camera, so the decoded size is not compared with them.
    """
    from PIL import Image, UnidentifiedImageError  # heavy: PIL, only when image rows are checked

    if fmt not in IMAGE_FORMATS:
        return f"format {fmt!r} is not one of {', '.join(IMAGE_FORMATS)}"
    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.format != PIL_FORMAT[fmt]:
                return f"format {fmt!r} but the data is {image.format}"
            image.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        return f"data does not decode ({exc})"
    return None


@dataclass
class Images:
    index: columns.KeyIndex
    """Rows by (scene, image_id), for the samples to join."""
    scene: np.ndarray
    """Each row's scene (index into the scenes), -1 where unknown."""
    channels: ImageChannels


def _image_keys(shard: Shard, table: pa.Table, scenes: Scenes, report: ValidationReport) -> tuple[np.ndarray, ...]:
    """One images shard's (scene, image_id) per row, its bytes checked to decode."""
    scene = scenes.index_of(table, shard, report)
    ids = columns.as_numpy(table, "image_id").astype(np.int64)
    report.error_rows(np.flatnonzero(ids < 0), lambda r: f"{shard.name} row {r}: image_id {ids[r]} < 0")
    for r, (data, fmt) in enumerate(zip(columns.combined(table, "data"), columns.combined(table, "format"))):
        problem = _image_problem(data.as_py(), fmt.as_py())
        if problem:
            report.error(f"{shard.name} row {r}: {problem}")
    return scene, ids


def read_images(shards: list[Shard], scenes: Scenes, report: ValidationReport) -> Images | None:
    scene_parts, id_parts, channel_parts, sizes = [], [], [], []
    for shard in shards:
        table = read_checked(shard, report)
        if table is None:
            return None
        scene, ids = _image_keys(shard, table, scenes, report)
        scene_parts.append(scene)
        id_parts.append(ids)
        channel_parts.append(check_image_channels(shard, table, scene, scenes.n_objects, report))
        sizes.append((shard.name, len(ids)))
    scene = np.concatenate(scene_parts)
    index = columns.KeyIndex(scene, np.concatenate(id_parts))
    location = _row_locations(sizes)
    report.error_rows(index.duplicates(), lambda i: f"{location(i)}: (scene_id, image_id) appears twice in the "
                                                    f"images table")
    channels = ImageChannels(**{key: np.concatenate([getattr(c, key) for c in channel_parts])
                                for key in ImageChannels.__dataclass_fields__})
    return Images(index=index, scene=scene, channels=channels)


# ----------------------------------------------------------------------------- states


@dataclass
class States:
    index: columns.KeyIndex
    scene: np.ndarray
    flags: np.ndarray
    """Every state's object_collision values, flat; state ``i``'s run starts at ``offsets[i]``."""
    offsets: np.ndarray
    n_flags: np.ndarray
    hits: np.ndarray
    """How many objects each state touches."""
    table_collision: np.ndarray


def _state_columns(shard: Shard, table: pa.Table, scenes: Scenes, report: ValidationReport) -> dict[str, np.ndarray]:
    """One states shard's columns the labels need, its rows checked against their scenes."""
    scene = scenes.index_of(table, shard, report)
    n_flags, flags = columns.list_column(table, "object_collision")
    n_dist, _ = columns.list_column(table, "object_distance")
    n_obj = np.where(scene >= 0, scenes.n_objects[np.maximum(scene, 0)], n_flags)
    report.error_rows(np.flatnonzero((n_flags != n_obj) | (n_dist != n_obj)),
                      lambda r: f"{shard.name} row {r}: object_collision/object_distance length "
                                f"{n_flags[r]}/{n_dist[r]}, scene has {n_obj[r]} objects")
    joints = columns.fixed_size_rows(table, "joints")
    report.error_rows(np.flatnonzero(~np.isfinite(joints).all(axis=1)),
                      lambda r: f"{shard.name} row {r}: joints not finite: {joints[r].tolist()}")
    state = columns.as_numpy(table, "state_id").astype(np.int64)
    report.error_rows(np.flatnonzero(state < 0), lambda r: f"{shard.name} row {r}: state_id {state[r]} < 0")
    return {"scene": scene, "state": state, "n_flags": n_flags, "flags": flags.astype(bool),
            "table": columns.as_numpy(table, "table_collision").astype(bool)}


def read_states(shards: list[Shard], scenes: Scenes, report: ValidationReport) -> States | None:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("scene", "state", "n_flags", "flags", "table")}
    sizes = []
    for shard in shards:
        table = read_checked(shard, report)
        if table is None:
            return None
        for key, value in _state_columns(shard, table, scenes, report).items():
            parts[key].append(value)
        sizes.append((shard.name, table.num_rows))
    joined = {key: np.concatenate(value) for key, value in parts.items()}
    index = columns.KeyIndex(joined["scene"], joined["state"])
    location = _row_locations(sizes)
    report.error_rows(index.duplicates(), lambda i: f"{location(i)}: (scene_id, state_id) appears twice in the "
                                                    f"states table")
    n_flags = joined["n_flags"]
    owner = np.repeat(np.arange(len(n_flags)), n_flags)
    hits = np.bincount(owner, weights=joined["flags"], minlength=len(n_flags)).astype(np.int64)
    return States(index=index, scene=joined["scene"], flags=joined["flags"], offsets=columns.offsets(n_flags)[:-1],
                   n_flags=n_flags, hits=hits, table_collision=joined["table"])
