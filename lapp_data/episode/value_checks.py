"""Type checks over per-state value lists, fast enough to run on every number of a dataset.

The reader checks the joints and contact labels of every state of every episode when
datasets are built, and a test per value would dominate that time. These checks look at the
set of types once per column instead, and only a failing column is searched, row by row,
for the first state to name.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from itertools import chain

_NUMBER_TYPES = frozenset({int, float})


def all_finite_numbers(values: list, allow_none: bool = False) -> bool:
    """Every value a finite int/float (bools excluded) or, if allowed, None."""
    types = set(map(type, values))
    if allow_none and type(None) in types:
        types.discard(type(None))
        values = [v for v in values if v is not None]
    return types <= _NUMBER_TYPES and all(map(math.isfinite, values))


def all_finite_numbers_or_none(values: list) -> bool:
    return all_finite_numbers(values, allow_none=True)


def all_bools(values: list) -> bool:
    return set(map(type, values)) <= {bool}


def is_finite_number(value: object) -> bool:
    return type(value) in _NUMBER_TYPES and math.isfinite(value)


def first_bad_row(rows: Sequence[list], valid: Callable[[list], bool]) -> int | None:
    """The index of the first row for which ``valid`` fails, or None when every row passes.

    ``valid`` holds for a concatenation exactly when it holds for every part, so it runs once
    over the whole column and only a failing column is searched.
    """
    if valid(list(chain.from_iterable(rows))):
        return None
    return next(i for i, row in enumerate(rows) if not valid(row))


__all__ = ["all_bools", "all_finite_numbers", "all_finite_numbers_or_none", "first_bad_row", "is_finite_number"]
