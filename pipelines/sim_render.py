"""Simulated scenes -> MCAP episodes (one per scene).

    python -m pipelines.sim_render --scenes 200 --seed 0 --split train --out datasets/sim_train --workers 2

Every colour image is stored with the depth and segmentation of the same render call. The depth
goes through a D435-like noise model (``lapp_sim.depth_noise``; ``--depth-noise none`` stores the
exact depth, in mm) drawn from its own stream of the scene seed, so the colour images, states and
labels do not depend on it; its parameters are part of the config and of each episode's producer
record (``depth_noise``, JSON).

``--split twin --rig FILE`` renders the twin of a real set-up (``configs/rigs/*.yaml``,
``lapp_sim.rig``): its table, a subset of its objects per scene, and its calibrated camera, every
frame's pose perturbed within ``--config``'s ``camera_perturbation``. The rig's content is part of
the config hash and its file name of each episode's producer record (``rig``); a run without
``--rig`` hashes, and writes, exactly what it did before rigs existed.

Scene ``i`` uses a seed derived from (``--seed``, split, ``i``), so any scene can be redone
alone and the output does not depend on ``--workers`` or ``--executor`` (a process pool, or Ray
with ``--executor ray [--ray-address ADDR]``: ``pipelines.executor``). A scene that fails is
logged with its seeds and its worker's traceback, and listed in the summary's ``scenes_failed``. Episodes are written to
``<name>.partial-<pid>`` and renamed when complete, so a file under its final name is always
a finished episode.

A rerun resumes: an existing episode is kept only when it reads back cleanly (CRCs included)
and was made with this run's config (its producer ``config_hash``); a corrupt one, or one of
another config (say another ``--states-per-scene``), is rendered again, with a log line per
file. Leftovers of killed runs are removed, but only once their process is gone, so two runs
into one folder do not break each other (same config: both succeed, the folder is what one
run makes).

A run of another config into a folder that a run is writing refuses in one line
(``lapp_data.files.config_writers``) instead of replacing that run's episodes under it.

``DIR/sim_render.json`` records the config, its hash and what the folder holds for that config:
``episodes``, ``states`` and ``fraction_states_touching_an_object`` count every complete
episode of this config, split and seed in the folder, whichever run made it, so the same config
and seed give the same bytes whatever the machine, its load or the run's history.
``DIR/sim_render.run.json`` holds ``PER_RUN_FIELDS``: this run's timings and what it rendered
or kept. DVC does not hash it (``.dvcignore``; ``lapp_data.files.run_record_path``).
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import time
from contextlib import closing
from dataclasses import replace
from pathlib import Path

from lapp_data.bounds import MAX_FRAMES_PER_SCENE, MAX_SCENES, MAX_STATES_PER_SCENE
from lapp_data.cli import UserInputError, command_parser, setup_logging, user_errors
from lapp_data.episode import EpisodeError, read_episode
from lapp_data.files import config_writers, run_record_path, tmp_path
from lapp_data.specs import from_dict, to_dict
from lapp_data.splits import SIM_RENDER_SPLITS
from lapp_sim.depth_noise import DEPTH_NOISE_PRESETS, DepthNoiseConfig
from lapp_sim.rig import load_rig
from pipelines.common import (
    config_hash,
    int_at_least,
    load_yaml_config,
    producer_info,
    remove_leftovers,
    write_json_atomic,
)
from pipelines.executor import (
    ExecutorConfig,
    TaskFailure,
    add_executor_arguments,
    executor_config,
    log_failures,
    map_jobs,
)

log = logging.getLogger("pipelines.sim_render")

SUMMARY_NAME = "sim_render.json"
PER_RUN_FIELDS = ("scenes_rendered", "scenes_kept", "scenes_replaced", "seconds", "scenes_per_second",
                  "seconds_by_phase")
"""The run record's fields (``sim_render.run.json``): about this run rather than the folder, they
differ between an uninterrupted run and a resumed one (timings, and which episodes this run made)."""

LEFTOVER_PATTERNS = ("sim-*.mcap.partial-*", f".{SUMMARY_NAME}.*tmp-*", ".sim_render.run.json.*tmp-*")
"""What a killed run of this stage leaves (an episode or the summary being written); only
these names are cleaned up, and only once their writer process is gone."""

_STATE: dict = {}


def _init_worker(config, seed: int, producer: dict) -> None:
    _STATE.update(config=config, seed=seed, producer=producer, sampler=config.scene_sampler())


def _run(job: tuple[int, str]):
    """Render one scene (in a worker); an exception becomes the executor's ``TaskFailure``."""
    from lapp_sim.episodes import make_episode  # pybullet (via lapp_sim.world): in workers only

    index, path = job
    s = _STATE
    return make_episode(index, s["seed"], s["config"], Path(path), s["producer"], sampler=s["sampler"])


def failure_record(failure: TaskFailure, config, seed: int) -> dict:
    """A failed scene as the summary lists it (logged): which scene, its seeds, the error and the traceback."""
    from lapp_sim.episodes import scene_seed  # pybullet (via lapp_sim.world): only when a scene failed

    index, path = failure.job
    return failure.record(log, index=index, path=path, seed=seed, scene_seed=scene_seed(seed, config.split, index))


def episode_path(out: Path, split: str, seed: int, index: int) -> Path:
    return out / f"sim-{split}-s{seed}-{index:06d}.mcap"


def _episode_index(path: Path, split: str, seed: int) -> int | None:
    """The scene index in an episode name this split and seed would write, else None."""
    match = re.fullmatch(rf"sim-{re.escape(split)}-s{re.escape(str(seed))}-(\d{{6,}})\.mcap", path.name)
    return int(match.group(1)) if match else None


# --- arguments --------------------------------------------------------------------------------

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    non_negative = int_at_least(0)
    parser = command_parser("pipelines.sim_render", __doc__)
    parser.add_argument("--scenes", type=int_at_least(1, MAX_SCENES), required=True,
                        help="how many scenes to render (one episode each)")
    parser.add_argument("--seed", type=non_negative, default=0,
                        help="dataset seed; scene i's seeds derive from (seed, split, i) (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="folder of the episodes (created; a rerun resumes)")
    parser.add_argument("--split", choices=SIM_RENDER_SPLITS,
                        help="which objects the scenes draw: the training classes, unseen instances, unseen classes "
                             "or a rig's twin (default train)")
    parser.add_argument("--frames-per-scene", type=int_at_least(1, MAX_FRAMES_PER_SCENE), help="camera views per scene")
    parser.add_argument("--states-per-scene", type=int_at_least(1, MAX_STATES_PER_SCENE),
                        help="joint states per scene (configurations.n_states; the paper: about 40)")
    parser.add_argument("--depth-noise", choices=DEPTH_NOISE_PRESETS,
                        help="noise model of the stored depth: d435 (a RealSense D435's errors, the default) or none "
                             "(the renderer's exact depth, in mm); overrides --config's depth_noise")
    parser.add_argument("--config", type=Path, help="YAML with EpisodeConfig fields (sampler, configurations, ...)")
    parser.add_argument("--rig", type=Path,
                        help="a rig file (configs/rigs/*.yaml, lapp_sim.rig): render the twin split on that real "
                             "set-up's table, objects and calibrated camera, each frame's camera perturbed within "
                             "--config's camera_perturbation")
    parser.add_argument("--start", type=int_at_least(0, MAX_SCENES), default=0, help="first scene index (to extend a dataset)")
    add_executor_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging, and the traceback of an error")
    return parser.parse_args(argv)


def episode_config(args: argparse.Namespace):
    """The EpisodeConfig of this run: ``--config`` YAML, then the command-line overrides."""
    from lapp_sim.episodes import EpisodeConfig  # pybullet (via lapp_sim.world): not before the arguments are read

    data = load_yaml_config(args.config) if args.config else {}
    config = from_dict(EpisodeConfig, data, str(args.config or "config"))
    if args.split is not None:
        config = replace(config, split=args.split)
    if args.frames_per_scene is not None:
        config = replace(config, frames_per_scene=args.frames_per_scene)
    if args.states_per_scene is not None:
        config = replace(config, configurations=replace(config.configurations, n_states=args.states_per_scene))
    if args.depth_noise is not None:
        config = replace(config, depth_noise=DepthNoiseConfig.preset(args.depth_noise))
    if args.rig is not None:
        if config.split != "twin":
            raise UserInputError(f"--rig {args.rig}: a rig renders the twin split only (--split twin), "
                                 f"got split {config.split!r}")
        config = replace(config, rig=load_rig(args.rig))
    return config


# --- the output folder ------------------------------------------------------------------------

def prepare_output(out: Path) -> None:
    """Make ``out`` and check it can be written, before any scene is rendered; then remove
    what killed runs left there (never a live run's files).

    A path that is a file, or a folder this user cannot write, is one clear error here rather
    than a traceback for every scene later.
    """
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = tmp_path(out / SUMMARY_NAME)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise UserInputError(f"--out {out}: cannot write there ({exc.strerror or exc})") from exc
    remove_leftovers(out, LEFTOVER_PATTERNS, log)


def _existing_episode(path: Path, index: int, sha: str):
    """(counts, None) when ``path`` is an intact episode of this config, else (None, why not)."""
    from lapp_sim.episodes import EpisodeResult  # pybullet (via lapp_sim.world): only to resume

    try:
        episode = read_episode(path)  # checks every CRC: a flipped bit is found here, not in training
    except EpisodeError as exc:
        return None, f"corrupt or unreadable ({exc})"
    made_with = episode.producer.get("config_hash")
    if episode.producer.get("stage") != "sim_render" or made_with != sha:
        return None, (f"made with another config (config_hash {str(made_with)[:12]}, "
                      f"this run's {sha[:12]})")
    return EpisodeResult.of_episode(index, episode), None


def survey(out: Path, split: str, seed: int, sha: str) -> tuple[dict, dict[int, tuple[Path, str]]]:
    """What the folder already holds for this split and seed: index -> counts of each episode
    this config made, and index -> (path, reason) of each that it did not make or that is corrupt."""
    good, bad = {}, {}
    for path in sorted(out.glob(f"sim-{split}-s{seed}-*.mcap")):
        index = _episode_index(path, split, seed)
        if index is None or not path.is_file():
            continue
        counts, reason = _existing_episode(path, index, sha)
        if counts is None:
            bad[index] = (path, reason)
        else:
            good[index] = counts
    return good, bad


# --- rendering and the summary ----------------------------------------------------------------

def render(todo: list[tuple[int, str]], executor: ExecutorConfig, config, seed: int,
           producer: dict) -> tuple[list, list]:
    """Render ``todo`` ((index, path) jobs); returns (results, failures), each by scene index."""
    results, failures = [], []
    with closing(map_jobs(_run, todo, executor, ordered=False, initializer=_init_worker,
                          initargs=(config, seed, producer), desc="sim_render", unit="scene")) as outcomes:
        for result in outcomes:
            if isinstance(result, TaskFailure):
                failures.append(failure_record(result, config, seed))
            else:
                results.append(result)
    return sorted(results, key=lambda r: r.index), sorted(failures, key=lambda f: f["index"])


def summarise(config_dict: dict, sha: str, producer: dict, requested: int, episodes: list, not_counted: dict,
              failures: list) -> dict:
    """The folder summary: the config, and every episode of it that the folder holds."""
    states = sum(e.n_states for e in episodes)
    touching = sum(e.n_touching for e in episodes)
    return {"config": config_dict, "config_hash": sha, "producer": producer, "scenes_requested": requested,
            "episodes": len(episodes), "states": states,
            "fraction_states_touching_an_object": touching / states if states else None,
            "scenes_failed": failures, "episodes_not_counted": not_counted}


def run_record(sha: str, rendered: list, kept: int, replaced: dict, elapsed: float) -> dict:
    """This run's own figures (``PER_RUN_FIELDS``), for ``sim_render.run.json``."""
    phases: dict[str, float] = {}
    for r in rendered:
        for k, v in r.seconds.items():
            phases[k] = phases.get(k, 0.0) + v
    record = {"scenes_rendered": len(rendered), "scenes_kept": kept, "scenes_replaced": replaced,
              "seconds": elapsed, "scenes_per_second": len(rendered) / elapsed if rendered else None,
              "seconds_by_phase": phases}
    return {"config_hash": sha, **record}


def render_into(args, config, executor: ExecutorConfig, sha: str, config_dict: dict, producer: dict):
    """Resume the folder: keep its good episodes of this config, render the rest, write the summaries."""
    requested = range(args.start, args.start + args.scenes)
    good, bad = survey(args.out, config.split, args.seed, sha)
    for index, (path, reason) in sorted(bad.items()):
        if index in requested:
            log.info("%s: %s; rendering it again", path.name, reason)
        else:
            log.warning("%s: %s; outside --start/--scenes, so neither rendered again nor counted", path.name, reason)
    todo = [(i, str(episode_path(args.out, config.split, args.seed, i))) for i in requested if i not in good]
    kept = len(requested) - len(todo)
    log.info("%d scenes requested, %d already complete, %d to render", len(requested), kept, len(todo))

    start = time.perf_counter()
    results, failures = render(todo, executor, config, args.seed, producer)
    elapsed = time.perf_counter() - start

    episodes = {**good, **{r.index: r for r in results}}
    replaced = {bad[i][0].name: bad[i][1] for i in requested if i in bad and i in episodes}
    not_counted = {path.name: reason for i, (path, reason) in sorted(bad.items()) if i not in episodes}
    summary = summarise(config_dict, sha, producer, len(requested), [episodes[i] for i in sorted(episodes)],
                        not_counted, failures)
    write_json_atomic(args.out / SUMMARY_NAME, summary)
    write_json_atomic(run_record_path(args.out / SUMMARY_NAME), run_record(sha, results, kept, replaced, elapsed))
    return summary, results, failures, elapsed


@user_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    config = episode_config(args)
    executor = executor_config(args)
    config_dict = {"seed": args.seed, "episode": config.record()}
    sha = config_hash(config_dict)
    # the noise parameters also sit in every episode's producer record, readable without the config
    extra = {"depth_noise": json.dumps(to_dict(config.depth_noise), sort_keys=True)}
    if args.rig is not None:
        extra["rig"] = args.rig.name  # which set-up, for a reader; its content is in the config hash
    producer = producer_info("sim_render", sha, **extra)

    prepare_output(args.out)
    with config_writers(args.out, "sim_render", sha):
        summary, results, failures, elapsed = render_into(args, config, executor, sha, config_dict, producer)
    # again at the end: a killed writer still dying (in a system call, or not yet reaped) when this
    # run began is gone by now
    remove_leftovers(args.out, LEFTOVER_PATTERNS, log)
    if results:
        rendered_states = sum(r.n_states for r in results)
        log.info("rendered %d scenes (%d states) in %.1f s (%.2f scenes/s)", len(results), rendered_states,
                 elapsed, len(results) / elapsed)
    if summary["states"]:
        log.info("%s: %d episodes of this config; %.1f%% of %d states touch an object", args.out,
                 summary["episodes"], 100 * summary["fraction_states_touching_an_object"], summary["states"])
    if failures:
        log_failures(log, failures, "path")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
