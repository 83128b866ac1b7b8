"""Episodes -> shards -> validate: labels, splits, prompts, manifest, and tampering."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from lapp_data.episode import Contacts, EpisodeWriter
from lapp_data.language import allowed_objects, collision_labels, parse_prompt
from lapp_data.prompts import PromptConfig, evaluation_prompts, training_prompts
from lapp_sim.catalog import vocabulary
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from pipelines import build_shards, validate
from tests.conftest import random_configs

VOCAB = vocabulary()


def _png() -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), 120, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def write_test_episodes(out: Path, n: int, split: str = "train", category_split: str = "train",
                        held_out_instances: bool = False, seed: int = 0) -> list[Path]:
    """Small real episodes: sampled scenes, random configurations, ground-truth labels."""
    sampler = SceneSampler(SamplerConfig(category_split=category_split, held_out_instances=held_out_instances,
                                         split_name=split))
    paths = []
    for i in range(n):
        spec = sampler.sample(seed * 1000 + i)
        q = random_configs(30, seed=i)
        with World(spec) as world:
            labels = world.query(q)
        path = out / f"{split}-{seed}-{i:03d}.mcap"
        with EpisodeWriter(path, spec, {"version": "test", "stage": "test", "config_hash": "0"}) as writer:
            writer.write_image(_png(), "png")
            for row in range(len(q)):
                writer.write_state(q[row], Contacts(tuple(bool(v) for v in labels.object_collision[row]),
                                                    tuple(float(v) for v in labels.object_distance[row]),
                                                    bool(labels.table_collision[row]),
                                                    float(labels.table_distance[row])))
        paths.append(path)
    return paths


def build_test_dataset(root: Path, n_train: int, n_unseen_class: int, scenes_per_shard: int) -> Path:
    """``root/shards`` built by build_shards from small train-render and held-out-class episodes."""
    write_test_episodes(root / "sim_train", n_train)
    write_test_episodes(root / "sim_unseen_class", n_unseen_class, split="unseen_class", category_split="held_out",
                        seed=1)
    config = root / "shards.yaml"
    config.write_text(f"scenes_per_shard: {scenes_per_shard}\n")
    out = root / "shards"
    assert build_shards.main(["--episodes", str(root / "sim_train"), str(root / "sim_unseen_class"),
                              "--out", str(out), "--config", str(config)]) == 0
    return out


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


def test_language_rules_two_mugs_and_wrong_colour():
    categories, colours = ["mug", "mug", "teddy bear"], ["red", "blue", "pink"]
    assert allowed_objects(parse_prompt("mug", VOCAB), categories, colours) == (0, 1)
    assert allowed_objects(parse_prompt("white mug", VOCAB), categories, colours) == ()
    assert allowed_objects(parse_prompt("blue mug, teddy bear", VOCAB), categories, colours) == (1, 2)
    synonym = VOCAB.terms["teddy bear"].synonyms[0]
    assert allowed_objects(parse_prompt(synonym, VOCAB), categories, colours) == (2,)
    flags = np.array([[True, False, False], [False, False, False], [False, False, True]])
    table = np.array([False, True, False])
    y, y_l = collision_labels(flags, table, allowed=(0, 1))
    assert y.tolist() == [True, True, True] and y_l.tolist() == [False, True, True]


def test_every_vocabulary_phrase_parses_to_its_category():
    for phrase, category in VOCAB.phrases.items():
        assert "," not in phrase, phrase
        (item,) = parse_prompt(phrase, VOCAB)
        assert item.category == category
        (coloured,) = parse_prompt(f"red {phrase}", VOCAB)
        assert coloured.category == category and coloured.colour == "red"


def test_unknown_prompt_phrase_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object phrase 'unicorn'"):
        parse_prompt("mug, unicorn", VOCAB)


def test_training_prompts_cover_sizes_and_eval_kinds_label_correctly():
    rng = np.random.default_rng(0)
    categories, colours = ["airplane", "chair", "pot", "boat", "boat"], ["red", "blue", "gray", "pink", "white"]
    prompts = training_prompts(categories, colours, VOCAB, rng, PromptConfig(prompts_per_scene=10))
    assert len(prompts) == 10 and len({p.text for p in prompts}) == 10
    assert {len(parse_prompt(p.text, VOCAB)) for p in prompts} == {0, 1, 2, 3}  # 4 distinct categories
    for p in prompts:  # naming "boat" allows both boats
        assert p.n_conditioned == len(parse_prompt(p.text, VOCAB)) + ("boat" in p.text.split(", "))
    evals = evaluation_prompts(categories, colours, VOCAB, rng, PromptConfig(eval_prompts_per_kind=5))
    for p in evals:
        if p.kind == "colour_false":
            assert p.allowed == ()
        else:
            assert p.allowed, p
    assert {p.kind for p in evals} == {"synonym", "description", "colour_true", "colour_false"}


def test_augmented_prompts_say_names_with_colours_and_distractors_of_the_scenes_split_only():
    """Augmented prompts (training scenes) name categories only by name; a false colour or a
    distractor allows nothing; a distractor is a category of the scene's own catalog split that
    the scene does not hold (never a held-out class); every label is what parse_prompt +
    allowed_objects say."""
    from lapp_data.prompts import AUGMENTED_KIND, augmented_prompts

    categories, colours = ["airplane", "chair", "pot", "chair"], ["red", "blue", "gray", "pink"]
    config = PromptConfig(augmented_per_scene=400, colour_rate=0.5, false_colour_rate=0.5, distractor_rate=0.5)
    prompts = augmented_prompts(categories, colours, VOCAB, np.random.default_rng(3), config)
    assert len(prompts) == 400 and {p.kind for p in prompts} == {AUGMENTED_KIND}
    held_out = {name for name, t in VOCAB.terms.items() if t.category_split != "train"}
    seen = {"distractor": 0, "true colour": 0, "false colour": 0, "nothing allowed": 0}
    for p in prompts:
        items = parse_prompt(p.text, VOCAB)
        assert p.allowed == allowed_objects(items, categories, colours)
        assert all(item.phrase in (item.category, f"{item.colour} {item.category}") for item in items), p
        assert not {item.category for item in items} & held_out, p
        for item in items:
            if item.category not in categories:
                seen["distractor"] += 1
            elif item.colour is not None:
                seen["true colour" if item.colour in {c for cat, c in zip(categories, colours)
                                                      if cat == item.category} else "false colour"] += 1
        seen["nothing allowed"] += not p.allowed
    assert min(seen.values()) > 20, seen


def test_tiny_scene_gets_every_distinct_subset_once():
    prompts = training_prompts(["mug", "can"], ["red", "blue"], VOCAB, np.random.default_rng(1))
    assert sorted(p.text for p in prompts) == ["", "can", "mug"]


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
