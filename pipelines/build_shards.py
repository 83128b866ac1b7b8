"""Episodes -> Parquet shards + manifest.json.

    python -m pipelines.build_shards --episodes datasets/sim_train datasets/sim_test --out datasets/shards

The dataset is staged in a sibling directory and swapped into place only when every shard
and the manifest are written, so an interrupted build never leaves a half dataset behind
and a rerun simply rebuilds. A bad episode is skipped with its reason (file and field);
the rest are built, and the command exits non-zero with a summary.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from lapp_data.episode import EpisodeError, read_episode
from lapp_data.shard_schema import TABLES
from lapp_data.shards import (DatasetStats, ShardConfig, episode_rows, file_sha256, manifest, shard_tables,
                              write_table)
from lapp_data.specs import SpecError, from_dict
from pipelines.common import load_yaml_config, producer_info, write_json_atomic

log = logging.getLogger("pipelines.build_shards")

# What ``_load`` needs besides its job, set by ``_set_context`` before workers fork (they inherit it).
_VOCAB = None
_CONFIG = ShardConfig()


def _set_context(config: ShardConfig, vocab) -> None:
    global _VOCAB, _CONFIG
    _VOCAB, _CONFIG = vocab, config


def _load(job: tuple[str, str, str]):
    """Read one episode and derive its rows (runs in a worker process)."""
    path, scene_id, name = job
    try:
        episode = read_episode(Path(path))
        return episode_rows(episode, scene_id, name, _VOCAB, _CONFIG)
    except (EpisodeError, SpecError, ValueError) as exc:
        return {"episode": name, "reason": str(exc)}


def find_episodes(dirs: list[Path]) -> list[tuple[str, str, str]]:
    jobs, seen = [], {}
    for d in dirs:
        if not d.is_dir():
            raise SystemExit(f"--episodes: {d} is not a directory")
        for path in sorted(d.glob("*.mcap")):
            scene_id = path.stem
            if scene_id in seen:
                raise SystemExit(f"--episodes: scene id {scene_id!r} appears twice: {seen[scene_id]} and {path}")
            seen[scene_id] = path
            jobs.append((str(path), scene_id, f"{d.name}/{path.name}"))
    return jobs


def vocabulary_card() -> dict:
    from lapp_sim.catalog import CATALOG

    return {name: {"split": c.split, "synonyms": list(c.synonyms), "descriptions": list(c.descriptions),
                   "palette": list(c.palette)} for name, c in CATALOG.items()}


def build(episode_dirs: list[Path], out: Path, config: ShardConfig, workers: int = 1) -> tuple[dict, list[dict]]:
    jobs = find_episodes(episode_dirs)
    if not jobs:
        raise SystemExit(f"--episodes: no *.mcap episodes in {', '.join(map(str, episode_dirs))}")
    staging = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    stats, shards, skipped, buffer = DatasetStats(), [], [], []

    def flush() -> None:
        if not buffer:
            return
        index = len(shards) // len(TABLES)
        for name, table in shard_tables(buffer).items():
            path = staging / f"{name}-{index:05d}.parquet"
            write_table(table, path, name, config.compression)
            shards.append({"table": name, "path": path.name, "rows": table.num_rows, "sha256": file_sha256(path)})
        buffer.clear()

    try:
        from lapp_sim.catalog import vocabulary

        _set_context(config, vocabulary())
        if workers > 1:
            # fork, not spawn: a forked worker has the parent's imports (numpy, pyarrow, protobuf)
            # and context and starts in milliseconds; a spawned one re-imports them, ~0.3 s per
            # worker, as long as reading hundreds of episodes. Workers only read files and compute.
            pool = mp.get_context("fork").Pool(workers)
            results = pool.imap(_load, jobs, chunksize=16)
        else:
            pool = None
            results = map(_load, jobs)
        for result in tqdm(results, total=len(jobs), desc="build_shards", unit="episode"):
            if isinstance(result, dict):
                log.error("skipped %s: %s", result["episode"], result["reason"])
                skipped.append(result)
                continue
            stats.add(result)
            buffer.append(result)
            if len(buffer) >= config.scenes_per_shard:
                flush()
        flush()
        if pool is not None:
            pool.close()
            pool.join()
        card = manifest(config, stats, shards, vocabulary_card(), producer_info("build_shards", config.hash()),
                        skipped)
        write_json_atomic(staging / "manifest.json", card)
        _swap_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return card, skipped


def _swap_into_place(staging: Path, out: Path) -> None:
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        os.replace(out, old)
    os.replace(staging, out)
    shutil.rmtree(old, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="directories of *.mcap episodes")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", type=Path, help="YAML with ShardConfig fields (scenes_per_shard, prompts, ...)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, help="prompt sampling seed (overrides the config)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    data = load_yaml_config(args.config) if args.config else {}
    if args.seed is not None:
        data["seed"] = args.seed
    config = from_dict(ShardConfig, data, str(args.config or "config"))
    card, skipped = build(args.episodes, args.out, config, args.workers)
    counts = card["counts"]
    log.info("wrote %s: %d shards, scenes per split %s, samples per split %s, y_l rate %.3f",
             args.out, len(card["shards"]), counts["scenes"], counts["samples"], counts["collision_rate"]["y_l"])
    if skipped:
        log.error("%d episode(s) skipped:\n%s", len(skipped),
                  "\n".join(f"  {s['episode']}: {s['reason']}" for s in skipped))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
