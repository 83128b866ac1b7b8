"""The dataset reader: the typed manifest, what opening a folder checks, reading by split, the
training index built on it, and the split vocabulary."""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lapp_data.dataset import DatasetError, LappDataset
from lapp_data.manifest import MANIFEST, Manifest, TableName
from lapp_data.scene import SceneSpec
from lapp_data.shard_schema import SCHEMAS, TABLES, ShardSchemaError
from lapp_data.shards import ShardConfig, SplitConfig, assign_split
from lapp_data.specs import SpecError
from lapp_data.splits import (
    CATEGORY_SPLITS,
    DATASET_SPLITS,
    RENDER_SPLITS,
    SIM_RENDER_SPLITS,
    SIM_TEST_SPLITS,
)
from tests.support.scenes import make_scene
from tests.support.shards import build_test_dataset

SCENES_PER_SHARD = 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """9 train-render and 3 held-out-class scenes, 3 scenes per shard: shard indices 0..3."""
    return build_test_dataset(tmp_path_factory.mktemp("dataset"), 9, 3, SCENES_PER_SHARD)


@pytest.fixture()
def copy_of(dataset, tmp_path) -> Path:
    out = tmp_path / "shards"
    shutil.copytree(dataset, out)
    return out


def _card(root: Path) -> dict:
    return json.loads((root / MANIFEST).read_text())


def _write_card(root: Path, card: dict) -> None:
    (root / MANIFEST).write_text(json.dumps(card))


# ----------------------------------------------------------------------------- the manifest


def test_manifest_reads_the_card_and_writes_it_back_unchanged(dataset):
    card = _card(dataset)
    typed = Manifest.from_dict(card)
    assert typed.to_dict() == card and json.dumps(typed.to_dict()) == json.dumps(card)
    assert typed.config == ShardConfig(scenes_per_shard=SCENES_PER_SHARD)
    assert [s.index for s in typed.shards_of("samples")] == [0, 1, 2, 3]
    assert set(typed.splits) <= set(DATASET_SPLITS) and "test_unseen_class" in typed.splits
    assert typed.vocabulary["mug"].split == "held_out"


def test_table_names_are_the_shard_tables():
    from typing import get_args

    assert get_args(TableName) == TABLES


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(extra=1), r"manifest: unknown field\(s\) extra"),
    (lambda c: c["shards"][2].update(rows="many"), r"manifest\.shards\[2\]\.rows: expected an integer"),
    (lambda c: c["shards"][0].update(table="pictures"), r"manifest\.shards\[0\]\.table: 'pictures' is not one of"),
    (lambda c: c["counts"]["scenes"].update(holdout=1), r"manifest\.counts\.scenes\.<key>: 'holdout' is not one of"),
    (lambda c: c.update(schema_version=1), (r"manifest\.schema_version: the dataset was built by schema 1, this code "
                                            r"reads schema 2; rebuild it with python -m pipelines\.build_shards")),
    (lambda c: c["config"].update(seed=7), r"manifest\.config_hash: .* is not the hash of config"),
    (lambda c: c.pop("vocabulary"), r"manifest\.vocabulary: missing required field"),
])
def test_a_wrong_manifest_field_is_one_error_naming_it(copy_of, edit, message):
    card = _card(copy_of)
    edit(card)
    _write_card(copy_of, card)
    with pytest.raises(DatasetError, match=message):
        LappDataset.open(copy_of)


# ----------------------------------------------------------------------------- opening a folder


def test_opening_checks_the_files_the_manifest_lists(copy_of, tmp_path):
    with pytest.raises(DatasetError, match="nothing here/manifest.json: missing, so .* is not a dataset folder"):
        LappDataset.open(tmp_path / "nothing here")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / MANIFEST).write_text("{")
    with pytest.raises(DatasetError, match="bad/manifest.json: not valid JSON"):
        LappDataset.open(tmp_path / "bad")
    (copy_of / "states-00002.parquet").unlink()
    with pytest.raises(DatasetError, match="states-00002.parquet: listed in the manifest but missing"):
        LappDataset.open(copy_of)


@pytest.mark.parametrize(("text", "why"), [
    ('{"schema_version": ' + "1" * 5000 + "}", r"not valid JSON \(Exceeds the limit \(4300 digits\)"),
    ('{"shards": ' + "[" * 100_000 + "]" * 100_000 + "}", "nesting: too deep to parse"),
    ("\ufeff{}", "not valid JSON"),
], ids=["an integer of 5000 digits", "nested 100000 deep", "a byte order mark"])
def test_a_manifest_json_cannot_parse_is_one_dataset_error_naming_it(tmp_path, text, why):
    """json.loads raises ValueError and RecursionError for the first two, not JSONDecodeError (issue 25)."""
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / MANIFEST).write_text(text, encoding="utf-8")
    with pytest.raises(DatasetError, match=f"^{tmp_path / 'bad' / MANIFEST}: {why}") as raised:
        LappDataset.open(tmp_path / "bad")
    assert "\n" not in str(raised.value)


def test_opening_checks_each_shard_index_has_every_table(copy_of):
    card = _card(copy_of)
    card["shards"] = [s for s in card["shards"] if s["path"] != "images-00001.parquet"]
    _write_card(copy_of, card)
    with pytest.raises(DatasetError, match=r"images shards have indices \[0, 2, 3\], expected \[0, 1, 2, 3\]"):
        LappDataset.open(copy_of)


def test_opening_checks_schema_and_row_counts(copy_of):
    card = _card(copy_of)
    for entry in card["shards"]:
        if entry["path"] == "scenes-00001.parquet":
            entry["rows"] += 1
    _write_card(copy_of, card)
    with pytest.raises(DatasetError, match=r"scenes-00001.parquet: 3 rows, manifest.json says 4"):
        LappDataset.open(copy_of)
    pq.write_table(pa.table({"scene_id": ["x"]}), copy_of / "scenes-00001.parquet")
    with pytest.raises(ShardSchemaError, match="column 'split' missing from table scenes"):
        LappDataset.open(copy_of)


def test_a_shard_name_build_shards_does_not_write_is_refused(copy_of):
    (copy_of / "scenes-00000.parquet").rename(copy_of / "my-scenes.parquet")
    card = _card(copy_of)
    card["shards"][0]["path"] = "my-scenes.parquet"
    _write_card(copy_of, card)
    with pytest.raises(DatasetError, match="shard 'my-scenes.parquet': expected a file scenes-NNNNN.parquet"):
        LappDataset.open(copy_of)


# ----------------------------------------------------------------------------- reading by split


def test_tables_by_split_hold_exactly_the_rows_of_those_scenes(dataset):
    data = LappDataset.open(dataset)
    counts = data.manifest.counts
    everything = data.scenes()
    assert everything.num_rows == sum(counts.scenes.values()) == 12
    for split in data.manifest.splits:
        scenes = data.scenes([split], ["scene_id", "split"])
        assert set(scenes.column("split").to_pylist()) == {split}
        assert scenes.num_rows == counts.scenes[split]
        ids = set(scenes.column("scene_id").to_pylist())
        for name, claimed in (("states", counts.states[split]), ("samples", counts.samples[split])):
            table = data.table(name, [split], ["scene_id"])
            assert table.num_rows == claimed and set(table.column("scene_id").to_pylist()) == ids
    assert data.states(["real_test"]).num_rows == 0
    assert data.states(["real_test"]).schema == SCHEMAS["states"]


def test_scene_specs_and_first_images(dataset):
    data = LappDataset.open(dataset)
    specs = data.scene_specs(["test_unseen_class"])
    assert len(specs) == 3 and all(spec.render_split == "unseen_class" for _, spec in specs)
    images = data.images(columns=["scene_id", "data"]).to_pydict()
    first = dict(zip(images["scene_id"], images["data"]))
    for sid, _ in data.scene_specs():
        assert data.scene_image(sid) == first[sid]
    assert data.scene_image("no such scene") is None


# ----------------------------------------------------------------------------- the training index


def _index_row_by_row(root: Path, splits: Sequence[str]) -> dict:
    """The training index joined one row at a time in Python: what the vectorised join must give."""
    tables = {name: pa.concat_tables(pq.read_table(p) for p in sorted(root.glob(f"{name}-*.parquet"))).to_pylist()
              for name in TABLES}
    split_of = {r["scene_id"]: r["split"] for r in tables["scenes"]}
    image_row = {(r["scene_id"], r["image_id"]): i for i, r in
                 enumerate(r for r in tables["images"] if split_of[r["scene_id"]] in splits)}
    states = [r for r in tables["states"] if split_of[r["scene_id"]] in splits]
    state_row = {(r["scene_id"], r["state_id"]): i for i, r in enumerate(states)}
    samples = [r for r in tables["samples"] if split_of[r["scene_id"]] in splits]
    prompts = list(dict.fromkeys(r["prompt"] for r in samples))
    return {"joints": np.array([r["joints"] for r in states], dtype=np.float32), "prompts": prompts,
            "sample_state": [state_row[(r["scene_id"], r["state_id"])] for r in samples],
            "sample_image": [image_row[(r["scene_id"], r["image_id"])] for r in samples],
            "sample_prompt": [prompts.index(r["prompt"]) for r in samples],
            "y_l": [r["y_l"] for r in samples], "split": [split_of[r["scene_id"]] for r in samples],
            "prompt_kind": [r["prompt_kind"] for r in samples], "scene": [r["scene_id"] for r in samples]}


@pytest.mark.parametrize("splits", [("train",), ("train", "val", "test", "test_unseen_class")])
def test_training_index_equals_the_row_by_row_join(dataset, splits):
    from lapp_model.inputs.shard_index import load_shard_index

    index = load_shard_index(dataset, splits=list(splits))
    want = _index_row_by_row(dataset, splits)
    np.testing.assert_array_equal(index.joints, want["joints"])
    assert index.joints.dtype == np.float32 and index.joints.shape[1] == 7
    assert index.prompts == want["prompts"]
    for key in ("sample_state", "sample_image", "sample_prompt", "y_l", "split", "prompt_kind", "scene"):
        assert getattr(index, key).tolist() == want[key], key
    assert index.sample_state.dtype == np.int64 and index.split.dtype == object
    assert set(index.scene_json) == set(index.scene)


def test_training_index_errors_are_dataset_errors(copy_of):
    from lapp_model.inputs.shard_index import DatasetError as ModelDatasetError
    from lapp_model.inputs.shard_index import load_shard_index

    assert ModelDatasetError is DatasetError
    with pytest.raises(DatasetError, match="no samples in splits"):
        load_shard_index(copy_of, splits=["real_test"])


# ----------------------------------------------------------------------------- one vocabulary


def test_render_split_is_stored_under_the_version_1_key():
    spec = make_scene()
    data = spec.to_dict()
    assert data["split"] == "train" and "render_split" not in data
    assert list(data)[-2:] == ["split", "schema_version"], "the key keeps its place: same JSON bytes as before"
    assert SceneSpec.from_dict(data) == spec
    renamed = {("render_split" if k == "split" else k): v for k, v in data.items()}
    assert SceneSpec.from_dict(renamed) == spec
    with pytest.raises(SpecError, match="both 'split' and 'render_split'"):
        SceneSpec.from_dict({**data, "render_split": "train"})
    with pytest.raises(SpecError, match=r"scene\.render_split: 'test_unseen_class' is not one of"):
        SceneSpec.from_dict({**data, "split": "test_unseen_class"})


def test_the_three_split_kinds_cover_what_each_stage_makes():
    from lapp_sim.catalog import SPLITS
    from lapp_sim.episodes import SPLIT_OBJECTS

    assert SPLITS == CATEGORY_SPLITS
    assert tuple(SPLIT_OBJECTS) == SIM_RENDER_SPLITS and set(SIM_RENDER_SPLITS) < set(RENDER_SPLITS)
    config = SplitConfig()
    made = {assign_split(f"scene-{i}", render, source, config)
            for i in range(200) for render in RENDER_SPLITS for source in ("sim", "twin", "real")}
    assert made <= set(DATASET_SPLITS)
    assert set(SIM_TEST_SPLITS) <= made
