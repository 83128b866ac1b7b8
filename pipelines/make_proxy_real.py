"""Proxy-real recordings of a rig: RealSense Viewer ROS 1 bags plus label files, for ``ingest_real``.

    python -m pipelines.make_proxy_real --rig configs/rigs/xarm7_d435_table.yaml --scenes 20 --out DIR

There are no real recordings here, so the sim-to-real gap is measured on a proxy that takes
exactly the path a recording takes: each scene of the rig becomes ``DIR/proxy_NNNNN.bag`` (the
Viewer's layout with the arm's joint states, ``lapp_sim.proxy_bag``) and ``proxy_NNNNN.labels.yaml``
(``lapp_sim.proxy_real.scene_labels``: the home configuration the frames were taken in, then the
sampled states), which
``python -m pipelines.ingest_real --input DIR`` reads like any recording. It is a proxy, not real
data: the frames come from a second renderer (OpenGL through EGL, lit from outside the training
range: ``lapp_sim.proxy_render``) with a camera's artefacts (``lapp_sim.sensor_artefacts``), and
the scenes are the rig's twin scenes, drawn from their own seed stream. ``DIR/make_proxy_real.json``
says so, with the config and its hash.

Which recordings are held out is the label files' ``split``: the last ``--test-scenes`` scenes
are ``test`` and the ``--val-scenes`` before them ``val``, the rest ``train`` (a real dataset of
twenty-odd recordings is split by hand too; a hash could leave its test split empty).

Beside each recording, ``proxy_NNNNN.truth.json`` keeps what no recording holds: the true scene
(``SceneSpec``, with every object's pose, the rig's table and the calibrated camera). ``ingest_real``
never reads it; ``planning.plan_eval --truth DIR`` builds its worlds from it, so plans that LACO
makes from the proxy frames are judged by the scene they show.

Scene ``i`` uses a seed derived from (``--seed``, ``i``) apart from every sim and twin scene. Each
file appears whole (``lapp_data.files``); the bag is written last, so a recording whose bag is
there has its label file and its truth beside it.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np
import yaml

from lapp_data.cli import user_errors
from lapp_data.files import tmp_path, write_json_atomic, write_text_atomic
from lapp_data.specs import to_dict
from lapp_sim.episodes import EpisodeConfig
from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations
from lapp_sim.proxy_bag import JOINTS_TOPIC, write_viewer_bag
from lapp_sim.proxy_real import TRUTH_SUFFIX, ProxyRealConfig, capture_scene, scene_labels
from lapp_sim.rig import load_rig
from pipelines.common import config_hash, producer_info

log = logging.getLogger("pipelines.make_proxy_real")

STAGE = "make_proxy_real"
SUMMARY_NAME = f"{STAGE}.json"
PROXY_SCENE_STREAM = 0x50524F58
"""The seed stream of proxy scenes (``SeedSequence([seed, PROXY_SCENE_STREAM, i])``): apart from
``sim_render``'s split codes, so no proxy scene is a twin scene of the same seed."""
JOINTS_STREAM = 4
"""The scene seed's stream for the labelled joint states (``lapp_sim.proxy_real`` uses 3)."""
PROXY_STATEMENT = ("A PROXY for real recordings, not real data: rig twin scenes rendered by pybullet's EGL "
                   "(OpenGL) renderer instead of TinyRenderer, lit from 12-30 deg elevation (training: 35-85), "
                   "with sensor artefacts (calibration error, motion blur, exposure and white balance, noise, JPEG, "
                   "D435 depth); labels from the simulator's ground truth.")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    def positive(text: str) -> int:
        value = int(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
        return value

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True)
    parser.add_argument("--scenes", type=positive, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames-per-scene", type=positive, default=ProxyRealConfig().frames_per_scene)
    parser.add_argument("--states-per-scene", type=positive, default=ConfigurationSamplerConfig().n_states)
    parser.add_argument("--val-scenes", type=int, default=0,
                        help="scenes labelled split: val (before the test scenes; default 0)")
    parser.add_argument("--test-scenes", type=int, default=0,
                        help="the last scenes, labelled split: test (default 0: every split by hash at build_shards)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    for flag in ("val_scenes", "test_scenes"):
        if getattr(args, flag) < 0:
            parser.error(f"--{flag.replace('_', '-')}: must be >= 0, got {getattr(args, flag)}")
    if args.val_scenes + args.test_scenes > args.scenes:
        parser.error(f"--val-scenes {args.val_scenes} + --test-scenes {args.test_scenes} exceed --scenes {args.scenes}")
    return args


def scene_name(index: int) -> str:
    return f"proxy_{index:05d}"


def scene_split(index: int, scenes: int, val_scenes: int, test_scenes: int) -> str:
    """The label file's ``split`` of scene ``index``: the last ``test_scenes`` test, the ``val_scenes``
    before them val, the rest train."""
    if index >= scenes - test_scenes:
        return "test"
    return "val" if index >= scenes - test_scenes - val_scenes else "train"


def write_scene(out: Path, index: int, seed: int, episode: EpisodeConfig, proxy: ProxyRealConfig,
                states: ConfigurationSamplerConfig, split: str | None = None) -> None:
    """One scene's recording: the truth, the label file, then the bag (each file whole)."""
    rig = episode.rig
    scene_seed = int(np.random.SeedSequence([seed, PROXY_SCENE_STREAM, index]).generate_state(1)[0])
    spec = episode.scene_sampler().sample(scene_seed)
    sampled = sample_configurations(spec, np.random.default_rng([scene_seed, JOINTS_STREAM]), states).q
    joints = np.vstack([np.asarray(spec.robot.home, dtype=np.float64), sampled])
    name = scene_name(index)
    write_text_atomic(out / f"{name}{TRUTH_SUFFIX}", spec.to_json(indent=1))
    labels = scene_labels(spec, rig.camera.camera_spec(), joints, {"topic": JOINTS_TOPIC}, split)
    write_text_atomic(out / f"{name}.labels.yaml", yaml.safe_dump(labels, sort_keys=False))
    bag = out / f"{name}.bag"
    partial = tmp_path(bag)
    write_viewer_bag(partial, capture_scene(spec, rig, proxy), rig.camera.render_intrinsics(), joints)
    partial.replace(bag)


@user_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    rig = load_rig(args.rig)
    episode = EpisodeConfig(split="twin", rig=rig)
    proxy = ProxyRealConfig(frames_per_scene=args.frames_per_scene)
    states = ConfigurationSamplerConfig(n_states=args.states_per_scene)
    config = {"seed": args.seed, "scenes": args.scenes, "val_scenes": args.val_scenes, "test_scenes": args.test_scenes,
              "rig": to_dict(rig), "proxy": to_dict(proxy),
              "configurations": to_dict(states)}
    sha = config_hash(config)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    for index in range(args.scenes):
        split = scene_split(index, args.scenes, args.val_scenes, args.test_scenes) \
            if args.val_scenes or args.test_scenes else None
        write_scene(args.out, index, args.seed, episode, proxy, states, split)
        log.info("%s: %d frames, %d labelled states", scene_name(index), proxy.frames_per_scene, states.n_states + 1)
    elapsed = time.perf_counter() - start
    write_json_atomic(args.out / SUMMARY_NAME, {"what": PROXY_STATEMENT, "producer": producer_info(STAGE, sha),
                                                "config": config, "config_hash": sha,
                                                "recordings": [scene_name(i) for i in range(args.scenes)],
                                                "seconds": round(elapsed, 1)}, indent=2)
    log.info("wrote %d proxy recordings to %s in %.1f s", args.scenes, args.out, elapsed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
