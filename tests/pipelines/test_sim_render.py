"""sim_render end to end: episodes, determinism, resumability, and what they contain."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lapp_data.episode import read_episode
from lapp_sim.world import World
from pipelines import sim_render


def _run(out, *extra):
    return sim_render.main(["--scenes", "3", "--seed", "5", "--out", str(out), *extra])


@pytest.mark.slow
def test_episodes_are_deterministic_and_resumable(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(a) == 0
    assert _run(b, "--workers", "2") == 0
    names = sorted(p.name for p in a.glob("*.mcap"))
    assert names == sorted(p.name for p in b.glob("*.mcap")) and len(names) == 3
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} differs between runs"
    stamp = {p.name: p.stat().st_mtime_ns for p in a.glob("*.mcap")}
    (a / names[1]).unlink()
    assert _run(a) == 0  # resumes: redoes only the missing scene
    assert {p.name: p.stat().st_mtime_ns for p in a.glob("*.mcap") if p.name != names[1]} == \
        {k: v for k, v in stamp.items() if k != names[1]}
    assert (a / names[1]).read_bytes() == (b / names[1]).read_bytes()
    summary = json.loads((a / "sim_render.json").read_text())
    assert summary["config_hash"] and summary["config"]["seed"] == 5


@pytest.mark.slow
def test_episode_labels_are_the_world_ground_truth(tmp_path):
    assert _run(tmp_path, "--frames-per-scene", "2") == 0
    episode = read_episode(sorted(tmp_path.glob("*.mcap"))[0])
    assert len(episode.images) == 2 and episode.images[0].data != episode.images[1].data
    assert 30 <= len(episode.joints) <= 50
    with World(episode.scene) as world:
        labels = world.query(episode.joints.astype(np.float64))
    agree = (labels.object_collision == episode.object_collision).mean()
    assert agree > 0.99  # joints are stored as float32: a state on a contact boundary may flip
    assert episode.producer["stage"] == "sim_render"


@pytest.mark.slow
def test_held_out_splits_draw_the_right_objects(tmp_path):
    from lapp_sim.catalog import HELD_OUT_INSTANCE_START, get_category

    assert _run(tmp_path / "c", "--split", "unseen_class") == 0
    assert _run(tmp_path / "i", "--split", "unseen_instance") == 0
    for path in (tmp_path / "c").glob("*.mcap"):
        scene = read_episode(path).scene
        assert scene.render_split == "unseen_class"
        assert all(get_category(o.category).split == "held_out" for o in scene.objects)
    for path in (tmp_path / "i").glob("*.mcap"):
        scene = read_episode(path).scene
        assert all(get_category(o.category).split == "train" and o.instance >= HELD_OUT_INSTANCE_START
                   for o in scene.objects)


@pytest.mark.slow
def test_states_per_scene_sets_how_many_states_each_episode_holds(tmp_path):
    assert sim_render.main(["--scenes", "1", "--seed", "5", "--out", str(tmp_path), "--states-per-scene", "12"]) == 0
    episode = read_episode(sorted(tmp_path.glob("*.mcap"))[0])
    assert len(episode.joints) == 12
    summary = json.loads((tmp_path / "sim_render.json").read_text())
    assert summary["config"]["episode"]["configurations"]["n_states"] == 12
