"""Checks a built dataset against its manifest and against the labelling rules.

Nothing is trusted: checksums and row counts come from the manifest, the schema from
``shard_schema``, and ``y`` / ``y_l`` / ``allowed`` are recomputed from the state columns
and the prompt text with the same language rules that made them. A dataset that passes
here can be trained on; every violation names the shard, the row and the field.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from lapp_data.language import PromptError, Vocabulary, allowed_objects, parse_prompt
from lapp_data.shard_schema import SHARD_SCHEMA_VERSION, TABLES, ShardSchemaError, check_schema
from lapp_data.shards import file_sha256

MAX_REPORTED = 50
"""Violations listed in full; beyond this only the count grows."""


@dataclass
class ValidationReport:
    errors: list[str] = field(default_factory=list)
    n_errors: int = 0
    counts: dict = field(default_factory=dict)

    def error(self, message: str) -> None:
        self.n_errors += 1
        if len(self.errors) < MAX_REPORTED:
            self.errors.append(message)

    @property
    def ok(self) -> bool:
        return self.n_errors == 0


def _load_manifest(root: Path, report: ValidationReport) -> dict | None:
    path = root / "manifest.json"
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        report.error(f"{path}: cannot read the manifest ({exc})")
        return None
    if card.get("schema_version") != SHARD_SCHEMA_VERSION:
        report.error(f"{path}: schema_version {card.get('schema_version')!r}, this code reads {SHARD_SCHEMA_VERSION}")
        return None
    return card


def _check_files(root: Path, card: dict, report: ValidationReport) -> dict[str, list[Path]]:
    by_table: dict[str, list[Path]] = defaultdict(list)
    listed = set()
    for entry in card.get("shards", []):
        path = root / entry["path"]
        listed.add(path.name)
        if entry["table"] not in TABLES:
            report.error(f"manifest.json: shard {entry['path']}: unknown table {entry['table']!r}")
            continue
        if not path.exists():
            report.error(f"{entry['path']}: listed in the manifest but missing")
            continue
        if file_sha256(path) != entry["sha256"]:
            report.error(f"{entry['path']}: sha256 differs from the manifest (file changed or corrupt)")
            continue
        try:
            meta = pq.read_metadata(path)
            check_schema(entry["table"], meta.schema.to_arrow_schema(), entry["path"])
        except ShardSchemaError as exc:
            report.error(str(exc))
            continue
        except Exception as exc:  # pyarrow raises several types for unreadable files
            report.error(f"{entry['path']}: unreadable Parquet ({exc})")
            continue
        if meta.num_rows != entry["rows"]:
            report.error(f"{entry['path']}: {meta.num_rows} rows, manifest says {entry['rows']}")
        by_table[entry["table"]].append(path)
    for stray in sorted(p.name for p in root.glob("*.parquet") if p.name not in listed):
        report.error(f"{stray}: shard not listed in the manifest")
    return by_table


def validate_dataset(root: Path, vocab: Vocabulary) -> ValidationReport:
    root = Path(root)
    report = ValidationReport()
    card = _load_manifest(root, report)
    if card is None:
        return report
    files = _check_files(root, card, report)
    if not report.ok:
        return report

    scenes: dict[str, dict] = {}
    for path in files["scenes"]:
        for row in pq.read_table(path).to_pylist():
            if row["scene_id"] in scenes:
                report.error(f"{path.name}: scene_id {row['scene_id']!r} appears twice")
            if not (len(row["categories"]) == len(row["colours"]) == row["n_objects"]):
                report.error(f"{path.name}: scene {row['scene_id']}: categories/colours/n_objects disagree")
            scenes[row["scene_id"]] = row

    states: dict[tuple[str, int], tuple[np.ndarray, bool]] = {}
    for path in files["states"]:
        table = pq.read_table(path).to_pydict()
        for row, (sid, state, joints, flags, dist, table_hit) in enumerate(zip(
                table["scene_id"], table["state_id"], table["joints"], table["object_collision"],
                table["object_distance"], table["table_collision"])):
            scene = scenes.get(sid)
            if scene is None:
                report.error(f"{path.name} row {row}: scene_id {sid!r} not in the scenes table")
                continue
            if len(flags) != scene["n_objects"] or len(dist) != scene["n_objects"]:
                report.error(f"{path.name} row {row}: object_collision/object_distance length "
                             f"{len(flags)}/{len(dist)}, scene has {scene['n_objects']} objects")
            if not np.all(np.isfinite(joints)):
                report.error(f"{path.name} row {row}: joints not finite: {joints}")
            states[(sid, state)] = (np.asarray(flags, dtype=bool), bool(table_hit))

    counts: dict = {"scenes": defaultdict(int), "samples": defaultdict(int),
                    "samples_by_n_conditioned": defaultdict(lambda: defaultdict(int))}
    for scene in scenes.values():
        counts["scenes"][scene["split"]] += 1
    prompt_cache: dict[tuple[str, str], tuple[int, ...] | str] = {}
    for path in files["samples"]:
        table = pq.read_table(path).to_pydict()
        for row in range(len(table["scene_id"])):
            sid, state = table["scene_id"][row], table["state_id"][row]
            where = f"{path.name} row {row}"
            labels = states.get((sid, state))
            if labels is None:
                report.error(f"{where}: state ({sid}, {state}) not in the states table")
                continue
            flags, table_hit = labels
            scene = scenes[sid]
            allowed = tuple(table["allowed"][row])
            key = (sid, table["prompt"][row])
            if key not in prompt_cache:
                try:
                    prompt_cache[key] = allowed_objects(parse_prompt(key[1], vocab), scene["categories"],
                                                        scene["colours"])
                except PromptError as exc:
                    prompt_cache[key] = str(exc)
            expected = prompt_cache[key]
            if isinstance(expected, str):
                report.error(f"{where}: prompt: {expected}")
                continue
            if allowed != expected:
                report.error(f"{where}: allowed {list(allowed)} but prompt {key[1]!r} allows {list(expected)}")
            if table["n_conditioned"][row] != len(allowed):
                report.error(f"{where}: n_conditioned {table['n_conditioned'][row]} != len(allowed) {len(allowed)}")
            forbidden = np.ones(len(flags), dtype=bool)
            forbidden[[i for i in allowed if 0 <= i < len(flags)]] = False
            y = bool(flags.any() or table_hit)
            y_l = bool((flags & forbidden).any() or table_hit)
            if table["y"][row] != y:
                report.error(f"{where}: y = {table['y'][row]}, recomputed {y}")
            if table["y_l"][row] != y_l:
                report.error(f"{where}: y_l = {table['y_l'][row]}, recomputed {y_l}")
            counts["samples"][scene["split"]] += 1
            counts["samples_by_n_conditioned"][scene["split"]][table["n_conditioned"][row]] += 1
    report.counts = json.loads(json.dumps(counts))
    manifest_samples = card["counts"]["samples"]
    if report.counts["samples"] != manifest_samples:
        report.error(f"manifest.json: counts.samples {manifest_samples} but the shards hold {report.counts['samples']}")
    return report
