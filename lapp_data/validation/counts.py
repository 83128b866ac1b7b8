"""Every count the manifest claims, recounted from the rows and compared leaf by leaf.

``Tally`` accumulates scenes, states and samples per split, per ``n_conditioned`` and per
prompt kind, and the collision rates, in the shape of the manifest's ``counts``; ``compare``
reports each leaf where the manifest and the recount differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lapp_data.manifest import MANIFEST
from lapp_data.validation.manifest_checks import ABSENT
from lapp_data.validation.report import ValidationReport, type_name
from lapp_data.validation.rows import Scenes, States

COUNT_FIELDS = ("scenes", "states", "samples", "samples_by_n_conditioned", "samples_by_prompt_kind",
                "collision_rate")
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
    touching: int
    by_n: dict = field(default_factory=dict)
    by_kind: dict = field(default_factory=dict)
    y: int = 0
    y_l: int = 0
    complete: bool = True
    """False when a samples shard could not be read: the counts are then not compared."""

    @staticmethod
    def start(scenes: Scenes, states: States) -> Tally:
        n_splits = len(scenes.split_names)
        known = states.scene >= 0
        return Tally(scenes=np.bincount(scenes.split_code, minlength=n_splits),
                      states=np.bincount(scenes.split_code[states.scene[known]], minlength=n_splits),
                      samples=np.zeros(n_splits, dtype=np.int64), touching=int((states.hits[known] > 0).sum()))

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
        return {"scenes": dict(zip(split_names, map(int, self.scenes))),
                "states": dict(zip(split_names, map(int, self.states))),
                "samples": dict(zip(split_names, map(int, self.samples))),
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
