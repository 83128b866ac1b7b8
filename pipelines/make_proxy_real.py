"""Proxy-real recordings of a rig: RealSense recordings (``.db3`` or ``.bag``) plus label files, for ``ingest_real``.

    python -m pipelines.make_proxy_real --rig configs/rigs/xarm7_d435_table.yaml --scenes 20 --out DIR [--format db3]

There are no real recordings here, so the sim-to-real gap is measured on a proxy that takes
exactly the path a recording takes: each scene of the rig becomes ``DIR/proxy_NNNNN.bag`` (the
Viewer's layout with the arm's joint states, ``lapp_sim.proxy_bag``) and ``proxy_NNNNN.labels.yaml``
(``lapp_sim.proxy_real.scene_labels``: the home configuration the frames were taken in, then the
sampled states). With ``--format db3`` it becomes ``DIR/proxy_NNNNN.db3`` instead, written by
librealsense's own recorder as the current SDK records a camera (``lapp_sim.proxy_db3``), with the
joint states where a user of such a recording keeps them, ``proxy_NNNNN.joints.csv`` beside it (row 0
the capture configuration, named by the label file's ``joint_states: {csv: ..., capture_row: 0}``);
the frames, labels and truth are the same. ``make run`` writes ``.db3`` (``params.yaml``
``sim2real.proxy_format``: what a D435 records). librealsense's recorder stamps the wall clock, so
each ``.db3`` is made canonical (``lapp_data.realsense.canonical``: the frames' own timestamps), and a
seed's recordings are the same bytes every run in either format; ``--format db3`` needs pyrealsense2
(without it, one line before anything is written). ``python -m pipelines.ingest_real --input DIR``
reads either folder like any recordings. It is a proxy, not real
data: the frames come from a second renderer (OpenGL through EGL, lit from outside the training
range: ``lapp_sim.proxy_render``) with a camera's artefacts (``lapp_sim.sensor_artefacts``), and
the scenes are the rig's twin scenes, drawn from their own seed stream. ``DIR/make_proxy_real.json``
says so, with the config and its hash.

Which recordings are held out is the label files' ``split``: the first ``--test-scenes`` scenes are
``test`` and the ``--val-scenes`` after them ``val``, the rest ``train`` (a real dataset of
twenty-odd recordings is split by hand too; a hash could leave its test split empty). A scene's
split does not depend on ``--scenes``, so a larger ``--scenes`` adds training recordings.

Beside each recording, ``proxy_NNNNN.truth.json`` keeps what no recording holds: the true scene
(``SceneSpec``, with every object's pose and the rig's table). ``ingest_real`` never reads it;
``planning.plan_eval --truth DIR`` builds its worlds from it, so plans that LACO makes from the
proxy frames are judged by the scene they show.

Scene ``i`` uses a seed derived from (``--seed``, ``i``) apart from every sim and twin scene, so
the recordings do not depend on ``--workers`` or ``--executor`` (``pool``, or ``ray`` with
``--ray-address``: ``pipelines.executor``). Each file appears whole (``lapp_data.files``); the bag
is written last, so a recording whose bag is there has its truth and label file beside it.

A rerun resumes. A file under its final name is whole, but it may be another config's: the
summary says which. ``make_proxy_real.json`` is rewritten after every finished recording and
lists those of its ``config_hash`` (which covers the seed, rig, renderer and states, not
``--scenes``, so a larger ``--scenes`` extends a folder). A recording is kept when the summary of
this config lists it and its bag and label file are both there; everything else is written
again. A run of another config first rewrites the summary with none listed, so a kill after that
never lets an old recording pass for a new one. Leftover temporary files of dead runs are removed.
A failed scene is logged with its seeds and the worker's traceback, listed in the summary
(``scenes_failed``), and the run exits 1 with the other recordings written. A run of another
config into a folder that a run is writing refuses in one line (``lapp_data.files.config_writers``).
This run's own figures (recordings written, seconds) go to ``make_proxy_real.run.json``, which
DVC does not hash (``lapp_data.files.run_record_path``), so the folder's hashed bytes depend
only on the config and seed.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import yaml

from lapp_data.bounds import MAX_FRAMES_PER_SCENE, MAX_SCENES, MAX_STATES_PER_SCENE
from lapp_data.cli import UserInputError, command_parser, setup_logging, user_errors
from lapp_data.files import config_writers, run_record_path, tmp_path, write_json_atomic, write_text_atomic
from lapp_data.realsense import import_pyrealsense2
from lapp_data.specs import to_dict
from lapp_sim.episodes import EpisodeConfig
from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations
from lapp_sim.proxy_bag import JOINTS_TOPIC, write_viewer_bag
from lapp_sim.proxy_db3 import JOINTS_SUFFIX, joint_states_label, write_joint_csv, write_viewer_db3
from lapp_sim.proxy_real import TRUTH_SUFFIX, ProxyRealConfig, capture_scene, scene_labels
from lapp_sim.rig import load_rig
from pipelines.common import config_hash, int_at_least, producer_info, remove_leftovers
from pipelines.executor import TaskFailure, add_executor_arguments, executor_config, log_failures, map_jobs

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
FORMATS = ("bag", "db3")
"""``--format``: the recording's file (``NAME.bag``, the default, or ``NAME.db3``)."""
LEFTOVER_PATTERNS = (".proxy_*.tmp-*", f".{SUMMARY_NAME}.*tmp-*", f".{STAGE}.run.json.*tmp-*")
"""What a killed run leaves (a label file, bag or summary being written); removed once its writer is gone."""

_STATE: dict = {}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    scenes, some_scenes = int_at_least(1, MAX_SCENES), int_at_least(0, MAX_SCENES)
    parser = command_parser("pipelines.make_proxy_real", __doc__)
    parser.add_argument("--rig", type=Path, required=True)
    parser.add_argument("--scenes", type=scenes, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="dataset seed, >= 0 (default 0)")
    parser.add_argument("--frames-per-scene", type=int_at_least(1, MAX_FRAMES_PER_SCENE),
                        default=ProxyRealConfig().frames_per_scene)
    parser.add_argument("--states-per-scene", type=int_at_least(1, MAX_STATES_PER_SCENE),
                        default=ConfigurationSamplerConfig().n_states)
    parser.add_argument("--format", choices=FORMATS, default=FORMATS[0],
                        help="bag: RealSense Viewer ROS 1 bags with the joint states (default); db3: librealsense "
                             "recordings (rs.recorder, what make run writes) with the joint states in a CSV beside "
                             "each")
    parser.add_argument("--test-scenes", type=some_scenes, default=0,
                        help="the first scenes, labelled split: test (default 0: every split by hash at build_shards)")
    parser.add_argument("--val-scenes", type=some_scenes, default=0,
                        help="scenes labelled split: val, after the test scenes (default 0)")
    add_executor_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    if args.val_scenes + args.test_scenes > args.scenes:
        parser.error(f"--val-scenes {args.val_scenes} + --test-scenes {args.test_scenes} exceed --scenes {args.scenes}")
    return args


def scene_name(index: int) -> str:
    return f"proxy_{index:05d}"


def scene_split(index: int, val_scenes: int, test_scenes: int) -> str | None:
    """The label file's ``split`` of scene ``index``: the first ``test_scenes`` test, the ``val_scenes``
    after them val, the rest train; None (a hash decides) when neither is asked for."""
    if not (val_scenes or test_scenes):
        return None
    return "test" if index < test_scenes else "val" if index < test_scenes + val_scenes else "train"


def proxy_scene_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, PROXY_SCENE_STREAM, index]).generate_state(1)[0])


def recording_suffixes(fmt: str = FORMATS[0]) -> tuple[str, ...]:
    """The files of one recording in ``--format fmt``; the recording itself first."""
    return (f".{fmt}", ".labels.yaml", TRUTH_SUFFIX) + ((JOINTS_SUFFIX,) if fmt == "db3" else ())


def write_scene(out: Path, index: int, seed: int, episode: EpisodeConfig, proxy: ProxyRealConfig,
                states: ConfigurationSamplerConfig, split: str | None = None, fmt: str = FORMATS[0]) -> None:
    """One scene's recording: its truth, (db3: the joint CSV,) the label file, then the recording (each whole)."""
    rig = episode.rig
    scene_seed = proxy_scene_seed(seed, index)
    spec = episode.scene_sampler().sample(scene_seed)
    sampled = sample_configurations(spec, np.random.default_rng([scene_seed, JOINTS_STREAM]), states).q
    joints = np.vstack([np.asarray(spec.robot.home, dtype=np.float64), sampled])
    name = scene_name(index)
    write_text_atomic(out / f"{name}{TRUTH_SUFFIX}", spec.to_json(indent=1))
    if fmt == "db3":
        write_joint_csv(out / f"{name}{JOINTS_SUFFIX}", joints)
    source = joint_states_label(name) if fmt == "db3" else {"topic": JOINTS_TOPIC}
    labels = scene_labels(spec, rig.camera.camera_spec(), joints, source, split)
    write_text_atomic(out / f"{name}.labels.yaml", yaml.safe_dump(labels, sort_keys=False))
    if fmt == "db3":
        write_viewer_db3(out / f"{name}.db3", capture_scene(spec, rig, proxy), rig.camera.render_intrinsics())
        return
    bag = out / f"{name}.bag"
    partial = tmp_path(bag)
    try:
        write_viewer_bag(partial, capture_scene(spec, rig, proxy), rig.camera.render_intrinsics(), joints)
        partial.replace(bag)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def _init_worker(out: Path, seed: int, episode: EpisodeConfig, proxy: ProxyRealConfig,
                 states: ConfigurationSamplerConfig, held_out: tuple[int, int], fmt: str = FORMATS[0]) -> None:
    _STATE.update(out=out, seed=seed, episode=episode, proxy=proxy, states=states, held_out=held_out, fmt=fmt)


def _run(index: int) -> int:
    """Write scene ``index`` (in a worker); an exception becomes the executor's ``TaskFailure``."""
    s = _STATE
    write_scene(s["out"], index, s["seed"], s["episode"], s["proxy"], s["states"], scene_split(index, *s["held_out"]),
                s["fmt"])
    return index


# --- the folder and its summary -----------------------------------------------------------------

def prepare_output(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    remove_leftovers(out, LEFTOVER_PATTERNS, log)


def complete_recordings(out: Path, sha: str, fmt: str = FORMATS[0]) -> set[str]:
    """The recordings of this config in ``out``: listed by its summary of ``sha``, all their files there."""
    try:
        summary = json.loads((out / SUMMARY_NAME).read_text())
    except (OSError, ValueError):
        return set()
    if not isinstance(summary, dict) or summary.get("config_hash") != sha:
        return set()
    listed = summary.get("recordings")
    return {name for name in (listed if isinstance(listed, list) else []) if isinstance(name, str)
            and all((out / f"{name}{suffix}").is_file() for suffix in recording_suffixes(fmt))}


def write_recordings(args, executor, episode, proxy, states, config: dict, sha: str):
    """Keep this config's complete recordings in ``--out``, write the rest, and keep the summary
    current after each; returns (failures, the scenes written or tried, seconds)."""
    recordings = complete_recordings(args.out, sha, args.format)
    todo = [i for i in range(args.scenes) if scene_name(i) not in recordings]
    log.info("%d recordings requested, %d already complete, %d to write", args.scenes, args.scenes - len(todo),
             len(todo))
    failures: list[dict] = []

    def write_summary(**final) -> None:
        write_json_atomic(args.out / SUMMARY_NAME, {
            "what": PROXY_STATEMENT, "producer": producer_info(STAGE, sha), "config": config, "config_hash": sha,
            "scenes_requested": args.scenes, "recordings": sorted(recordings), "scenes_failed": failures,
            **final}, indent=2)

    write_summary(complete=False)  # before any file: from here on the folder lists only this config's recordings
    start = time.perf_counter()
    with closing(map_jobs(_run, todo, executor, ordered=False, initializer=_init_worker,
                          initargs=(args.out, args.seed, episode, proxy, states,
                                    (args.val_scenes, args.test_scenes), args.format), desc=STAGE,
                          unit="recording")) as outcomes:
        for result in outcomes:
            if isinstance(result, TaskFailure):
                failures.append(result.record(log, index=result.job, name=scene_name(result.job), seed=args.seed,
                                              scene_seed=proxy_scene_seed(args.seed, result.job)))
                continue
            recordings.add(scene_name(result))
            write_summary(complete=False)
    elapsed = time.perf_counter() - start
    failures.sort(key=lambda f: f["index"])
    write_summary(complete=not failures)
    write_json_atomic(run_record_path(args.out / SUMMARY_NAME), {
        "config_hash": sha, "recordings_written": len(todo) - len(failures), "seconds": round(elapsed, 1)}, indent=2)
    return failures, todo, elapsed


@user_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    executor = executor_config(args)
    if args.format == "db3":  # librealsense writes them: without it, one line before anything is written
        import_pyrealsense2("make_proxy_real --format db3 (--format bag needs none)")
    rig = load_rig(args.rig)
    episode = EpisodeConfig(split="twin", rig=rig)
    proxy = ProxyRealConfig(frames_per_scene=args.frames_per_scene)
    states = ConfigurationSamplerConfig(n_states=args.states_per_scene)
    # what makes one recording: --scenes is not part of it, so a rerun with more scenes keeps the others
    config = {"seed": args.seed, "val_scenes": args.val_scenes, "test_scenes": args.test_scenes, "rig": to_dict(rig),
              "proxy": to_dict(proxy), "configurations": to_dict(states),
              **({} if args.format == FORMATS[0] else {"format": args.format})}  # the default's hash as before
    sha = config_hash(config)
    prepare_output(args.out)
    with config_writers(args.out, STAGE, sha):
        failures, todo, elapsed = write_recordings(args, executor, episode, proxy, states, config, sha)
    remove_leftovers(args.out, LEFTOVER_PATTERNS, log)
    log.info("wrote %d proxy recordings to %s in %.1f s (%d kept)", len(todo) - len(failures), args.out, elapsed,
             args.scenes - len(todo))
    if failures:
        log_failures(log, failures, "name")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
