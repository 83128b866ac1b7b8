"""One shard file at a time: its checksum, Parquet schema and row count, then its columns' nulls.

``check_file`` compares a listed file with its manifest entry from the footer alone;
``read_checked`` reads the contract columns the row checks need and refuses a table whose
non-null columns hold nulls, so the row checks never meet a missing value they cannot name.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lapp_data.cli import one_line
from lapp_data.files import sha256_file
from lapp_data.manifest import MANIFEST
from lapp_data.shard_schema import SCHEMAS, ShardSchemaError, check_schema
from lapp_data.validation.manifest_checks import Shard
from lapp_data.validation.report import ValidationReport

NULLABLE_LIST_ELEMENTS = ("object_distance",)
"""List columns whose elements may be unknown; every other list holds no nulls."""


def check_file(shard: Shard, entry: dict, report: ValidationReport) -> bool:
    if sha256_file(shard.path) != entry["sha256"]:
        report.error(f"{shard.name}: sha256 differs from {MANIFEST} (file changed or corrupt)")
        return False
    try:
        meta = pq.read_metadata(shard.path)
        check_schema(shard.table, meta.schema.to_arrow_schema(), shard.name)
    except ShardSchemaError as exc:
        report.error(str(exc))
        return False
    except Exception as exc:  # noqa: BLE001  pyarrow raises several types for unreadable files
        report.error(f"{shard.name}: unreadable Parquet ({one_line(exc)})")
        return False
    if meta.num_rows != entry["rows"]:
        report.error(f"{shard.name}: {meta.num_rows} rows, {MANIFEST} says {entry['rows']}")
    return True


# ----------------------------------------------------------------------------- reading shards


def _nulls_forbidden_inside(contract: pa.Field) -> bool:
    """List columns whose elements must all be present (object_distance may hold unknowns)."""
    is_list = pa.types.is_list(contract.type) or pa.types.is_fixed_size_list(contract.type)
    return is_list and contract.name not in NULLABLE_LIST_ELEMENTS


def read_checked(shard: Shard, report: ValidationReport) -> pa.Table | None:
    """A shard's contract columns, or None (reported) when a column the contract makes non-null holds nulls."""
    schema = SCHEMAS[shard.table]
    try:
        table = pq.read_table(shard.path, columns=schema.names)
    except Exception as exc:  # noqa: BLE001  pyarrow raises several types for a corrupt page
        report.error(f"{shard.name}: unreadable Parquet ({one_line(exc)})")
        return None
    ok = True
    for contract in schema:
        name, column = contract.name, table.column(contract.name)
        if not contract.nullable and column.null_count:
            first = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
            report.error(f"{shard.name} row {first}: {name}: {column.null_count} null value(s) in a non-null column")
            ok = False
        elif _nulls_forbidden_inside(contract) and pc.list_flatten(column).null_count:
            report.error(f"{shard.name}: {name}: null list elements")
            ok = False
    return table if ok else None
