"""Episodes -> shards -> validate: labels, splits, prompts, manifest, and tampering.

(The prompt rules themselves: ``test_language.py``.)"""

from __future__ import annotations

import json
import shutil

import pyarrow.parquet as pq
import pytest

from pipelines import build_shards, validate
from tests.support.shards import VOCAB, write_test_episodes


@pytest.fixture(scope="module")
def episode_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("episodes")
    write_test_episodes(root / "sim_train", 12)
    write_test_episodes(root / "sim_unseen_class", 3, split="unseen_class", category_split="held_out", seed=1)
    return [root / "sim_train", root / "sim_unseen_class"]


@pytest.fixture(scope="module")
def dataset(episode_dirs, tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "shards"
    args = ["--episodes", *map(str, episode_dirs), "--out", str(out)]
    assert build_shards.main(args) == 0
    return out


def test_shards_match_the_contract_and_validate(dataset):
    card = json.loads((dataset / "manifest.json").read_text())
    assert set(card["counts"]["scenes"]) <= {"train", "val", "test", "test_unseen_class"}
    assert card["counts"]["scenes"]["test_unseen_class"] == 3
    assert sum(card["counts"]["scenes"].values()) == 15
    assert {s["table"] for s in card["shards"]} == {"scenes", "images", "states", "samples"}
    assert card["vocabulary"]["mug"]["split"] == "held_out"
    states = pq.read_table(dataset / "states-00000.parquet")
    joints = states.schema.field("joints").type
    assert joints.list_size == 7 and str(joints.value_type) == "float"
    samples = pq.read_table(dataset / "samples-00000.parquet").to_pydict()
    assert set(samples["prompt_kind"]) == {"default", "augmented", "synonym", "description", "colour_true",
                                           "colour_false"}
    scenes = pq.read_table(dataset / "scenes-00000.parquet").to_pydict()
    test_scenes = {sid for sid, split in zip(scenes["scene_id"], scenes["split"]) if split.startswith("test")}
    eval_scenes = {sid for sid, kind in zip(samples["scene_id"], samples["prompt_kind"])
                   if kind not in ("default", "augmented")}
    augmented_scenes = {sid for sid, kind in zip(samples["scene_id"], samples["prompt_kind"]) if kind == "augmented"}
    assert eval_scenes and eval_scenes <= test_scenes
    assert augmented_scenes and not augmented_scenes & test_scenes, "augmented prompts are for training scenes"
    assert validate.main([str(dataset)]) == 0


def test_shards_are_readable_by_duckdb(dataset):
    duckdb = pytest.importorskip("duckdb")
    con = duckdb.connect()
    n, rate = con.execute(f"select count(*), avg(y_l::int) from '{dataset}/samples-*.parquet'").fetchone()
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert n == sum(manifest["counts"]["samples"].values())
    assert rate == pytest.approx(manifest["counts"]["collision_rate"]["y_l"])
    joined = con.execute(f"""select count(*) from '{dataset}/samples-*.parquet' s
                             join '{dataset}/states-*.parquet' t using (scene_id, state_id)""").fetchone()[0]
    assert joined == n


def test_build_is_deterministic(episode_dirs, dataset, tmp_path):
    """The same episodes give the same shards, whether the folders follow one --episodes flag or
    each its own (a repeated flag once kept only the last folder, silently)."""
    again = tmp_path / "again"
    repeated = [a for d in episode_dirs for a in ("--episodes", str(d))]
    assert build_shards.main([*repeated, "--out", str(again)]) == 0
    a = json.loads((dataset / "manifest.json").read_text())
    b = json.loads((again / "manifest.json").read_text())
    assert len(episode_dirs) > 1
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]


def test_shards_do_not_depend_on_the_worker_count(episode_dirs, tmp_path):
    # a skipped episode in the middle shifts every later shard boundary: that must not depend on workers
    mixed = tmp_path / "mixed"
    shutil.copytree(episode_dirs[0], mixed)
    victim = sorted(mixed.glob("*.mcap"))[5]
    victim.write_bytes(victim.read_bytes()[:100])
    config = tmp_path / "shards.yaml"
    config.write_text("scenes_per_shard: 4\n")
    checksums = []
    for workers in (1, 2):
        out = tmp_path / f"workers_{workers}"
        args = ["--episodes", str(mixed), str(episode_dirs[1]), "--out", str(out), "--config", str(config)]
        assert build_shards.main([*args, "--workers", str(workers)]) == 1
        card = json.loads((out / "manifest.json").read_text())
        assert [s["episode"] for s in card["skipped_episodes"]] == [f"mixed/{victim.name}"]
        checksums.append([(s["path"], s["rows"], s["sha256"]) for s in card["shards"]])
    assert len(checksums[0]) == 4 * 4  # 14 scenes, 4 per shard: 4 shards of the 4 tables
    assert checksums[0] == checksums[1]
    assert validate.main([str(tmp_path / "workers_2")]) == 0


def test_validate_catches_tampered_labels(dataset, tmp_path):
    import pyarrow as pa

    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad)
    path = bad / "samples-00000.parquet"
    table = pq.read_table(path)
    y_l = table.column("y_l").to_pylist()
    y_l[5] = not y_l[5]
    table = table.set_column(table.schema.get_field_index("y_l"), "y_l", pa.array(y_l))
    pq.write_table(table, path)
    assert validate.main([str(bad)]) == 1  # checksum mismatch
    card = json.loads((bad / "manifest.json").read_text())
    from lapp_data.files import sha256_file
    for entry in card["shards"]:
        if entry["path"] == path.name:
            entry["sha256"] = sha256_file(path)
    (bad / "manifest.json").write_text(json.dumps(card))
    from lapp_data.validation import validate_dataset
    report = validate_dataset(bad, VOCAB)
    assert not report.ok and any("row 5: y_l" in e for e in report.errors)


def test_bad_episode_is_skipped_and_reported(episode_dirs, tmp_path):
    mixed = tmp_path / "mixed"
    shutil.copytree(episode_dirs[0], mixed)
    victim = sorted(mixed.glob("*.mcap"))[0]
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    out = tmp_path / "out"
    assert build_shards.main(["--episodes", str(mixed), "--out", str(out)]) == 1
    card = json.loads((out / "manifest.json").read_text())
    assert card["skipped_episodes"][0]["episode"].endswith(victim.name)
    assert sum(card["counts"]["scenes"].values()) == 11
