"""Every count the manifest claims, recounted from the rows and compared leaf by leaf.

``Tally`` accumulates scenes, states, images (with depth and pose, with segmentation) and
samples per split, per ``n_conditioned`` and per prompt kind, and the collision rates, in the
shape of the manifest's ``counts``; ``compare`` reports each leaf where the manifest and the
recount differ. ``episodes_without_camera_pose`` and the depth statistics are recomputed from
the images rows as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lapp_data.manifest import MANIFEST
from lapp_data.validation.manifest_checks import ABSENT
from lapp_data.validation.report import ValidationReport, type_name
from lapp_data.validation.rows import Images, Scenes, States

COUNT_FIELDS = ("scenes", "states", "samples", "images", "rgbd_images", "images_with_segmentation",
                "samples_by_n_conditioned", "samples_by_prompt_kind", "collision_rate")
"""The manifest's ``counts`` fields, all of which are recounted from the shards."""
RATE_RELATIVE_TOLERANCE = 1e-9
"""Rates are written as exact float quotients; this only absorbs a re-serialised manifest."""
N_CONDITIONED_MIN, N_CONDITIONED_SPAN = -128, 256
"""``n_conditioned`` is an int8 column: every value it can hold, for counting by bincount."""


@dataclass
class Tally:
    """The counts the manifest claims, recounted from the rows."""

    scenes: np.ndarray
    states: np.ndarray
    samples: np.ndarray
    images: np.ndarray
    rgbd_images: np.ndarray
    images_with_segmentation: np.ndarray
    touching: int
    by_n: dict = field(default_factory=dict)
    by_kind: dict = field(default_factory=dict)
    y: int = 0
    y_l: int = 0
    complete: bool = True
    """False when a samples shard could not be read: the counts are then not compared."""

    @staticmethod
    def start(scenes: Scenes, images: Images, states: States) -> Tally:
        n_splits = len(scenes.split_names)
        known = states.scene >= 0
        image_known = images.scene >= 0
        image_split = scenes.split_code[images.scene[image_known]]
        channels = images.channels

        def images_where(flags: np.ndarray) -> np.ndarray:
            return np.bincount(image_split, weights=flags[image_known], minlength=n_splits).astype(np.int64)

        return Tally(scenes=np.bincount(scenes.split_code, minlength=n_splits),
                      states=np.bincount(scenes.split_code[states.scene[known]], minlength=n_splits),
                      samples=np.zeros(n_splits, dtype=np.int64),
                      images=np.bincount(image_split, minlength=n_splits),
                      rgbd_images=images_where(channels.has_depth & channels.pose_known),
                      images_with_segmentation=images_where(channels.has_segmentation),
                      touching=int((states.hits[known] > 0).sum()))

    def add(self, split: np.ndarray, n_conditioned: np.ndarray, kind: np.ndarray, kind_names: list[str],
            y: np.ndarray, y_l: np.ndarray) -> None:
        n_splits = len(self.samples)
        self.samples += np.bincount(split, minlength=n_splits)
        self.y += int(y.sum())
        self.y_l += int(y_l.sum())
        if not len(split):
            return
        n_values = np.arange(N_CONDITIONED_MIN, N_CONDITIONED_MIN + N_CONDITIONED_SPAN)
        for counts, codes, names in ((self.by_n, n_conditioned - N_CONDITIONED_MIN, [str(v) for v in n_values]),
                                     (self.by_kind, kind, kind_names)):
            # one bincount over (split, value) pairs; np.unique(axis=1) is ~20x slower on a million rows
            table = np.bincount(split * len(names) + codes, minlength=n_splits * len(names)).reshape(n_splits, -1)
            for s, v in zip(*np.nonzero(table)):
                counts[(int(s), names[v])] = counts.get((int(s), names[v]), 0) + int(table[s, v])

    def to_dict(self, split_names: list[str]) -> dict:
        """The same shape as the manifest's ``counts`` (``DatasetStats.to_dict``)."""
        def nested(counts: dict) -> dict:
            out = {name: {} for name in split_names}
            for (s, key), c in sorted(counts.items(), key=lambda kv: (kv[0][0], _natural(kv[0][1]))):
                out[split_names[s]][key] = c
            return out

        total_samples, total_states = int(self.samples.sum()), int(self.states.sum())

        def per_split(counts: np.ndarray) -> dict:
            return dict(zip(split_names, map(int, counts)))

        return {"scenes": per_split(self.scenes), "states": per_split(self.states), "samples": per_split(self.samples),
                "images": per_split(self.images), "rgbd_images": per_split(self.rgbd_images),
                "images_with_segmentation": per_split(self.images_with_segmentation),
                "samples_by_n_conditioned": nested(self.by_n), "samples_by_prompt_kind": nested(self.by_kind),
                "collision_rate": {"y": self.y / max(total_samples, 1), "y_l": self.y_l / max(total_samples, 1),
                                   "states_touching_an_object": self.touching / max(total_states, 1)}}


def _natural(key: str) -> tuple:
    return (0, int(key), "") if key.lstrip("-").isdigit() else (1, 0, key)


def _describe(value: object) -> str:
    return "absent" if value is ABSENT else repr(value)


def _same_number(claimed: object, actual: float) -> bool:
    if isinstance(claimed, bool) or not isinstance(claimed, (int, float)):
        return False
    if isinstance(actual, float):
        return math.isclose(claimed, actual, rel_tol=RATE_RELATIVE_TOLERANCE, abs_tol=1e-12)
    return claimed == actual


def compare(claimed: object, actual: object, where: str, report: ValidationReport) -> None:
    """Report every leaf where the manifest differs from the recount; a zero count equals an absent one."""
    if isinstance(actual, dict) or (actual is ABSENT and isinstance(claimed, dict)):
        actual = {} if actual is ABSENT else actual
        claimed = {} if claimed is ABSENT else claimed
        if not isinstance(claimed, dict):
            report.error(f"{MANIFEST}: {where}: a {type_name(claimed)}, expected an object like {actual}")
            return
        for key in sorted(set(claimed) | set(actual), key=_natural):
            compare(claimed.get(key, ABSENT), actual.get(key, ABSENT), f"{where}.{key}", report)
        return
    actual = 0 if actual is ABSENT else actual  # nothing recounted under a key is a count of 0
    if claimed is ABSENT and actual == 0:
        return
    if claimed is ABSENT or not _same_number(claimed, actual):
        report.error(f"{MANIFEST}: {where}: {_describe(claimed)}, the shards give {_describe(actual)}")


def claimed_counts(card: dict, report: ValidationReport) -> dict | None:
    """The manifest's ``counts``, with every field the recount compares present (else reported)."""
    claimed = card.get("counts", ABSENT)
    if not isinstance(claimed, dict):
        report.error(f"{MANIFEST}: counts: {'missing' if claimed is ABSENT else 'a ' + type_name(claimed)}, "
                     f"expected an object with {', '.join(COUNT_FIELDS)}")
        return None
    for key in COUNT_FIELDS:
        if key not in claimed:
            report.error(f"{MANIFEST}: counts.{key}: missing")
    return claimed


def depth_valid_fraction(scenes: Scenes, images: Images) -> dict:
    """Per split: how many images have decodable depth and the min / mean share of their pixels with a reading."""
    fraction = images.channels.valid_fraction
    out = {}
    for code, name in enumerate(scenes.split_names):
        values = fraction[(images.scene >= 0) & (scenes.split_code[np.maximum(images.scene, 0)] == code)]
        values = values[~np.isnan(values)]
        out[name] = {"images": len(values), "min": float(values.min()) if len(values) else None,
                     "mean": float(values.mean()) if len(values) else None}
    return out


def episodes_without_camera_pose(scenes: Scenes, images: Images) -> list[str]:
    """The episodes (``folder/file.mcap``) of the scenes whose images have no ``camera_to_base``, in table order."""
    unknown = images.scene[(images.scene >= 0) & ~images.channels.pose_known]
    return [scenes.episodes[s] for s in np.unique(unknown)]


def compare_episode_list(claimed: object, actual: list[str], where: str, report: ValidationReport) -> None:
    """The manifest's list of episode names against the recomputed one, as sets (each name once)."""
    if claimed is ABSENT or not isinstance(claimed, list) or not all(isinstance(n, str) for n in claimed):
        found = ("missing" if claimed is ABSENT else f"a {type_name(claimed)}" if not isinstance(claimed, list)
                 else f"{claimed!r} holds a non-string")
        report.error(f"{MANIFEST}: {where}: {found}, expected a list of folder/file.mcap names")
        return
    for name in sorted(set(claimed) - set(actual)):
        report.error(f"{MANIFEST}: {where}: lists {name!r}, whose images have a camera_to_base (or which is no "
                     f"scene's episode)")
    for name in sorted(set(actual) - set(claimed)):
        report.error(f"{MANIFEST}: {where}: omits {name!r}, whose images have no camera_to_base")
