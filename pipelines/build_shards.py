"""Episodes -> Parquet shards + manifest.json.

    python -m pipelines.build_shards --episodes datasets/sim_train datasets/sim_test --out datasets/shards

The dataset is staged in a sibling directory and swapped into place only when every shard
and the manifest are written, so an interrupted build never leaves a half dataset behind
and a rerun simply rebuilds. Episodes are read by ``--workers`` processes or by Ray tasks
(``--executor ray``, ``pipelines.executor``), their rows taken in episode order either way, so the
shards are the same bytes. A bad episode is skipped with its reason (file and field);
the rest are built, and the command exits non-zero with a summary.

``--out`` is replaced only when it is absent, empty, or a dataset this tool wrote (its
manifest names the producer stage ``build_shards`` and every file in it is listed there);
anything else, and any ``--out`` inside or around an ``--episodes`` folder, is refused
before a file is touched. When no episode can be read, an existing dataset is kept.

The swap is two renames (``--out`` -> ``.NAME.old-PID``, staging -> ``--out``) made under an
exclusive lock on the parent folder, so concurrent builds into one ``--out`` take turns.
A kill between the renames leaves the old dataset in ``.NAME.old-PID``: the next run, seeing
that process gone, puts it back (or drops it when a new dataset is already in place), and
removes dead builds' ``.NAME.partial-PID`` staging folders. A live build's folders are never
touched.
"""

from __future__ import annotations

import glob
import logging
import os
import shutil
import sys
from contextlib import closing
from pathlib import Path

from lapp_data.cli import UserInputError, command_parser, one_line, setup_logging, user_errors
from lapp_data.episode import EpisodeError, read_episode
from lapp_data.files import folder_lock, pid_alive, remove_dead_leftovers, sha256_file, writer_pid
from lapp_data.shard_schema import TABLES
from lapp_data.shards import DatasetStats, ShardConfig, episode_rows, manifest, shard_tables, write_table
from lapp_data.specs import SpecError, from_dict, read_json
from lapp_sim.catalog import all_categories, vocabulary
from lapp_sim.rig import read_rigs
from pipelines.common import int_at_least, load_yaml_config, producer_info, write_json_atomic
from pipelines.executor import ExecutorConfig, TaskFailure, add_executor_arguments, executor_config, map_jobs

log = logging.getLogger("pipelines.build_shards")

STAGE = "build_shards"
"""The producer stage a manifest must name for ``--out`` to be replaced."""
MANIFEST = "manifest.json"

# What ``_load`` needs besides its job, set by ``_set_context`` before workers fork (they inherit it).
_VOCAB = None
_CONFIG = ShardConfig()


class BuildError(UserInputError):
    """A build that must not start, or must not replace ``--out``; the message names the path."""


def _set_context(config: ShardConfig, vocab) -> None:
    global _VOCAB, _CONFIG
    _VOCAB, _CONFIG = vocab, config


def _relative_reason(reason: str, path: str, name: str) -> str:
    """A skip reason with the episode's absolute path replaced by ``folder/file.mcap``.

    The reasons go into the manifest, which is shared with the dataset: it must not carry
    the building machine's directory layout, and must not differ between two checkouts.
    """
    return reason.replace(path, name)


def _load(job: tuple[str, str, str]):
    """Read one episode and derive its rows (runs in a worker process).

    Whatever one episode raises is that episode's skip, never the build's end: a bad or
    foreign file is named with its field, and an error nobody foresaw (a bug, or input that
    reaches one) is named with its type and asks for a report. Only a lost worker stops the
    build (``TaskFailure`` in ``build``).
    """
    path, scene_id, name = job
    try:
        episode = read_episode(Path(path))
        return episode_rows(episode, scene_id, name, _VOCAB, _CONFIG)
    except (EpisodeError, SpecError, ValueError) as exc:
        return {"episode": name, "reason": _relative_reason(one_line(exc), path, name)}
    except Exception as exc:  # one episode's unforeseen error is its skip, not the build's end
        log.debug("%s: unexpected error", name, exc_info=True)  # -v: the traceback, for the report
        reason = f"unexpected {type(exc).__name__}: {one_line(exc)} (a bug? please report)"
        return {"episode": name, "reason": _relative_reason(reason, path, name)}


def skip_line(skip: dict) -> str:
    """A skipped episode as one line: its reason, prefixed by the episode unless the reason names it first."""
    episode, reason = skip["episode"], skip["reason"]
    return reason if reason.startswith(f"{episode}:") else f"{episode}: {reason}"


def _folder_name(folder: Path) -> str:
    """The folder's own name, also for ``.`` or ``..`` (whose ``Path.name`` is empty or '..')."""
    return Path(os.path.abspath(folder)).name


def find_episodes(dirs: list[Path]) -> list[tuple[str, str, str]]:
    """(absolute path, scene id, ``folder/file.mcap``) of every episode, in a fixed order."""
    jobs, seen = [], {}
    for d in dirs:
        if not d.is_dir():
            raise BuildError(f"--episodes: {d} is not a directory")
        for path in sorted(d.glob("*.mcap")):
            scene_id = path.stem
            if scene_id in seen:
                raise BuildError(f"--episodes: scene id {scene_id!r} appears twice: {seen[scene_id]} and {path}")
            seen[scene_id] = path
            jobs.append((os.path.abspath(path), scene_id, f"{_folder_name(d)}/{path.name}"))
    return jobs


def vocabulary_card() -> dict:
    return {name: {"split": c.split, "synonyms": list(c.synonyms), "descriptions": list(c.descriptions),
                   "palette": list(c.palette)} for name, c in all_categories().items()}


# --- what --out may be ----------------------------------------------------------------------

def check_out_apart_from_episodes(out: Path, episode_dirs: list[Path]) -> None:
    """Refuse an ``--out`` that is, holds or lies inside an ``--episodes`` folder (symlinks resolved).

    Replacing such an ``--out`` would delete the very episodes being read.
    """
    target = out.resolve()
    for folder in episode_dirs:
        source = folder.resolve()
        if target == source or source in target.parents or target in source.parents:
            raise BuildError(f"--out {out}: overlaps --episodes {folder} (replacing it would delete episodes); "
                             "choose an --out outside every episode folder")


def _dataset_manifest(out: Path) -> dict | None:
    """``out``'s manifest when it is a build_shards manifest, else None."""
    try:  # bounded (lapp_data.specs.read_json): a manifest nested 100,000 deep is no dataset, not a traceback
        card = read_json(out / MANIFEST, "the manifest")
    except SpecError:
        return None
    if not isinstance(card, dict) or not isinstance(card.get("producer"), dict):
        return None
    if card["producer"].get("stage") != STAGE or not isinstance(card.get("shards"), list):
        return None
    return card


def check_out_replaceable(out: Path) -> None:
    """Refuse unless ``out`` is absent, an empty folder, or wholly a dataset this tool wrote.

    A dataset's folder holds its manifest and the shards it lists; a file besides those was
    put there by someone else and would be lost with the old dataset.
    """
    if out.is_symlink():
        raise BuildError(f"--out {out}: is a symbolic link; give the folder itself")
    if not out.exists():
        return
    if not out.is_dir():
        raise BuildError(f"--out {out}: exists and is not a folder; refusing to replace it")
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return
    card = _dataset_manifest(out)
    if card is None:
        raise BuildError(f"--out {out}: exists and is not a dataset written by {STAGE} "
                         f"(no {MANIFEST} naming producer stage {STAGE!r}); refusing to replace it")
    listed = {MANIFEST} | {str(s.get("path")) for s in card["shards"] if isinstance(s, dict)}
    foreign = [name for name in entries if name not in listed]
    if foreign:
        raise BuildError(f"--out {out}: holds {foreign[0]}, which is not part of the dataset in {MANIFEST}; "
                         "refusing to replace it (move it away or choose another --out)")


# --- the swap -------------------------------------------------------------------------------

def swap_lock(out: Path):
    """Hold an exclusive lock on ``out``'s parent folder (``lapp_data.files.folder_lock``): one build
    at a time inspects or swaps ``out``, and a killed build never blocks the next one."""
    return folder_lock(out.parent)


def _hidden(out: Path, kind: str) -> str:
    """The glob of ``out``'s hidden ``.NAME.<kind>-PID`` siblings."""
    return f".{glob.escape(out.name)}.{kind}-*"


def _writer_dead(path: Path) -> bool:
    pid = writer_pid(path)
    return pid is not None and not pid_alive(pid)


def recover_interrupted_swap(out: Path) -> None:
    """Finish what killed builds left beside ``out`` (call under ``swap_lock``).

    A dead build's ``.NAME.old-PID`` is the previous dataset: put back when ``out`` is missing
    (the kill fell between the two renames), dropped when ``out`` is in place. Dead builds'
    staging folders are removed. Folders of live builds are never touched.
    """
    dead_old = [p for p in out.parent.glob(_hidden(out, "old")) if _writer_dead(p)]
    if dead_old and not out.exists() and not out.is_symlink():
        newest = max(dead_old, key=lambda p: p.stat().st_mtime)
        log.warning("restoring %s from %s (an earlier build was killed while swapping)", out, newest.name)
        os.replace(newest, out)
    for path in remove_dead_leftovers(out.parent, _hidden(out, "old")):
        log.info("removed %s (left by a killed build)", path)
    for path in remove_dead_leftovers(out.parent, _hidden(out, "partial")):
        log.info("removed %s (left by a killed build)", path)


def _swap_into_place(staging: Path, out: Path) -> None:
    """Replace ``out`` with ``staging`` (call under ``swap_lock``, after ``check_out_replaceable``)."""
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        os.replace(out, old)
        try:
            os.replace(staging, out)
        except BaseException:
            os.replace(old, out)
            raise
    else:
        os.replace(staging, out)
    shutil.rmtree(old, ignore_errors=True)


# --- the build ------------------------------------------------------------------------------

def build(episode_dirs: list[Path], out: Path, config: ShardConfig,
          executor: ExecutorConfig | None = None) -> tuple[dict, list[dict]]:
    executor = executor or ExecutorConfig()
    jobs = find_episodes(episode_dirs)
    check_out_apart_from_episodes(out, episode_dirs)
    check_out_replaceable(out)
    if not jobs:
        raise BuildError(f"--episodes: no *.mcap episodes in {', '.join(map(str, episode_dirs))}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with swap_lock(out):
        recover_interrupted_swap(out)
        check_out_replaceable(out)
    staging = out.parent / f".{out.name}.partial-{os.getpid()}"
    staging.mkdir()
    stats, shards, skipped, buffer = DatasetStats(), [], [], []

    def flush() -> None:
        if not buffer:
            return
        index = len(shards) // len(TABLES)
        for name, table in shard_tables(buffer).items():
            path = staging / f"{name}-{index:05d}.parquet"
            write_table(table, path, name, config.compression)
            shards.append({"table": name, "path": path.name, "rows": table.num_rows, "sha256": sha256_file(path)})
        buffer.clear()

    try:
        vocab = vocabulary()
        _set_context(config, vocab)
        if executor.kind == "pool" and executor.workers > 1:
            # fork, not spawn: a forked worker has the parent's imports (numpy, pyarrow, protobuf)
            # and context and starts in milliseconds; a spawned one re-imports them, ~0.3 s per
            # worker, as long as reading hundreds of episodes. Workers only read files and compute.
            # scipy's rotations (each image's camera_to_base, ``Pose.matrix``) are imported here
            # for the same reason: imported lazily, every worker would pay ~0.7 s for them.
            import scipy.spatial.transform  # noqa: F401
        # in job order, whatever the executor: shard k holds the same scenes however the rows were made
        results = map_jobs(_load, jobs, executor, ordered=True, initializer=_set_context, initargs=(config, vocab),
                           desc="build_shards", unit="episode", start_method="fork", chunksize=16)
        with closing(results):  # a failed flush stops the workers at once
            for result in results:
                if isinstance(result, TaskFailure):  # not a bad episode (those are skips) but a bug or a lost worker
                    # (a failed job, not a value of the wrong type: RuntimeError, not TypeError)
                    raise RuntimeError(f"build_shards: reading {result.job[2]} failed in worker {result.worker}: "  # noqa: TRY004
                                       f"{result.error}\n{result.traceback}")
                if isinstance(result, dict):
                    log.error("skipped %s", skip_line(result))
                    skipped.append(result)
                    continue
                stats.add(result)
                buffer.append(result)
                if len(buffer) >= config.scenes_per_shard:
                    flush()
        flush()
        if not shards:
            raise BuildError(f"--episodes: all {len(skipped)} episode(s) were skipped (first: "
                             f"{skip_line(skipped[0])}); nothing built, {out} left as it was")
        card = manifest(config, stats, shards, vocabulary_card(), producer_info(STAGE, config.hash()), skipped)
        write_json_atomic(staging / MANIFEST, card)
        with swap_lock(out):
            recover_interrupted_swap(out)
            check_out_replaceable(out)  # another build may have put something else there meanwhile
            _swap_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return card, skipped


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = command_parser("pipelines.build_shards", __doc__)
    parser.add_argument("--episodes", type=Path, nargs="+", action="extend", required=True,
                        help="directories of *.mcap episodes (repeat the flag or list several: all are read)")
    parser.add_argument("--out", type=Path, required=True,
                        help="dataset folder: absent, empty, or a dataset build_shards wrote (else refused)")
    parser.add_argument("--config", type=Path, help="YAML with ShardConfig fields (scenes_per_shard, prompts, ...)")
    parser.add_argument("--seed", type=int_at_least(0), help="prompt sampling seed, >= 0 (overrides the config)")
    parser.add_argument("--rig", type=Path, action="append", default=[], metavar="RIG.yaml",
                        help="a rig file (configs/rigs/*.yaml) whose own objects (mesh entries, lapp_sim.user_objects) the episodes hold: their names and synonyms join the vocabulary; repeat for several (catalog-only rigs change nothing)")
    add_executor_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    read_rigs(args.rig)
    data = load_yaml_config(args.config) if args.config else {}
    if args.seed is not None:
        data["seed"] = args.seed
    config = from_dict(ShardConfig, data, str(args.config or "config"))
    card, skipped = build(args.episodes, args.out, config, executor_config(args))
    counts = card["counts"]
    log.info("wrote %s: %d shards, scenes per split %s, samples per split %s, y_l rate %.3f",
             args.out, len(card["shards"]), counts["scenes"], counts["samples"], counts["collision_rate"]["y_l"])
    if skipped:
        log.error("%d episode(s) skipped:\n%s", len(skipped),
                  "\n".join(f"  {skip_line(s)}" for s in skipped))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
