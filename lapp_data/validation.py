"""Checks a built dataset against its manifest and against the labelling rules.

Nothing is trusted. Everything ``manifest.json`` claims is recomputed from the shards: the
shard list is the set of files present (every table at every shard index, each a file inside
the dataset folder), checksums, row counts and the schema are re-read, the split of every
scene is derived again from its id and render split (``assign_split``), every count (scenes,
states, samples, per n_conditioned, per prompt kind, collision rates) is recounted, and
``allowed`` / ``y`` / ``y_l`` are recomputed from the state columns and the prompt text with
the same language rules that made them. Every sample must find its state and its image.
A dataset that passes here can be trained on; every violation names the manifest field, or
the shard, the row and the field.

The per-row work is vectorised with pyarrow and numpy (a default dataset holds about a
million samples); Python loops run only per scene, per image and per (scene, prompt).
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lapp_data import columns
from lapp_data.episode.schema import IMAGE_FORMATS
from lapp_data.files import sha256_file
from lapp_data.language import PromptError, Vocabulary, allowed_objects, parse_prompt
from lapp_data.manifest import MANIFEST, SHARD_NAME
from lapp_data.scene import SceneSpec
from lapp_data.shard_schema import (
    PROMPT_KINDS,
    SCHEMAS,
    SHARD_SCHEMA_VERSION,
    TABLES,
    ShardSchemaError,
    check_schema,
)
from lapp_data.shards import ShardConfig, assign_split
from lapp_data.specs import SpecError, from_dict

MAX_REPORTED = 50
"""Violations listed in full; beyond this only the count grows."""
SHA256_HEX = re.compile(r"[0-9a-f]{64}")
COUNT_FIELDS = ("scenes", "states", "samples", "samples_by_n_conditioned", "samples_by_prompt_kind",
                "collision_rate")
"""The manifest's ``counts`` fields, all of which are recounted from the shards."""
RATE_RELATIVE_TOLERANCE = 1e-9
"""Rates are written as exact float quotients; this only absorbs a re-serialised manifest."""
PIL_FORMAT = {"png": "PNG", "jpeg": "JPEG"}
"""An image row's ``format`` -> the format PIL must recognise in its bytes."""
VOCABULARY_FIELDS = ("synonyms", "descriptions")
"""Per-category vocabulary fields of the manifest that the prompt rules depend on."""
ABSENT = object()
NULLABLE_LIST_ELEMENTS = ("object_distance",)
"""List columns whose elements may be unknown; every other list holds no nulls."""
N_CONDITIONED_MIN, N_CONDITIONED_SPAN = -128, 256
"""``n_conditioned`` is an int8 column: every value it can hold, for counting by bincount."""


@dataclass
class ValidationReport:
    errors: list[str] = field(default_factory=list)
    n_errors: int = 0
    counts: dict = field(default_factory=dict)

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


@dataclass(frozen=True)
class Shard:
    table: str
    index: int
    name: str
    path: Path


# ----------------------------------------------------------------------------- the manifest


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (pyarrow's span several)."""
    return " ".join(str(exc).split())


def _type_name(value: object) -> str:
    return {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), type(value).__name__)


def _load_manifest(root: Path, report: ValidationReport) -> dict | None:
    path = root / MANIFEST
    try:
        card = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        report.error(f"{path}: cannot read the manifest ({exc})")
        return None
    if not isinstance(card, dict):
        report.error(f"{MANIFEST}: the manifest is a JSON {_type_name(card)}, expected an object")
        return None
    if card.get("schema_version") != SHARD_SCHEMA_VERSION:
        report.error(f"{MANIFEST}: schema_version {card.get('schema_version')!r}, this code reads "
                     f"{SHARD_SCHEMA_VERSION}")
        return None
    return card


def _load_config(card: dict, report: ValidationReport) -> ShardConfig | None:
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


def _check_vocabulary(card: dict, vocab: Vocabulary, report: ValidationReport) -> None:
    """The manifest's vocabulary must be the one the prompts are checked with."""
    claimed = card.get("vocabulary", ABSENT)
    if not isinstance(claimed, dict):
        report.error(f"{MANIFEST}: vocabulary: {'missing' if claimed is ABSENT else _type_name(claimed)}, "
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
        report.error(f"{where}: a {_type_name(entry)}, expected an object with table, path, rows, sha256")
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


def _check_shard_list(root: Path, card: dict, report: ValidationReport) -> list[tuple[Shard, dict]] | None:
    """The manifest's shard list: well-formed, confined, one of each table per index, = the files present."""
    entries = card.get("shards", ABSENT)
    if not isinstance(entries, list):
        report.error(f"{MANIFEST}: shards: {'missing' if entries is ABSENT else _type_name(entries)}, "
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


def _check_file(shard: Shard, entry: dict, report: ValidationReport) -> bool:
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
        report.error(f"{shard.name}: unreadable Parquet ({_one_line(exc)})")
        return False
    if meta.num_rows != entry["rows"]:
        report.error(f"{shard.name}: {meta.num_rows} rows, {MANIFEST} says {entry['rows']}")
    return True


# ----------------------------------------------------------------------------- reading shards


def _nulls_forbidden_inside(contract: pa.Field) -> bool:
    """List columns whose elements must all be present (object_distance may hold unknowns)."""
    is_list = pa.types.is_list(contract.type) or pa.types.is_fixed_size_list(contract.type)
    return is_list and contract.name not in NULLABLE_LIST_ELEMENTS


def _read(shard: Shard, report: ValidationReport) -> pa.Table | None:
    """A shard's contract columns, or None (reported) when a column the contract makes non-null holds nulls."""
    schema = SCHEMAS[shard.table]
    try:
        table = pq.read_table(shard.path, columns=schema.names)
    except Exception as exc:  # noqa: BLE001  pyarrow raises several types for a corrupt page
        report.error(f"{shard.name}: unreadable Parquet ({_one_line(exc)})")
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


def _row_locations(shard_sizes: list[tuple[str, int]]) -> Callable[[int], str]:
    """Global row -> "SHARD row R", for a table read as the concatenation of its shards."""
    starts = columns.offsets(np.array([n for _, n in shard_sizes], dtype=np.int64))

    def location(i: int) -> str:
        k = int(np.searchsorted(starts, i, side="right")) - 1
        return f"{shard_sizes[k][0]} row {i - starts[k]}"

    return location


# ----------------------------------------------------------------------------- scenes


@dataclass
class _Scenes:
    ids: pa.Array
    split_code: np.ndarray
    split_names: list[str]
    n_objects: np.ndarray
    lists_agree: np.ndarray
    """Per scene: categories, colours and instances have n_objects entries (else reported)."""
    shard: np.ndarray
    categories: list[list[str]]
    colours: list[list[str]]

    def index_of(self, table: pa.Table, shard: Shard, report: ValidationReport) -> np.ndarray:
        """Each row's scene (index into the scenes), -1 (reported) for a scene id the scenes table lacks."""
        scene_ids = columns.combined(table, "scene_id")
        index = pc.index_in(scene_ids, value_set=self.ids).fill_null(-1).to_numpy(zero_copy_only=False)
        index = index.astype(np.int64)
        report.error_rows(np.flatnonzero(index < 0), lambda r: f"{shard.name} row {r}: scene_id "
                                                                f"{scene_ids[r].as_py()!r} not in the scenes table")
        elsewhere = np.flatnonzero((index >= 0) & (self.shard[np.maximum(index, 0)] != shard.index))
        report.error_rows(elsewhere, lambda r: f"{shard.name} row {r}: scene {scene_ids[r].as_py()!r} is in "
                                               f"scenes-{self.shard[index[r]]:05d}.parquet, not in this shard index")
        return index


def _lists_agree(row: dict) -> bool:
    return len(row["categories"]) == len(row["colours"]) == len(row["instances"]) == row["n_objects"]


def _scene_problems(row: dict, config: ShardConfig | None) -> list[str]:
    """What is wrong with one scenes row: its columns against its scene_json, and its split."""
    if not _lists_agree(row):
        return [(f"categories/colours/instances lengths {len(row['categories'])}/{len(row['colours'])}/"
                 f"{len(row['instances'])} but n_objects {row['n_objects']}")]
    try:
        spec = SceneSpec.from_json(row["scene_json"], "scene_json")
    except SpecError as exc:
        return [str(exc)]
    derived = {"source": spec.source, "seed": spec.seed, "n_objects": len(spec.objects),
               "categories": [o.category for o in spec.objects], "colours": [o.colour for o in spec.objects],
               "instances": [o.instance for o in spec.objects]}
    problems = [f"{key} {row[key]!r}, scene_json says {value!r}" for key, value in derived.items() if row[key] != value]
    if PurePosixPath(row["episode"]).stem != row["scene_id"]:
        problems.append(f"episode {row['episode']!r} is not the scene's episode ({row['scene_id']}.mcap)")
    if config is not None:
        split = assign_split(row["scene_id"], spec.render_split, spec.source, config.splits)
        if row["split"] != split:
            problems.append(f"split {row['split']!r}, recomputed {split!r} from the scene id, render split "
                            f"{spec.render_split!r} and {MANIFEST} config.splits")
    return problems


def _read_scenes(shards: list[Shard], config: ShardConfig | None, report: ValidationReport) -> _Scenes | None:
    rows, first_seen, shard_of = [], {}, []
    for shard in shards:
        table = _read(shard, report)
        if table is None:
            return None
        for r, row in enumerate(table.to_pylist()):
            sid = row["scene_id"]
            if sid in first_seen:
                report.error(f"{shard.name} row {r}: scene_id {sid!r} appears twice (also {first_seen[sid]})")
                continue
            first_seen[sid] = f"{shard.name} row {r}"
            for problem in _scene_problems(row, config):
                report.error(f"{shard.name} row {r}: scene {sid}: {problem}")
            rows.append(row)
            shard_of.append(shard.index)
    split_names = sorted({row["split"] for row in rows})
    code = {name: i for i, name in enumerate(split_names)}
    return _Scenes(ids=pa.array([row["scene_id"] for row in rows], type=pa.string()),
                   split_code=np.array([code[row["split"]] for row in rows], dtype=np.int64),
                   split_names=split_names, n_objects=np.array([row["n_objects"] for row in rows], dtype=np.int64),
                   lists_agree=np.array([_lists_agree(row) for row in rows], dtype=bool),
                   shard=np.array(shard_of, dtype=np.int64), categories=[row["categories"] for row in rows],
                   colours=[row["colours"] for row in rows])


# ----------------------------------------------------------------------------- images


def _image_problem(data: bytes, fmt: str) -> str | None:
    """Why an image row would not decode as its format says (training decodes every one), or None.

    The width / height columns are the camera's; test episodes pair small images with a
    full-size camera, so the decoded size is not compared with them.
    """
    from PIL import Image, UnidentifiedImageError

    if fmt not in IMAGE_FORMATS:
        return f"format {fmt!r} is not one of {', '.join(IMAGE_FORMATS)}"
    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.format != PIL_FORMAT[fmt]:
                return f"format {fmt!r} but the data is {image.format}"
            image.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        return f"data does not decode ({exc})"
    return None


def _image_keys(shard: Shard, table: pa.Table, scenes: _Scenes, report: ValidationReport) -> tuple[np.ndarray, ...]:
    """One images shard's (scene, image_id) per row, its bytes checked to decode."""
    scene = scenes.index_of(table, shard, report)
    ids = columns.as_numpy(table, "image_id").astype(np.int64)
    report.error_rows(np.flatnonzero(ids < 0), lambda r: f"{shard.name} row {r}: image_id {ids[r]} < 0")
    for r, (data, fmt) in enumerate(zip(columns.combined(table, "data"), columns.combined(table, "format"))):
        problem = _image_problem(data.as_py(), fmt.as_py())
        if problem:
            report.error(f"{shard.name} row {r}: {problem}")
    return scene, ids


def _read_images(shards: list[Shard], scenes: _Scenes, report: ValidationReport) -> columns.KeyIndex | None:
    scene_parts, id_parts, sizes = [], [], []
    for shard in shards:
        table = _read(shard, report)
        if table is None:
            return None
        scene, ids = _image_keys(shard, table, scenes, report)
        scene_parts.append(scene)
        id_parts.append(ids)
        sizes.append((shard.name, len(ids)))
    index = columns.KeyIndex(np.concatenate(scene_parts), np.concatenate(id_parts))
    location = _row_locations(sizes)
    report.error_rows(index.duplicates(), lambda i: f"{location(i)}: (scene_id, image_id) appears twice in the "
                                                    f"images table")
    return index


# ----------------------------------------------------------------------------- states


@dataclass
class _States:
    index: columns.KeyIndex
    scene: np.ndarray
    flags: np.ndarray
    """Every state's object_collision values, flat; state ``i``'s run starts at ``offsets[i]``."""
    offsets: np.ndarray
    n_flags: np.ndarray
    hits: np.ndarray
    """How many objects each state touches."""
    table_collision: np.ndarray


def _state_columns(shard: Shard, table: pa.Table, scenes: _Scenes, report: ValidationReport) -> dict[str, np.ndarray]:
    """One states shard's columns the labels need, its rows checked against their scenes."""
    scene = scenes.index_of(table, shard, report)
    n_flags, flags = columns.list_column(table, "object_collision")
    n_dist, _ = columns.list_column(table, "object_distance")
    n_obj = np.where(scene >= 0, scenes.n_objects[np.maximum(scene, 0)], n_flags)
    report.error_rows(np.flatnonzero((n_flags != n_obj) | (n_dist != n_obj)),
                      lambda r: f"{shard.name} row {r}: object_collision/object_distance length "
                                f"{n_flags[r]}/{n_dist[r]}, scene has {n_obj[r]} objects")
    joints = columns.fixed_size_rows(table, "joints")
    report.error_rows(np.flatnonzero(~np.isfinite(joints).all(axis=1)),
                      lambda r: f"{shard.name} row {r}: joints not finite: {joints[r].tolist()}")
    state = columns.as_numpy(table, "state_id").astype(np.int64)
    report.error_rows(np.flatnonzero(state < 0), lambda r: f"{shard.name} row {r}: state_id {state[r]} < 0")
    return {"scene": scene, "state": state, "n_flags": n_flags, "flags": flags.astype(bool),
            "table": columns.as_numpy(table, "table_collision").astype(bool)}


def _read_states(shards: list[Shard], scenes: _Scenes, report: ValidationReport) -> _States | None:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("scene", "state", "n_flags", "flags", "table")}
    sizes = []
    for shard in shards:
        table = _read(shard, report)
        if table is None:
            return None
        for key, value in _state_columns(shard, table, scenes, report).items():
            parts[key].append(value)
        sizes.append((shard.name, table.num_rows))
    joined = {key: np.concatenate(value) for key, value in parts.items()}
    index = columns.KeyIndex(joined["scene"], joined["state"])
    location = _row_locations(sizes)
    report.error_rows(index.duplicates(), lambda i: f"{location(i)}: (scene_id, state_id) appears twice in the "
                                                    f"states table")
    n_flags = joined["n_flags"]
    owner = np.repeat(np.arange(len(n_flags)), n_flags)
    hits = np.bincount(owner, weights=joined["flags"], minlength=len(n_flags)).astype(np.int64)
    return _States(index=index, scene=joined["scene"], flags=joined["flags"], offsets=columns.offsets(n_flags)[:-1],
                   n_flags=n_flags, hits=hits, table_collision=joined["table"])


# ----------------------------------------------------------------------------- samples


@dataclass
class _Tally:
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
    def start(scenes: _Scenes, states: _States) -> _Tally:
        n_splits = len(scenes.split_names)
        known = states.scene >= 0
        return _Tally(scenes=np.bincount(scenes.split_code, minlength=n_splits),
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


class _Prompts:
    """Each (scene, prompt text)'s allowed objects under the vocabulary, parsed once per text."""

    def __init__(self, vocab: Vocabulary, scenes: _Scenes):
        self.vocab, self.scenes = vocab, scenes
        self.parsed: dict[str, tuple | str] = {}

    def allowed(self, scene: int, text: str) -> tuple[int, ...] | str:
        """The allowed object indices, or why the prompt does not parse."""
        if text not in self.parsed:
            try:
                self.parsed[text] = parse_prompt(text, self.vocab)
            except PromptError as exc:
                self.parsed[text] = str(exc)
        items = self.parsed[text]
        if isinstance(items, str):
            return items
        return allowed_objects(items, self.scenes.categories[scene], self.scenes.colours[scene])


@dataclass
class _Expected:
    """The allowed set every sample's prompt gives, as groups of (scene, prompt) rows."""

    group: np.ndarray
    """Each row's group, -1 for rows of an unknown scene."""
    error: np.ndarray
    """Per group: the prompt does not parse."""
    messages: list[str]
    lengths: np.ndarray
    starts: np.ndarray
    values: np.ndarray
    texts: list[str]


def _expected_allowed(table: pa.Table, scene: np.ndarray, prompts: _Prompts) -> _Expected:
    code, texts = columns.codes(table, "prompt")
    known = np.flatnonzero(scene >= 0)
    _, first, inverse = np.unique(scene[known] * max(len(texts), 1) + code[known], return_index=True,
                                     return_inverse=True)
    group = np.full(len(scene), -1, dtype=np.int64)
    group[known] = inverse.reshape(-1)
    results = [prompts.allowed(int(scene[known[i]]), texts[code[known[i]]]) for i in first]
    error = np.array([isinstance(r, str) for r in results], dtype=bool)
    allowed = [() if isinstance(r, str) else r for r in results]
    lengths = np.array([len(a) for a in allowed], dtype=np.int64)
    return _Expected(group=group, error=error, messages=[r if isinstance(r, str) else "" for r in results],
                     lengths=lengths, starts=columns.offsets(lengths)[:-1],
                     values=np.array([v for a in allowed for v in a], dtype=np.int64),
                     texts=[texts[code[known[i]]] for i in first])


def _check_samples(shard: Shard, table: pa.Table, scenes: _Scenes, images: columns.KeyIndex, states: _States,
                   prompts: _Prompts, report: ValidationReport, tally: _Tally) -> None:
    name = shard.name
    scene = scenes.index_of(table, shard, report)
    scene_ids = columns.combined(table, "scene_id")
    state_id = columns.as_numpy(table, "state_id").astype(np.int64)
    image_id = columns.as_numpy(table, "image_id").astype(np.int64)
    state = states.index.rows(scene, state_id)
    report.error_rows(np.flatnonzero((scene >= 0) & (state < 0)), lambda r: f"{name} row {r}: state "
                      f"({scene_ids[r].as_py()}, {state_id[r]}) not in the states table")
    image = images.rows(scene, image_id)
    report.error_rows(np.flatnonzero((scene >= 0) & (image < 0)), lambda r: f"{name} row {r}: image "
                      f"({scene_ids[r].as_py()}, {image_id[r]}) not in the images table")

    expected = _expected_allowed(table, scene, prompts)
    group = expected.group
    parsed = (group >= 0) & ~expected.error[np.maximum(group, 0)]
    report.error_rows(np.flatnonzero((group >= 0) & ~parsed),
                      lambda r: f"{name} row {r}: prompt: {expected.messages[group[r]]}")
    _check_allowed(name, table, group, parsed, expected, report)

    # y / y_l from the state's flags and the prompt's allowed set, where the state matches its scene
    usable = np.flatnonzero(parsed & (state >= 0))
    usable = usable[(states.n_flags[state[usable]] == scenes.n_objects[scene[usable]])
                    & scenes.lists_agree[scene[usable]]]
    owner, position = columns.expand(expected.lengths[group[usable]], expected.starts[group[usable]])
    flag_at = states.offsets[state[usable[owner]]] + expected.values[position]
    allowed_hits = np.bincount(owner, weights=states.flags[flag_at], minlength=len(usable)).astype(np.int64)
    table_hit = states.table_collision[state[usable]]
    recomputed = {"y": (states.hits[state[usable]] > 0) | table_hit,
                  "y_l": (states.hits[state[usable]] - allowed_hits > 0) | table_hit}
    stored = {key: columns.as_numpy(table, key).astype(bool) for key in recomputed}
    for key, values in recomputed.items():
        _report_labels(name, key, usable[stored[key][usable] != values], stored[key], report)

    kind, kind_names = columns.codes(table, "prompt_kind")
    unknown_kind = np.array([k not in PROMPT_KINDS for k in kind_names], dtype=bool)
    report.error_rows(np.flatnonzero(unknown_kind[kind]),
                      lambda r: f"{name} row {r}: prompt_kind {kind_names[kind[r]]!r} is not one of "
                                f"{', '.join(PROMPT_KINDS)}")
    known = scene >= 0
    n_conditioned = columns.as_numpy(table, "n_conditioned").astype(np.int64)
    tally.add(scenes.split_code[scene[known]], n_conditioned[known], kind[known], kind_names, stored["y"][known],
              stored["y_l"][known])


def _report_labels(name: str, key: str, wrong: np.ndarray, stored: np.ndarray, report: ValidationReport) -> None:
    report.error_rows(wrong, lambda r: f"{name} row {r}: {key} = {stored[r]}, recomputed {not stored[r]}")


def _check_allowed(name: str, table: pa.Table, group: np.ndarray, parsed: np.ndarray, expected: _Expected,
                   report: ValidationReport) -> None:
    """``allowed`` is what the prompt allows in its scene, and ``n_conditioned`` is its size."""
    lengths, values = columns.list_column(table, "allowed")
    n_conditioned = columns.as_numpy(table, "n_conditioned").astype(np.int64)
    report.error_rows(np.flatnonzero(n_conditioned != lengths),
                      lambda r: f"{name} row {r}: n_conditioned {n_conditioned[r]} != len(allowed) {lengths[r]}")
    rows = np.flatnonzero(parsed)
    same_length = rows[lengths[rows] == expected.lengths[group[rows]]]
    owner, want = columns.expand(lengths[same_length], expected.starts[group[same_length]])
    _, have = columns.expand(lengths[same_length], columns.offsets(lengths)[same_length])
    differ = np.zeros(len(lengths), dtype=bool)
    differ[rows[lengths[rows] != expected.lengths[group[rows]]]] = True
    differ[same_length[owner[values[have] != expected.values[want]]]] = True
    starts = columns.offsets(lengths)

    def message(r: int) -> str:
        g = group[r]
        allows = expected.values[expected.starts[g]:expected.starts[g] + expected.lengths[g]].tolist()
        return (f"{name} row {r}: allowed {values[starts[r]:starts[r + 1]].tolist()} but prompt "
                f"{expected.texts[g]!r} allows {allows}")

    report.error_rows(np.flatnonzero(differ), message)


# ----------------------------------------------------------------------------- counts


def _describe(value: object) -> str:
    return "absent" if value is ABSENT else repr(value)


def _same_number(claimed: object, actual: float) -> bool:
    if isinstance(claimed, bool) or not isinstance(claimed, (int, float)):
        return False
    if isinstance(actual, float):
        return math.isclose(claimed, actual, rel_tol=RATE_RELATIVE_TOLERANCE, abs_tol=1e-12)
    return claimed == actual


def _compare(claimed: object, actual: object, where: str, report: ValidationReport) -> None:
    """Report every leaf where the manifest differs from the recount; a zero count equals an absent one."""
    if isinstance(actual, dict) or (actual is ABSENT and isinstance(claimed, dict)):
        actual = {} if actual is ABSENT else actual
        claimed = {} if claimed is ABSENT else claimed
        if not isinstance(claimed, dict):
            report.error(f"{MANIFEST}: {where}: a {_type_name(claimed)}, expected an object like {actual}")
            return
        for key in sorted(set(claimed) | set(actual), key=_natural):
            _compare(claimed.get(key, ABSENT), actual.get(key, ABSENT), f"{where}.{key}", report)
        return
    actual = 0 if actual is ABSENT else actual  # nothing recounted under a key is a count of 0
    if claimed is ABSENT and actual == 0:
        return
    if claimed is ABSENT or not _same_number(claimed, actual):
        report.error(f"{MANIFEST}: {where}: {_describe(claimed)}, the shards give {_describe(actual)}")


def _claimed_counts(card: dict, report: ValidationReport) -> dict | None:
    """The manifest's ``counts``, with every field the recount compares present (else reported)."""
    claimed = card.get("counts", ABSENT)
    if not isinstance(claimed, dict):
        report.error(f"{MANIFEST}: counts: {'missing' if claimed is ABSENT else 'a ' + _type_name(claimed)}, "
                     f"expected an object with {', '.join(COUNT_FIELDS)}")
        return None
    for key in COUNT_FIELDS:
        if key not in claimed:
            report.error(f"{MANIFEST}: counts.{key}: missing")
    return claimed


# ----------------------------------------------------------------------------- the whole dataset


def validate_dataset(root: Path, vocab: Vocabulary) -> ValidationReport:
    root = Path(root)
    report = ValidationReport()
    card = _load_manifest(root, report)
    if card is None:
        return report
    config = _load_config(card, report)
    _check_vocabulary(card, vocab, report)
    claimed = _claimed_counts(card, report)
    before_files = report.n_errors
    listed = _check_shard_list(root, card, report)
    if listed is None:
        return report
    for shard, entry in listed:
        _check_file(shard, entry, report)
    if report.n_errors > before_files or not listed:
        return report  # the rows of a missing, foreign or changed file would only repeat the same error

    by_table = {name: sorted((s for s, _ in listed if s.table == name), key=lambda s: s.index) for name in TABLES}
    scenes = _read_scenes(by_table["scenes"], config, report)
    if scenes is None:
        return report
    images = _read_images(by_table["images"], scenes, report)
    if images is None:
        return report
    states = _read_states(by_table["states"], scenes, report)
    if states is None:
        return report
    tally = _Tally.start(scenes, states)
    prompts = _Prompts(vocab, scenes)
    for shard in by_table["samples"]:
        table = _read(shard, report)
        if table is None:
            tally.complete = False
            continue
        _check_samples(shard, table, scenes, images, states, prompts, report, tally)
    report.counts = tally.to_dict(scenes.split_names)
    if tally.complete and claimed is not None:
        for key in COUNT_FIELDS:
            if key in claimed:
                _compare(claimed[key], report.counts[key], f"counts.{key}", report)
    return report
