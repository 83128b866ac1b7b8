"""The manifest itself and the shard list it claims, checked before any shard is read.

``manifest.json`` is read as untrusted JSON (not through the typed ``Manifest``) so that each
malformed field is one violation naming it, never a traceback. The shard list must be the
set of files present: every entry well-formed and a file directly inside the dataset folder,
one shard of each table per index 0..n-1, and no Parquet file left unlisted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from lapp_data.language import Vocabulary
from lapp_data.manifest import MANIFEST, SHARD_NAME, check_schema_version
from lapp_data.shard_schema import TABLES
from lapp_data.shards import ShardConfig
from lapp_data.specs import SpecError, from_dict, read_json
from lapp_data.validation.report import ValidationReport, type_name

SHA256_HEX = re.compile(r"[0-9a-f]{64}")
VOCABULARY_FIELDS = ("synonyms", "descriptions")
"""Per-category vocabulary fields of the manifest that the prompt rules depend on."""
ABSENT = object()


@dataclass(frozen=True)
class Shard:
    table: str
    index: int
    name: str
    path: Path


def load_manifest(root: Path, report: ValidationReport) -> dict | None:
    path = root / MANIFEST
    try:  # bounded in size and nesting (lapp_data.bounds): a manifest nested 100,000 deep is one violation
        card = read_json(path, "the manifest")
    except SpecError as exc:
        report.error(str(exc))
        return None
    if not isinstance(card, dict):
        report.error(f"{MANIFEST}: the manifest is a JSON {type_name(card)}, expected an object")
        return None
    try:
        check_schema_version(card.get("schema_version"))
    except SpecError as exc:
        report.error(f"{MANIFEST}: {exc}")
        return None
    return card


def load_config(card: dict, report: ValidationReport) -> ShardConfig | None:
    """The build config the manifest claims; its hash must match ``config_hash``."""
    if "config" not in card:
        report.error(f"{MANIFEST}: config: missing (the split of each scene is recomputed from it)")
        return None
    try:
        config = from_dict(ShardConfig, card["config"], f"{MANIFEST}: config")
    except SpecError as exc:
        report.error(str(exc))
        return None
    if card.get("config_hash") != config.hash():
        report.error(f"{MANIFEST}: config_hash {card.get('config_hash')!r} is not the hash of config "
                     f"({config.hash()})")
    return config


def check_vocabulary(card: dict, vocab: Vocabulary, report: ValidationReport) -> None:
    """The manifest's vocabulary must be the one the prompts are checked with."""
    claimed = card.get("vocabulary", ABSENT)
    if not isinstance(claimed, dict):
        report.error(f"{MANIFEST}: vocabulary: {'missing' if claimed is ABSENT else type_name(claimed)}, "
                     f"expected an object of categories")
        return
    for name in sorted(set(claimed) ^ set(vocab.terms)):
        side = "the manifest only" if name in claimed else "the validating vocabulary only"
        report.error(f"{MANIFEST}: vocabulary.{name}: category in {side}")
    for name in sorted(set(claimed) & set(vocab.terms)):
        entry = claimed[name]
        for key in VOCABULARY_FIELDS:
            have = entry.get(key) if isinstance(entry, dict) else None
            want = list(getattr(vocab.terms[name], key))
            if have != want:
                report.error(f"{MANIFEST}: vocabulary.{name}.{key}: {have!r}, the validating vocabulary has {want!r}")


def _shard_entry(i: int, entry: object, report: ValidationReport) -> dict | None:
    where = f"{MANIFEST}: shards[{i}]"
    if not isinstance(entry, dict):
        report.error(f"{where}: a {type_name(entry)}, expected an object with table, path, rows, sha256")
        return None
    problems = []
    for key, ok, expected in (("table", lambda v: v in TABLES, f"one of {', '.join(TABLES)}"),
                              ("path", lambda v: isinstance(v, str) and v != "", "a file name"),
                              ("rows", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
                               "a row count"),
                              ("sha256", lambda v: isinstance(v, str) and SHA256_HEX.fullmatch(v), "64 hex digits")):
        if key not in entry:
            problems.append(f"{where}.{key}: missing")
        elif not ok(entry[key]):
            problems.append(f"{where}.{key}: {entry[key]!r}, expected {expected}")
    for problem in problems:
        report.error(problem)
    return None if problems else entry


def _confined_shard(root: Path, i: int, entry: dict, report: ValidationReport) -> Shard | None:
    """The shard an entry names, if it is a regular file directly inside the dataset folder."""
    where = f"{MANIFEST}: shards[{i}].path {entry['path']!r}"
    rel = PurePosixPath(entry["path"])
    if rel.is_absolute():
        report.error(f"{where}: an absolute path; a shard is a file name inside the dataset folder")
        return None
    if len(rel.parts) != 1 or rel.name in ("", ".", ".."):
        report.error(f"{where}: not a file name inside the dataset folder")
        return None
    match = SHARD_NAME.fullmatch(rel.name)
    if match is None or match["table"] != entry["table"]:
        report.error(f"{where}: expected {entry['table']}-NNNNN.parquet for a {entry['table']} shard")
        return None
    path = root / rel.name
    if not path.exists() and not path.is_symlink():
        report.error(f"{where}: listed but missing from the dataset folder")
        return None
    if path.resolve().parent != root.resolve():
        report.error(f"{where}: a symbolic link to {path.resolve()}, outside the dataset folder")
        return None
    if not path.resolve().is_file():
        report.error(f"{where}: not a regular file")
        return None
    return Shard(entry["table"], int(match["index"]), rel.name, path)


def check_shard_list(root: Path, card: dict, report: ValidationReport) -> list[tuple[Shard, dict]] | None:
    """The manifest's shard list: well-formed, confined, one of each table per index, = the files present."""
    entries = card.get("shards", ABSENT)
    if not isinstance(entries, list):
        report.error(f"{MANIFEST}: shards: {'missing' if entries is ABSENT else type_name(entries)}, "
                     f"expected a list of shards")
        return None
    if not entries:
        report.error(f"{MANIFEST}: shards: empty; a dataset holds at least one shard of each table ({', '.join(TABLES)})")
    shards, seen = [], {}
    for i, raw in enumerate(entries):
        entry = _shard_entry(i, raw, report)
        shard = None if entry is None else _confined_shard(root, i, entry, report)
        if shard is None:
            continue
        if shard.name in seen:
            report.error(f"{MANIFEST}: shards[{i}].path {shard.name!r}: listed twice (also shards[{seen[shard.name]}])")
            continue
        seen[shard.name] = i
        shards.append((shard, entry))
    _check_shard_indices([s for s, _ in shards], report)
    for stray in sorted(str(p.relative_to(root)) for p in root.rglob("*.parquet") if str(p.relative_to(root)) not in seen):
        report.error(f"{stray}: shard file not listed in {MANIFEST} shards")
    return shards


def _check_shard_indices(shards: list[Shard], report: ValidationReport) -> None:
    """Shard indices run 0..n-1 and each index has every table: a missing file is a missing table."""
    present = {(s.index, s.table) for s in shards}
    indices = sorted({s.index for s in shards})
    for index in range(max(indices, default=-1) + 1):
        for table in TABLES:
            if (index, table) not in present:
                report.error(f"{MANIFEST}: shards: no {table} shard for index {index:05d} "
                             f"({table}-{index:05d}.parquet); every index has one of each table")
