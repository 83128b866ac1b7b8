"""Arrow columns as numpy arrays, and joins by (scene, id), without a Python object per row.

A default dataset holds about a million samples; converting rows to Python lists and back
costs seconds, while these views cost milliseconds. The dataset reader (``dataset``) and
the validator (``validation``) both read shards through them.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc


def combined(table: pa.Table, name: str) -> pa.Array:
    """One column as a single Arrow array (its chunks joined)."""
    return table.column(name).combine_chunks()


def as_numpy(table: pa.Table, name: str) -> np.ndarray:
    """A scalar column as a numpy array (strings and bytes as an object array)."""
    return combined(table, name).to_numpy(zero_copy_only=False)


def list_column(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A list column as (lengths, flat values)."""
    column = combined(table, name)
    return (pc.list_value_length(column).to_numpy(zero_copy_only=False).astype(np.int64),
            column.flatten().to_numpy(zero_copy_only=False))


def fixed_size_rows(table: pa.Table, name: str) -> np.ndarray:
    """A fixed-size list column (e.g. ``joints``) as an (N, size) array."""
    column = combined(table, name)
    return column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), column.type.list_size)


def nullable_fixed_size_rows(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A nullable fixed-size list column as (present per row, an (N, size) float64 array, NaN rows where null)."""
    column = combined(table, name)
    size = column.type.list_size
    present = ~column.is_null().to_numpy(zero_copy_only=False)
    rows = np.full((len(column), size), np.nan)
    rows[present] = column.drop_null().flatten().to_numpy(zero_copy_only=False).reshape(-1, size)
    return present, rows


def offsets(lengths: np.ndarray) -> np.ndarray:
    """Where each run of ``lengths`` starts in the flat values, and the total at the end."""
    out = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=out[1:])
    return out


def expand(lengths: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows holding ``lengths[i]`` items from ``starts[i]`` of a flat array: each item's row and position."""
    owner = np.repeat(np.arange(len(lengths)), lengths)
    within = np.arange(int(lengths.sum())) - offsets(lengths)[owner]
    return owner, starts[owner] + within


def codes(table: pa.Table, name: str) -> tuple[np.ndarray, list]:
    """A column dictionary-encoded: each row's code and the distinct values (in order of first appearance)."""
    encoded = pc.dictionary_encode(combined(table, name))
    return encoded.indices.to_numpy(zero_copy_only=False).astype(np.int64), encoded.dictionary.to_pylist()


def positions_in(values: pa.Array | pa.ChunkedArray, value_set: pa.Array) -> np.ndarray:
    """Each value's position in ``value_set``, -1 where it is not there."""
    return pc.index_in(values, value_set=value_set).fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)


class KeyIndex:
    """Rows of a table keyed by (scene index, id), for vectorised joins.

    Rows whose scene is unknown or whose id is negative get keys no lookup can match.
    """

    def __init__(self, scene: np.ndarray, ids: np.ndarray):
        valid = (scene >= 0) & (ids >= 0)
        self.stride = int(ids[valid].max()) + 1 if valid.any() else 1
        keys = np.where(valid, scene * self.stride + ids, -1 - np.arange(len(ids)))
        self.order = np.argsort(keys, kind="stable")
        self.sorted = keys[self.order]

    def duplicates(self) -> np.ndarray:
        """Rows whose key an earlier row already has."""
        repeat = np.flatnonzero(self.sorted[1:] == self.sorted[:-1]) + 1
        return np.sort(self.order[repeat])

    def rows(self, scene: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """The row of each (scene, id), -1 where there is none."""
        if not len(self.sorted):
            return np.full(len(ids), -1, dtype=np.int64)
        valid = (scene >= 0) & (ids >= 0) & (ids < self.stride)
        keys = np.where(valid, scene * self.stride + ids, -1)
        pos = np.minimum(np.searchsorted(self.sorted, keys), len(self.sorted) - 1)
        return np.where(valid & (self.sorted[pos] == keys), self.order[pos], -1)


__all__ = ["KeyIndex", "as_numpy", "codes", "combined", "expand", "fixed_size_rows", "list_column",
           "nullable_fixed_size_rows", "offsets", "positions_in"]
