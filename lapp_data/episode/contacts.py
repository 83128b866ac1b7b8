"""Contact labels, one state (``Contacts``) or a batch (``ContactTable``), and their one check.

``check_contacts`` is the only place that says what valid contact fields are: per state, one
collision flag per object, a signed distance or null per object (or null for them all), a
table flag and a table distance or null. ``Contacts`` runs it when built, the writer runs it
on every batch it writes, and the reader on every state it reads, so a label the writer
accepts is exactly one the reader accepts. Messages name the field; callers add the file,
topic and state.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from lapp_data.episode.value_checks import all_bools, all_finite_numbers_or_none, first_bad_row, is_finite_number
from lapp_data.specs import SpecError


class ContactError(SpecError):
    """A contact field is malformed; ``row`` is the offending state's position in its batch
    (None when the batch as a whole is wrong)."""

    def __init__(self, row: int | None, message: str):
        super().__init__(message)
        self.row = row


def check_contacts(object_collision: Sequence, object_distance: Sequence, table_collision: Sequence,
                   table_distance: Sequence, n_objects: int) -> list[list]:
    """Check S states' contact fields, one entry per state in each column; returns the
    per-object distance rows, a null row (every distance unknown) expanded to ``n_objects`` nulls.

    Values are plain Python (bool, int, float, None), as JSON decodes them and ``tolist``
    gives them. Raises ``ContactError`` for the first state with a malformed field.
    """
    distances = []
    for row, (flags, distance, table, table_d) in enumerate(zip(object_collision, object_distance,
                                                                 table_collision, table_distance, strict=True)):
        if not isinstance(flags, list):
            raise ContactError(row, f"object_collision: expected a sequence of booleans, got {flags!r}")
        if len(flags) != n_objects:
            raise ContactError(row, f"expected {n_objects} object flags, got {len(flags)}")
        if distance is None:
            distance = [None] * n_objects
        if not isinstance(distance, list) or len(distance) != n_objects:
            raise ContactError(row, f"object_distance: expected {n_objects} distances or nulls, got {distance!r}")
        if type(table) is not bool:
            raise ContactError(row, f"table_collision: expected true/false, got {table!r}")
        if not (table_d is None or is_finite_number(table_d)):
            raise ContactError(row, f"table_distance: expected a finite distance (m) or null, got {table_d!r}")
        distances.append(distance)
    bad = first_bad_row(object_collision, all_bools)
    if bad is not None:
        raise ContactError(bad, f"object_collision: expected booleans, got {object_collision[bad]!r}")
    bad = first_bad_row(distances, all_finite_numbers_or_none)
    if bad is not None:
        raise ContactError(bad, f"object_distance: expected finite numbers or nulls, got {distances[bad]!r}")
    return distances


def _plain(value: Any) -> Any:
    """``value`` as plain Python: a numpy scalar as its Python number, any other sequence
    (tuple, array) as a list of plain values. A string or a scalar is returned as it is, for
    ``check_contacts`` to refuse or accept."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return value
    return [v.item() if isinstance(v, np.generic) else v for v in value]


def _as_float(value: float | None) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True)
class Contacts:
    """Collision labels of one configuration, per object in scene order, and for the table.

    Distances are signed (negative = penetration depth); ``None`` where unknown, as for real
    episodes whose labels come from a human or a contact sensor rather than geometry.
    """

    object_collision: tuple[bool, ...]
    object_distance: tuple[float | None, ...] | None
    table_collision: bool
    table_distance: float | None = None

    def __post_init__(self) -> None:
        # normalised (lists, numpy scalars) so equality and JSON encoding are exact and cheap later
        flags = _plain(self.object_collision)
        distance = None if self.object_distance is None else _plain(self.object_distance)
        table_distance = _plain(self.table_distance)
        n_objects = len(flags) if isinstance(flags, list) else 0
        check_contacts([flags], [distance], [_plain(self.table_collision)], [table_distance], n_objects)
        object.__setattr__(self, "object_collision", tuple(flags))
        if distance is not None:
            object.__setattr__(self, "object_distance", tuple(map(_as_float, distance)))
        object.__setattr__(self, "table_collision", bool(self.table_collision))
        object.__setattr__(self, "table_distance", _as_float(table_distance))


class ContactColumns(Protocol):
    """The contact labels of S states as columns; what ``EpisodeWriter.write_states`` reads.

    ``lapp_sim.world.ContactLabels`` (ground truth from the simulator) has these columns;
    ``ContactTable`` holds them for any other source.
    """

    object_collision: Any
    """S x N booleans."""
    object_distance: Any
    """S x N signed distances (m), a row or an entry None where unknown; None: all unknown."""
    table_collision: Any
    """S booleans."""
    table_distance: Any
    """S signed distances (m), an entry None where unknown; None: all unknown."""


@dataclass(frozen=True)
class ContactTable:
    """Contact labels of S states as columns (arrays or nested sequences); checked when written."""

    object_collision: Any
    object_distance: Any
    table_collision: Any
    table_distance: Any = None

    @classmethod
    def of(cls, states: Sequence[Contacts]) -> ContactTable:
        return cls(object_collision=[c.object_collision for c in states],
                   object_distance=[c.object_distance for c in states],
                   table_collision=[c.table_collision for c in states],
                   table_distance=[c.table_distance for c in states])


@dataclass(frozen=True)
class ContactRows:
    """Checked contact labels of S states as plain Python rows, ready to encode as JSON."""

    object_collision: list[list[bool]]
    object_distance: list[list[float | None]]
    table_collision: list[bool]
    table_distance: list[float | None]


def contact_rows(labels: ContactColumns, n_states: int, n_objects: int) -> ContactRows:
    """``labels`` as plain rows, checked by ``check_contacts`` for a scene of ``n_objects``
    objects; distances become floats (an integer distance is written as ``1.0``, as ``Contacts``
    stores it). Raises ``ContactError``."""
    columns = {}
    for name in ("object_collision", "object_distance", "table_collision", "table_distance"):
        column = getattr(labels, name)
        if column is None and name.endswith("distance"):
            column = [None] * n_states  # unknown for every state
        column = _plain(column)
        if not isinstance(column, list) or len(column) != n_states:
            got = f"{len(column)} rows" if isinstance(column, list) else repr(column)
            raise ContactError(None, f"{name}: expected {n_states} rows (one per state), got {got}")
        columns[name] = [_plain(row) for row in column]
    distances = check_contacts(columns["object_collision"], columns["object_distance"], columns["table_collision"],
                               columns["table_distance"], n_objects)
    return ContactRows(object_collision=columns["object_collision"],
                       object_distance=[[_as_float(d) for d in row] for row in distances],
                       table_collision=columns["table_collision"],
                       table_distance=[_as_float(d) for d in columns["table_distance"]])


__all__ = ["ContactColumns", "ContactError", "ContactRows", "ContactTable", "Contacts", "check_contacts",
           "contact_rows"]
