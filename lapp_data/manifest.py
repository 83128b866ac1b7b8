"""The dataset card, ``manifest.json``, as typed data.

``lapp_data.shards.manifest`` writes the card as a plain dict (its JSON is unchanged, so a
rebuild stays byte-identical); ``Manifest.from_dict`` reads it back through the strict spec
reader, so a reader meets a wrong or missing field as one error naming it
(``manifest.shards[3].rows``) instead of as a ``KeyError`` later. ``lapp_data.validation``
goes further and recomputes every claim from the shards.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from lapp_data.shard_schema import SHARD_SCHEMA_VERSION
from lapp_data.shards import ShardConfig
from lapp_data.specs import SpecError, from_dict, to_dict
from lapp_data.splits import CategorySplit, DatasetSplit

MANIFEST = "manifest.json"
"""The card's file name inside a dataset folder."""
SHARD_NAME = re.compile(r"(?P<table>[a-z]+)-(?P<index>\d{5})\.parquet")
"""How build_shards names a shard: ``TABLE-NNNNN.parquet``, one of each table per index."""

TableName = Literal["scenes", "images", "states", "samples"]
"""The names of ``lapp_data.shard_schema.TABLES`` (a test keeps the two equal)."""


@dataclass(frozen=True)
class ShardEntry:
    table: TableName
    path: str
    """The file's name inside the dataset folder (``TABLE-NNNNN.parquet``)."""
    rows: int
    sha256: str

    @property
    def index(self) -> int | None:
        """The shard index its name carries, or None for a name build_shards does not write."""
        match = SHARD_NAME.fullmatch(self.path)
        return int(match["index"]) if match is not None and match["table"] == self.table else None


@dataclass(frozen=True)
class CollisionRates:
    y: float
    y_l: float
    states_touching_an_object: float


@dataclass(frozen=True)
class Counts:
    scenes: dict[DatasetSplit, int]
    states: dict[DatasetSplit, int]
    samples: dict[DatasetSplit, int]
    images: dict[DatasetSplit, int]
    rgbd_images: dict[DatasetSplit, int]
    """Images with depth and a known ``camera_to_base``: those whose depth can be placed in the base frame."""
    images_with_segmentation: dict[DatasetSplit, int]
    samples_by_n_conditioned: dict[DatasetSplit, dict[str, int]]
    samples_by_prompt_kind: dict[DatasetSplit, dict[str, int]]
    collision_rate: CollisionRates


@dataclass(frozen=True)
class CategoryCard:
    """One catalog category as the dataset's prompts were made with it."""

    split: CategorySplit
    synonyms: tuple[str, ...]
    descriptions: tuple[str, ...]
    palette: tuple[str, ...]


@dataclass(frozen=True)
class SkippedEpisode:
    episode: str
    """``folder/file.mcap``, relative to the input folders."""
    reason: str


@dataclass(frozen=True)
class Manifest:
    schema_version: int
    producer: dict[str, str]
    config: ShardConfig
    config_hash: str
    counts: Counts
    vocabulary: dict[str, CategoryCard]
    shards: tuple[ShardEntry, ...]
    skipped_episodes: tuple[SkippedEpisode, ...]
    episodes_without_camera_pose: tuple[str, ...]
    """``folder/file.mcap`` of the episodes whose camera pose is nominal (their images have no
    ``camera_to_base``): real recordings without a hand-eye calibration."""

    def __post_init__(self) -> None:
        check_schema_version(self.schema_version)
        if self.config_hash != self.config.hash():
            raise SpecError(f"config_hash: {self.config_hash!r} is not the hash of config ({self.config.hash()})")

    def shards_of(self, table: TableName) -> tuple[ShardEntry, ...]:
        """The table's shards in index order."""
        return tuple(sorted((s for s in self.shards if s.table == table), key=lambda s: (s.index is None, s.index)))

    @property
    def splits(self) -> tuple[DatasetSplit, ...]:
        """The dataset splits that hold at least one scene."""
        return tuple(split for split, n in self.counts.scenes.items() if n)

    def to_dict(self) -> dict:
        return to_dict(self)

    @staticmethod
    def from_dict(data: dict, source_name: str = "manifest") -> Manifest:
        if isinstance(data, dict) and "schema_version" in data:
            try:  # before the fields: another version's card differs in them, and its version is the news
                check_schema_version(data["schema_version"])
            except SpecError as exc:
                raise SpecError(f"{source_name}.{exc}") from None
        return from_dict(Manifest, data, source_name)


def check_schema_version(version: object) -> None:
    """Refuse a dataset of another shard schema, saying how to get one this code reads."""
    if version != SHARD_SCHEMA_VERSION:
        raise SpecError(f"schema_version: the dataset was built by schema {version!r}, this code reads schema "
                        f"{SHARD_SCHEMA_VERSION}; rebuild it with python -m pipelines.build_shards")


__all__ = [
    "MANIFEST",
    "SHARD_NAME",
    "CategoryCard",
    "CollisionRates",
    "Counts",
    "Manifest",
    "ShardEntry",
    "SkippedEpisode",
    "TableName",
    "check_schema_version",
]
