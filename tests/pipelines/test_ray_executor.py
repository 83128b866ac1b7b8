"""The data stages on Ray (``--executor ray``): the same bytes as the process pool, resumable, and
a failed task reported with its scene, seeds and the worker's traceback.

One local Ray instance (2 CPUs) serves the module; it is started by ``pipelines.executor.start_ray``,
the stages' own code, and the stages reuse it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines import build_shards, executor, make_proxy_real, sim_render
from tests.support.shards import write_test_episodes
from tests.support.paths import ROOT

RIG = ROOT / "configs" / "rigs" / "xarm7_d435_table.yaml"
RAY = ["--executor", "ray", "--workers", "2"]


@pytest.fixture(scope="module")
def ray_instance():
    import ray  # in the test extra; a missing Ray is tested below
    assert executor.start_ray(executor.ExecutorConfig("ray", workers=2))
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
    yield ray
    ray.shutdown()


def _render(out: Path, *extra: str, scenes: int = 3) -> int:
    return sim_render.main(["--scenes", str(scenes), "--seed", "5", "--states-per-scene", "8", "--out", str(out),
                            *extra])


def _bytes(folder: Path, pattern: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob(pattern)) if p.is_file()}


@pytest.fixture(scope="module")
def pool_episodes(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pool") / "episodes"
    assert _render(out, "--workers", "2") == 0
    return out


@pytest.mark.slow
def test_sim_render_on_ray_writes_the_pools_bytes_and_resumes(ray_instance, pool_episodes, tmp_path):
    out = tmp_path / "ray"
    assert _render(out, *RAY) == 0
    expected = _bytes(pool_episodes, "*.mcap")
    assert len(expected) == 3 and _bytes(out, "*.mcap") == expected  # no wall-clock time in an episode
    first = json.loads((out / "sim_render.json").read_text())
    assert first["config_hash"] == json.loads((pool_episodes / "sim_render.json").read_text())["config_hash"]

    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")}
    assert _render(out, *RAY) == 0  # everything complete: nothing rendered
    assert json.loads((out / "sim_render.run.json").read_text())["scenes_rendered"] == 0
    victim = sorted(stamps)[1]
    (out / victim).unlink()
    assert _render(out, *RAY) == 0
    summary, run = (json.loads((out / name).read_text()) for name in ("sim_render.json", "sim_render.run.json"))
    assert (run["scenes_rendered"], run["scenes_kept"], summary["episodes"]) == (1, 2, 3)
    assert {n: t for n, t in stamps.items() if n != victim} == \
        {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap") if p.name != victim}
    assert _bytes(out, "*.mcap") == expected


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pool", "ray"])
def test_a_failing_scene_names_its_seeds_and_carries_the_workers_traceback(ray_instance, pool_episodes, tmp_path,
                                                                           caplog, kind):
    """Scene 1's final name is taken by a folder, so its worker fails when it renames the finished
    episode into place: a real failure inside the (remote) worker, at the worst moment for a partial file."""
    out = tmp_path / kind
    blocked = sim_render.episode_path(out, "train", 5, 1)
    blocked.mkdir(parents=True)
    assert _render(out, "--executor", kind, "--workers", "2") == 1
    failed = json.loads((out / "sim_render.json").read_text())["scenes_failed"]
    assert [(f["index"], f["seed"], f["path"]) for f in failed] == [(1, 5, str(blocked))]
    from lapp_sim.episodes import scene_seed

    assert failed[0]["scene_seed"] == scene_seed(5, "train", 1)
    assert failed[0]["reason"].startswith("IsADirectoryError")
    trace = failed[0]["traceback"]
    assert "Traceback (most recent call last)" in trace and "make_episode" in trace and "os.replace" in trace
    assert failed[0]["worker"].startswith("pid ") and f"pid {os.getpid()} " not in failed[0]["worker"]
    errors = "\n".join(r.getMessage() for r in caplog.records if r.levelname == "ERROR")
    assert f"scene 1 (seed 5, scene seed {failed[0]['scene_seed']})" in errors and "make_episode" in errors
    written = _bytes(out, "*.mcap")
    assert sorted(written) == sorted(n for n in _bytes(pool_episodes, "*.mcap") if n != blocked.name)
    assert all(written[n] == (pool_episodes / n).read_bytes() for n in written)
    assert not list(out.glob("*partial*")) and not list(blocked.iterdir())


@pytest.mark.slow
def test_sim_render_joins_a_running_cluster_with_ray_address(ray_instance, pool_episodes, tmp_path):
    """Another process joins this module's instance, as a user joins a cluster."""
    address = ray_instance.get_runtime_context().gcs_address
    out = tmp_path / "joined"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "pipelines.sim_render", "--scenes", "1", "--seed", "5",
                           "--states-per-scene", "8", "--out", str(out), "--executor", "ray", "--ray-address", address],
                          env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    name = sim_render.episode_path(out, "train", 5, 0).name
    assert (out / name).read_bytes() == (pool_episodes / name).read_bytes()


@pytest.mark.slow
def test_build_shards_on_ray_writes_the_pools_dataset(ray_instance, tmp_path):
    episodes = tmp_path / "sim_train"
    write_test_episodes(episodes, 9)
    victim = sorted(episodes.glob("*.mcap"))[3]  # a skip in the middle shifts later shards: order must hold
    victim.write_bytes(victim.read_bytes()[:100])
    config = tmp_path / "shards.yaml"
    config.write_text("scenes_per_shard: 3\n")
    outs = {}
    for name, extra in (("pool", ["--workers", "2"]), ("ray", RAY)):
        outs[name] = tmp_path / name
        assert build_shards.main(["--episodes", str(episodes), "--out", str(outs[name]), "--config", str(config),
                                  *extra]) == 1  # the skipped episode
    cards = {k: json.loads((v / "manifest.json").read_text()) for k, v in outs.items()}
    assert cards["pool"] == cards["ray"] and len(cards["ray"]["shards"]) == 3 * 4
    assert [s["episode"] for s in cards["ray"]["skipped_episodes"]] == [f"sim_train/{victim.name}"]
    assert _bytes(outs["pool"], "*") == _bytes(outs["ray"], "*")


def _proxy(out: Path, *extra: str, states: int = 3) -> int:
    return make_proxy_real.main(["--rig", str(RIG), "--scenes", "2", "--frames-per-scene", "1",
                                 "--states-per-scene", str(states), "--out", str(out), *extra])


@pytest.mark.slow
def test_make_proxy_real_on_a_pool_or_ray_equals_serial_and_resumes(ray_instance, tmp_path):
    outs = {"serial": [], "pool": ["--workers", "2"], "ray": RAY}
    for name, extra in outs.items():
        assert _proxy(tmp_path / name, *extra) == 0
    recordings = {name: _bytes(tmp_path / name, "proxy_*") for name in outs}
    assert len(recordings["serial"]) == 6  # a bag, a label file and a truth per scene
    assert recordings["pool"] == recordings["serial"] and recordings["ray"] == recordings["serial"]

    out = tmp_path / "ray"
    summary = json.loads((out / "make_proxy_real.json").read_text())
    assert summary["complete"] and summary["recordings"] == ["proxy_00000", "proxy_00001"]
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("proxy_*")}
    assert _proxy(out, *RAY) == 0
    assert json.loads((out / "make_proxy_real.run.json").read_text())["recordings_written"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("proxy_*")} == stamps
    (out / "proxy_00001.bag").unlink()  # its label file alone is not a recording
    assert _proxy(out, *RAY) == 0
    assert json.loads((out / "make_proxy_real.run.json").read_text())["recordings_written"] == 1
    assert {n: t for n, t in stamps.items() if n.startswith("proxy_00000")} == \
        {p.name: p.stat().st_mtime_ns for p in out.glob("proxy_00000*")}
    assert _bytes(out, "proxy_*") == recordings["serial"]

    # another config: the files under final names are whole but not this config's, so all are redone
    assert _proxy(out, *RAY, states=4) == 0
    again = json.loads((out / "make_proxy_real.json").read_text())
    assert json.loads((out / "make_proxy_real.run.json").read_text())["recordings_written"] == 2
    assert again["config_hash"] != summary["config_hash"]
    assert _bytes(out, "proxy_*.bag") != {n: b for n, b in recordings["serial"].items() if n.endswith(".bag")}
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_a_missing_ray_is_one_line_saying_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "out"
    assert _render(out, "--executor", "ray") == 1
    err = capsys.readouterr().err
    assert err.startswith("error: --executor ray: Ray is not installed") and "pip install 'lapp[ray]'" in err
    assert not out.exists()  # refused before anything is written
    assert _render(out, scenes=1) == 0  # the default, the process pool, needs no Ray


@pytest.mark.parametrize("argv, message", [
    (["--ray-address", "127.0.0.1:1"], "--ray-address 127.0.0.1:1: needs --executor ray"),
    (["--executor", "ray", "--ray-address", "127.0.0.1:1"], "--ray-address 127.0.0.1:1: cannot connect"),
])
def test_a_bad_ray_address_is_one_line_before_anything_is_written(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert _render(out, *argv) == 1
    assert capsys.readouterr().err.startswith(f"error: {message}")
    assert not out.exists()
