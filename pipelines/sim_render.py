"""Simulated scenes -> MCAP episodes (one per scene).

    python -m pipelines.sim_render --scenes 200 --seed 0 --split train --out datasets/sim_train --workers 2

Scene ``i`` uses a seed derived from (``--seed``, split, ``i``), so any scene can be redone
alone and the output does not depend on ``--workers``. A rerun skips complete episodes;
episodes are written to a temporary name and renamed when complete. ``DIR/sim_render.json``
records the config, its hash and the label balance of the run.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
import time
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from lapp_data.episode import is_complete_episode
from lapp_data.specs import from_dict, to_dict
from pipelines.common import config_hash, load_yaml_config, producer_info, write_json_atomic

log = logging.getLogger("pipelines.sim_render")

_STATE: dict = {}


def _init_worker(config, seed: int, producer: dict) -> None:
    from lapp_sim.sampler import SceneSampler

    _STATE.update(config=config, seed=seed, producer=producer, sampler=SceneSampler(config.sampler_config()))


def _run(job: tuple[int, str]):
    from lapp_sim.episodes import make_episode

    index, path = job
    s = _STATE
    try:
        return make_episode(index, s["seed"], s["config"], Path(path), s["producer"], sampler=s["sampler"])
    except Exception as exc:  # one bad scene must not stop the run; it is reported and the run fails
        log.exception("scene %d failed", index)
        return {"index": index, "path": path, "reason": f"{type(exc).__name__}: {exc}"}


def episode_path(out: Path, split: str, seed: int, index: int) -> Path:
    return out / f"sim-{split}-s{seed}-{index:06d}.mcap"


def main(argv: list[str] | None = None) -> int:
    from lapp_sim.episodes import EpisodeConfig

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--split", choices=["train", "unseen_instance", "unseen_class", "twin"])
    parser.add_argument("--frames-per-scene", type=int)
    parser.add_argument("--states-per-scene", type=int,
                        help="joint states per scene (configurations.n_states; the paper: about 40)")
    parser.add_argument("--config", type=Path, help="YAML with EpisodeConfig fields (sampler, configurations, ...)")
    parser.add_argument("--start", type=int, default=0, help="first scene index (to extend a dataset)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    data = load_yaml_config(args.config) if args.config else {}
    config = from_dict(EpisodeConfig, data, str(args.config or "config"))
    if args.split:
        config = replace(config, split=args.split)
    if args.frames_per_scene:
        config = replace(config, frames_per_scene=args.frames_per_scene)
    if args.states_per_scene:
        config = replace(config, configurations=replace(config.configurations, n_states=args.states_per_scene))
    config_dict = {"seed": args.seed, "episode": to_dict(config)}
    sha = config_hash(config_dict)
    producer = producer_info("sim_render", sha)

    args.out.mkdir(parents=True, exist_ok=True)
    for stale in args.out.glob("*.partial-*"):
        stale.unlink()  # left by a killed run; never a complete episode
    jobs = [(i, str(episode_path(args.out, config.split, args.seed, i))) for i in range(args.start, args.start + args.scenes)]
    todo = [j for j in jobs if not is_complete_episode(Path(j[1]))]
    log.info("%d scenes requested, %d already complete, %d to render", len(jobs), len(jobs) - len(todo), len(todo))

    start = time.perf_counter()
    results, failures = [], []
    if args.workers > 1 and len(todo) > 1:
        with mp.get_context("spawn").Pool(args.workers, _init_worker, (config, args.seed, producer)) as pool:
            iterator = pool.imap_unordered(_run, todo)
            for result in tqdm(iterator, total=len(todo), desc="sim_render", unit="scene"):
                (failures if isinstance(result, dict) else results).append(result)
    else:
        _init_worker(config, args.seed, producer)
        for job in tqdm(todo, desc="sim_render", unit="scene"):
            result = _run(job)
            (failures if isinstance(result, dict) else results).append(result)
    elapsed = time.perf_counter() - start

    states = sum(r.n_states for r in results)
    touching = sum(r.n_touching for r in results)
    phases: dict[str, float] = {}
    for r in results:
        for k, v in r.seconds.items():
            phases[k] = phases.get(k, 0.0) + v
    summary = {"config": config_dict, "config_hash": sha, "producer": producer, "scenes_requested": len(jobs),
               "scenes_rendered": len(results), "scenes_failed": failures, "states": states,
               "fraction_states_touching_an_object": touching / states if states else None,
               "seconds": elapsed, "scenes_per_second": len(results) / elapsed if results else None,
               "seconds_by_phase": phases}
    write_json_atomic(args.out / "sim_render.json", summary)
    if states:
        log.info("rendered %d scenes in %.1f s (%.2f scenes/s); %.1f%% of %d states touch an object",
                 len(results), elapsed, len(results) / elapsed, 100 * touching / states, states)
    if failures:
        log.error("%d scene(s) failed:\n%s", len(failures), "\n".join(f"  {f['path']}: {f['reason']}" for f in failures))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
