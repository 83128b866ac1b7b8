"""validate recomputes everything the manifest claims, and a bad manifest is a violation, not a traceback.

One tiny dataset (4 scenes, 2 shard indices) is built once; each test copies it, applies one
tamper and checks that validate exits 1 with a message that names the manifest field or the
shard and row. Tampers that keep the checksums right rewrite the shard and fix its manifest
entry, so only the recomputation can catch them.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from lapp_data.files import sha256_file
from lapp_data.shards import DatasetStats
from lapp_data.validation import validate_dataset
from pipelines import validate
from tests.support.killing import run_stage, stage
from tests.support.shards import VOCAB, build_test_dataset

SCENES_PER_SHARD = 2


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    """3 train-render scenes and 1 held-out-class scene, 2 scenes per shard: shard indices 0 and 1."""
    return build_test_dataset(tmp_path_factory.mktemp("validate"), 3, 1, SCENES_PER_SHARD)


def _card(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def _write_card(root: Path, card: object) -> None:
    (root / "manifest.json").write_text(json.dumps(card, indent=1))


def _edit_card(edit: Callable[[dict], object]) -> Callable[[Path], None]:
    """A tamper that edits the manifest in place (or replaces it with what ``edit`` returns)."""
    def tamper(root: Path) -> None:
        card = _card(root)
        replaced = edit(card)
        _write_card(root, card if replaced is None else replaced)
    return tamper


def _rewrite_shard(root: Path, name: str, table: pa.Table) -> None:
    """Replace a shard and fix its manifest entry: checksums and row counts stay right."""
    pq.write_table(table, root / name)
    card = _card(root)
    for entry in card["shards"]:
        if entry["path"] == name:
            entry["sha256"], entry["rows"] = sha256_file(root / name), table.num_rows
    _write_card(root, card)


# ----------------------------------------------------------------------------- tampers


def remove_images_shard(root: Path) -> None:
    (root / "images-00001.parquet").unlink()
    _edit_card(lambda card: card.update(shards=[s for s in card["shards"] if s["path"] != "images-00001.parquet"]))(root)


def _move_shard_out(root: Path, name: str, target: Path, listed_as: str | None) -> None:
    """Move a shard out of the dataset folder, intact; list it under ``listed_as`` (None: unchanged)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    (root / name).rename(target)
    if listed_as is not None:
        card = _card(root)
        for entry in card["shards"]:
            if entry["path"] == name:
                entry["path"] = listed_as
        _write_card(root, card)


def shard_path_outside(root: Path) -> None:
    _move_shard_out(root, "states-00000.parquet", root.parent / "outside.parquet", "../outside.parquet")


def shard_path_absolute(root: Path) -> None:
    target = root.parent / "elsewhere" / "states-00000.parquet"
    _move_shard_out(root, "states-00000.parquet", target, str(target))


def shard_symlink_out(root: Path) -> None:
    target = root.parent / "elsewhere" / "states-00000.parquet"
    _move_shard_out(root, "states-00000.parquet", target, None)
    (root / "states-00000.parquet").symlink_to(target)


def _bump(*keys: str, by: float = 1) -> Callable[[Path], None]:
    """Add ``by`` to one count of the manifest (the first split / key where a level is '*')."""
    def edit(card: dict) -> None:
        node = card["counts"]
        for key in keys[:-1]:
            node = node[next(iter(node)) if key == "*" else key]
        last = next(iter(node)) if keys[-1] == "*" else keys[-1]
        node[last] += by
    return _edit_card(edit)


def split_changed_consistently(root: Path) -> None:
    """A train scene moved to val in the scenes table and in every manifest count: only its id says otherwise."""
    name = "scenes-00000.parquet"
    scenes = pq.read_table(root / name)
    splits = scenes.column("split").to_pylist()
    row = splits.index("train")
    scene_id = scenes.column("scene_id")[row].as_py()
    splits[row] = "val"
    _rewrite_shard(root, name, scenes.set_column(scenes.schema.get_field_index("split"), "split",
                                                 pa.array(splits, type=pa.string())))
    states = pa.concat_tables(pq.read_table(p) for p in sorted(root.glob("states-*.parquet")))
    samples = pa.concat_tables(pq.read_table(p) for p in sorted(root.glob("samples-*.parquet")))
    samples = samples.filter(pc.equal(samples.column("scene_id"), scene_id))
    images = pa.concat_tables(pq.read_table(p) for p in sorted(root.glob("images-*.parquet")))
    images = images.filter(pc.equal(images.column("scene_id"), scene_id))
    depth_and_pose = pc.and_(pc.is_valid(images.column("depth")), pc.is_valid(images.column("camera_to_base")))
    moved = {"scenes": 1, "samples": samples.num_rows,
             "states": states.filter(pc.equal(states.column("scene_id"), scene_id)).num_rows,
             "images": images.num_rows, "rgbd_images": pc.sum(depth_and_pose.cast(pa.int64())).as_py() or 0,
             "images_with_segmentation": images.num_rows - images.column("segmentation").null_count}
    card = _card(root)
    counts = card["counts"]
    for key, n in moved.items():
        counts[key]["train"] -= n
        counts[key]["val"] = counts[key].get("val", 0) + n
    for key, column in (("samples_by_n_conditioned", "n_conditioned"), ("samples_by_prompt_kind", "prompt_kind")):
        for value, n in Counter(map(str, samples.column(column).to_pylist())).items():
            counts[key]["train"][value] -= n
            counts[key].setdefault("val", {})[value] = counts[key].get("val", {}).get(value, 0) + n
    _write_card(root, card)


def zero_shards(root: Path) -> None:
    """What an all-skipped build used to write: no shards, empty counts."""
    for path in root.glob("*.parquet"):
        path.unlink()
    _edit_card(lambda card: card.update(shards=[], counts=DatasetStats().to_dict()))(root)


def images_of_a_scene_removed(root: Path) -> None:
    """The images shard is rewritten without one scene's frames (manifest entry fixed to match)."""
    name = "images-00000.parquet"
    images = pq.read_table(root / name)
    first = images.column("scene_id")[0]
    _rewrite_shard(root, name, images.filter(pc.not_equal(images.column("scene_id"), first)))


def allowed_changed(root: Path) -> None:
    """One sample's allowed set no longer matches its prompt (labels left as they were)."""
    name = "samples-00000.parquet"
    samples = pq.read_table(root / name)
    allowed = samples.column("allowed").to_pylist()
    row = next(i for i, a in enumerate(allowed) if a)
    allowed[row] = []
    samples = samples.set_column(samples.schema.get_field_index("allowed"), "allowed",
                                 pa.array(allowed, type=pa.list_(pa.int32())))
    n = samples.column("n_conditioned").to_pylist()
    n[row] = 0
    _rewrite_shard(root, name, samples.set_column(samples.schema.get_field_index("n_conditioned"), "n_conditioned",
                                                  pa.array(n, type=pa.int8())))


def _drop(mapping: dict, key: str) -> None:
    del mapping[key]


def stray_shard_file(root: Path) -> None:
    shutil.copy(root / "samples-00000.parquet", root / "samples-00007.parquet")


TAMPERS = {
    # what the manifest lists vs the files present
    "images shard and its entry removed": (remove_images_shard, "manifest.json: shards: no images shard for index 00001"),
    "shard path ../outside.parquet": (shard_path_outside, ".path '../outside.parquet': not a file name inside the dataset folder"),
    "absolute shard path": (shard_path_absolute, "an absolute path"),
    "shard is a symlink out": (shard_symlink_out, ".path 'states-00000.parquet': a symbolic link to"),
    "zero shards": (zero_shards, "manifest.json: shards: empty"),
    "stray shard file": (stray_shard_file, "samples-00007.parquet: shard file not listed in manifest.json shards"),
    # every count the manifest claims
    "counts.scenes edited": (_bump("scenes", "*"), "manifest.json: counts.scenes."),
    "counts.states edited": (_bump("states", "*"), "manifest.json: counts.states."),
    "counts.samples edited": (_bump("samples", "*"), "manifest.json: counts.samples."),
    "counts.samples_by_n_conditioned edited": (_bump("samples_by_n_conditioned", "*", "*"),
                                               "manifest.json: counts.samples_by_n_conditioned."),
    "counts.samples_by_prompt_kind edited": (_bump("samples_by_prompt_kind", "*", "*"),
                                             "manifest.json: counts.samples_by_prompt_kind."),
    "counts.collision_rate.y edited": (_bump("collision_rate", "y", by=0.01), "manifest.json: counts.collision_rate.y:"),
    "counts.collision_rate.y_l edited": (_bump("collision_rate", "y_l", by=0.01),
                                         "manifest.json: counts.collision_rate.y_l:"),
    "counts.collision_rate.states_touching_an_object edited": (
        _bump("collision_rate", "states_touching_an_object", by=0.01),
        "manifest.json: counts.collision_rate.states_touching_an_object:"),
    # rows that stay checksum-consistent
    "a scene's split changed in the scenes table and the manifest": (split_changed_consistently,
                                                                     "recomputed 'train' from the scene id"),
    "a scene's images removed from the images table": (images_of_a_scene_removed, "not in the images table"),
    "allowed no longer what the prompt allows": (allowed_changed, "samples-00000.parquet row"),
    # malformed manifests: a violation naming manifest.json and the field, never a traceback
    "manifest is a list": (_edit_card(lambda card: [card]), "manifest.json: the manifest is a JSON list"),
    "manifest without counts": (_edit_card(lambda card: _drop(card, "counts")), "manifest.json: counts: missing"),
    "shard entry without sha256": (_edit_card(lambda card: _drop(card["shards"][0], "sha256")),
                                   "manifest.json: shards[0].sha256: missing"),
    "shards not a list": (_edit_card(lambda card: card.update(shards={"a": 1})), "manifest.json: shards: object"),
    "config_hash edited": (_edit_card(lambda card: card.update(config_hash="0" * 64)), "manifest.json: config_hash"),
}


@pytest.fixture
def copy_of(tiny_dataset, tmp_path) -> Path:
    out = tmp_path / "shards"
    shutil.copytree(tiny_dataset, out)
    return out


def test_untampered_dataset_is_valid(copy_of):
    report = validate_dataset(copy_of, VOCAB)
    assert report.ok, report.errors
    card = _card(copy_of)
    assert report.counts == card["counts"]
    assert sum(report.counts["scenes"].values()) == 4 and report.counts["scenes"]["test_unseen_class"] == 1


@pytest.mark.parametrize("name", list(TAMPERS))
def test_validate_catches_the_tamper_and_names_the_field(name, copy_of, caplog):
    tamper, expected = TAMPERS[name]
    tamper(copy_of)
    with caplog.at_level("ERROR", logger="pipelines.validate"):
        assert validate.main([str(copy_of)]) == 1
    messages = [r.getMessage() for r in caplog.records]
    assert any(expected in m for m in messages), (expected, messages)


def test_a_consistent_split_change_is_caught_by_recomputation_alone(copy_of):
    split_changed_consistently(copy_of)
    errors = validate_dataset(copy_of, VOCAB).errors
    assert len(errors) == 1 and "scenes-00000.parquet row" in errors[0] and "split 'val'" in errors[0], errors


def test_malformed_manifest_is_one_line_on_the_command_line(copy_of):
    _edit_card(lambda card: [card])(copy_of)
    result = run_stage(stage("pipelines.validate", copy_of, "-v"), timeout=120)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    assert [line for line in result.stderr.splitlines() if "manifest.json" in line and "list" in line]
