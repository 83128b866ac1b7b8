"""The validation report: every violation counted, the first ``MAX_REPORTED`` listed.

A broken dataset can break every one of a million rows the same way; the report keeps the
count exact while formatting and keeping only the messages that will be shown. The two
wording helpers live here because the manifest, file and count checks all phrase their
messages with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

MAX_REPORTED = 50
"""Violations listed in full; beyond this only the count grows."""


@dataclass
class ValidationReport:
    errors: list[str] = field(default_factory=list)
    n_errors: int = 0
    counts: dict = field(default_factory=dict)
    """The manifest's ``counts`` as recounted from the rows."""
    depth_valid_fraction: dict = field(default_factory=dict)
    """Per split: images with depth and the min / mean share of their pixels with a reading."""
    episodes_without_camera_pose: list = field(default_factory=list)
    """Recomputed from the images rows (null ``camera_to_base``)."""

    def error(self, message: str) -> None:
        self.n_errors += 1
        if len(self.errors) < MAX_REPORTED:
            self.errors.append(message)

    def error_rows(self, rows: np.ndarray, message: Callable[[int], str]) -> None:
        """One violation per row; only the messages that will be listed are formatted."""
        rows = np.asarray(rows)
        for row in rows[:max(MAX_REPORTED - len(self.errors), 0)]:
            self.errors.append(message(int(row)))
        self.n_errors += len(rows)

    @property
    def ok(self) -> bool:
        return self.n_errors == 0


def type_name(value: object) -> str:
    return {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), type(value).__name__)
