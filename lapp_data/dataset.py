"""The one reader of a built dataset: a shard folder and its manifest.

``LappDataset.open(folder)`` reads ``manifest.json`` into a typed ``Manifest`` and checks
what a reader relies on, cheaply (no file is read beyond its Parquet footer): every listed
shard is there under its ``TABLE-NNNNN.parquet`` name, every shard index has all four tables,
each file's columns match the contract (``shard_schema``) and its row count the manifest's.
It then serves the tables by dataset split as Arrow tables; ``lapp_data.columns`` turns
their columns into numpy arrays without a Python object per row.

What it does not do is recompute the manifest's claims (checksums, counts, splits, labels):
that is ``lapp_data.validation`` (``python -m pipelines.validate``), run once per build.

Reading by split relies on the shard contract: shard ``k`` of every table holds the rows of
the scenes in ``scenes-k``, so a shard whose scenes are all in other splits is not read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lapp_data.cli import UserInputError, one_line
from lapp_data.columns import as_numpy, combined
from lapp_data.manifest import MANIFEST, Manifest, TableName
from lapp_data.scene import SceneSpec
from lapp_data.shard_schema import SCHEMAS, TABLES, check_schema
from lapp_data.specs import SpecError, read_json
from lapp_data.splits import DatasetSplit


class DatasetError(UserInputError, ValueError):
    """The shard directory is missing, incomplete or not a LAPP dataset."""


@dataclass(frozen=True)
class Shard:
    table: TableName
    index: int
    path: Path
    rows: int


@dataclass(frozen=True)
class SceneSplits:
    """Every scene's id and dataset split, per shard index."""

    ids: tuple[pa.Array, ...]
    splits: tuple[np.ndarray, ...]

    def wanted(self, index: int, splits: Sequence[str] | None) -> pa.Array:
        """The ids of shard ``index``'s scenes that are in ``splits`` (all of them for None)."""
        if splits is None:
            return self.ids[index]
        return self.ids[index].filter(pa.array(np.isin(self.splits[index], list(splits))))


class LappDataset:
    """An opened dataset folder (see the module docstring)."""

    def __init__(self, root: Path, manifest: Manifest, shards: dict[str, tuple[Shard, ...]]):
        self.root, self.manifest, self.shards = root, manifest, shards

    @classmethod
    def open(cls, root: Path | str) -> LappDataset:
        root = Path(root)
        manifest = read_manifest(root)
        shards = {name: tuple(_checked_shard(root, entry) for entry in manifest.shards_of(name)) for name in TABLES}
        indices = {name: [s.index for s in shards[name]] for name in TABLES}
        expected = list(range(len(shards["scenes"])))
        for name, found in indices.items():
            if found != expected:
                raise DatasetError(f"{root / MANIFEST}: {name} shards have indices {found}, expected {expected} "
                                   f"(shard k of every table holds the scenes of scenes-k)")
        return cls(root, manifest, shards)

    @cached_property
    def scene_splits(self) -> SceneSplits:
        tables = [read_shard(s, ["scene_id", "split"]) for s in self.shards["scenes"]]
        return SceneSplits(ids=tuple(combined(t, "scene_id") for t in tables),
                           splits=tuple(as_numpy(t, "split") for t in tables))

    def table(self, name: TableName, splits: Sequence[DatasetSplit] | None = None,
              columns: Sequence[str] | None = None) -> pa.Table:
        """Table ``name`` (all shards, in order), only the rows of scenes in ``splits`` when given."""
        columns = list(SCHEMAS[name].names if columns is None else columns)
        parts = []
        for shard in self.shards[name]:
            wanted = self.scene_splits.wanted(shard.index, splits)
            if splits is not None and not len(wanted):
                continue
            part = read_shard(shard, columns if "scene_id" in columns else ["scene_id", *columns])
            if splits is not None and len(wanted) < len(self.scene_splits.ids[shard.index]):
                part = part.filter(pc.is_in(part.column("scene_id"), value_set=wanted))
            parts.append(part.select(columns))
        if not parts:
            return SCHEMAS[name].empty_table().select(columns)
        return pa.concat_tables(parts)

    def scenes(self, splits: Sequence[DatasetSplit] | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        return self.table("scenes", splits, columns)

    def images(self, splits: Sequence[DatasetSplit] | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        return self.table("images", splits, columns)

    def states(self, splits: Sequence[DatasetSplit] | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        return self.table("states", splits, columns)

    def samples(self, splits: Sequence[DatasetSplit] | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        return self.table("samples", splits, columns)

    def scene_specs(self, splits: Sequence[DatasetSplit] | None = None) -> list[tuple[str, SceneSpec]]:
        """(scene_id, spec) of every scene in ``splits``, in table order."""
        table = self.scenes(splits, ["scene_id", "scene_json"])
        return [(sid, SceneSpec.from_json(text, f"{self.root.name}: scene {sid}"))
                for sid, text in zip(as_numpy(table, "scene_id"), as_numpy(table, "scene_json"))]

    @cached_property
    def shard_of_scene(self) -> dict[str, int]:
        """Each scene id's shard index."""
        return {sid: index for index, ids in enumerate(self.scene_splits.ids) for sid in ids.to_pylist()}

    def scene_image(self, scene_id: str) -> bytes | None:
        """The encoded first camera frame (lowest ``image_id``) of a scene, or None when it has none."""
        index = self.shard_of_scene.get(scene_id)
        if index is None:
            return None
        table = read_shard(self.shards["images"][index], ["image_id", "data"], filters=[("scene_id", "=", scene_id)])
        if not table.num_rows:
            return None
        return table.sort_by([("image_id", "ascending")]).column("data")[0].as_py()


def read_manifest(root: Path) -> Manifest:
    """A dataset folder's manifest, strictly typed (``DatasetError`` naming the field otherwise)."""
    path = root / MANIFEST
    if not path.exists():
        raise DatasetError(f"{path}: missing, so {root} is not a dataset folder (pipelines.build_shards writes "
                           f"{MANIFEST} beside the scenes-*, images-*, states-* and samples-*.parquet shards)")
    data = read_json(path, "the dataset manifest", error=DatasetError)  # size, nesting and digits bounded
    try:
        return Manifest.from_dict(data)
    except SpecError as exc:
        raise DatasetError(f"{path}: {exc}") from exc


def _checked_shard(root: Path, entry) -> Shard:
    path = root / entry.path
    if entry.index is None:
        raise DatasetError(f"{root / MANIFEST}: shard {entry.path!r}: expected a file {entry.table}-NNNNN.parquet "
                           f"inside the dataset folder")
    if not path.is_file():
        raise DatasetError(f"{path}: listed in the manifest but missing (run `dvc repro` or build_shards)")
    try:
        metadata = pq.read_metadata(path)
        schema = metadata.schema.to_arrow_schema()
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"{path}: unreadable Parquet shard ({one_line(exc)})") from exc
    check_schema(entry.table, schema, path)
    if metadata.num_rows != entry.rows:
        raise DatasetError(f"{path}: {metadata.num_rows} rows, {MANIFEST} says {entry.rows}")
    return Shard(entry.table, entry.index, path, entry.rows)


def read_shard(shard: Shard, columns: Sequence[str], filters=None) -> pa.Table:
    """Some columns of one shard (``DatasetError`` naming the file when it does not read)."""
    try:
        return pq.read_table(shard.path, columns=list(columns), filters=filters)
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"{shard.path}: unreadable Parquet shard ({one_line(exc)})") from exc


__all__ = ["DatasetError", "LappDataset", "SceneSplits", "Shard", "read_manifest", "read_shard"]
