"""Real episodes: RealSense recordings plus hand-made label files -> episode MCAP files.

    python -m pipelines.ingest_real --input DIR --out DIR [--reader rosbag|librealsense] [--color-topic TOPIC]
                                    [--camera-info-topic TOPIC] [--depth-tolerance-ms MS] [--force] [-v]

Each recording in ``--input`` (a ROS 1 ``NAME.bag``, a ROS 2 bag folder ``NAME/``, or a
librealsense ``NAME.db3``, what the current RealSense SDK and Viewer record) with
its label file ``NAME.labels.yaml`` beside it becomes ``<out>/real_NAME.mcap``, in the same
episode schema as the simulator's (``lapp_data.episode``) with ``source: real``. The label
file schema is in ``lapp_data.real_labels`` and ``datasets/README.md`` ("Real episodes"); one
episode is made by ``lapp_sim.real_episodes.make_real_episode``. This module is the command
line around it: finding the recordings, resuming, and keeping ``--out`` consistent.

Depth comes with the colour frames when the bag has it (realsense-ros's
``aligned_depth_to_color``, or the RealSense Viewer's depth sensor stream, reprojected into
the colour camera); each colour frame takes the depth frame nearest in stamp, which must be
within ``--depth-tolerance-ms``. A bag without depth makes an RGB-only episode, and the log
says so.

``--reader`` says who reads the recordings: ``rosbag`` (the default), the project's pure reader
(``lapp_data.rosbag``: every layout above, no librealsense), or ``librealsense``
(``lapp_sim.librealsense_episode``): whatever librealsense opens (``.db3``, a ``.bag`` librealsense
wrote), its own colour, ``rs.align`` depth (converted to the episodes' convention), intrinsics and
timestamps; the joint states then come from the label file's CSV. The option enters an episode's
config hash only when it is not the default, and the producer of a librealsense episode says
``reader: librealsense``.

An episode with bad input (a truncated or corrupt bag, no colour stream, a label file naming
an unknown category (a rig's own object is known given ``--rig RIG.yaml``), the wrong number of flags or
joint states, NaN joints, ...) is skipped
with an error naming the file and the field, and writes nothing; the others go on. An
earlier episode of a skipped recording that was made from other labels or options is
removed, so ``--out`` never offers ``build_shards`` an episode its current input no longer
supports; so is an episode whose recording is no longer in ``--input`` at all (a log line
each), so that ``--out`` holds exactly what the input makes. The run is resumable: an
episode whose output is complete and was made from the same label file and options is not
redone (``--force`` redoes it); a killed run leaves only ``.partial-<pid>`` files, which the
next run removes. Two runs into one ``--out`` may run at
once. Exit status: 0 when every episode is written or already done, 1 when any was skipped
(a summary lists each with its reason) or ``--out`` cannot be written, 2 for bad
command-line arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from lapp_data.cli import UserInputError, setup_logging, user_errors
from lapp_data.episode import is_complete_episode, read_producer
from lapp_data.files import sha256_file
from lapp_data.real_labels import LABEL_SUFFIX, joint_csv_path, parse_labels
from lapp_data.realsense import import_pyrealsense2
from lapp_data.rosbag import DB3_SUFFIX, is_ros2_bag
from lapp_data.specs import SpecError, document_text, parse_yaml
from lapp_sim.librealsense_episode import make_librealsense_episode
from lapp_sim.real_episodes import (
    DEFAULT_DEPTH_TOLERANCE_MS,
    EPISODE_PREFIX,
    READERS,
    RealEpisodeConfig,
    Recording,
    make_real_episode,
    real_scene_id,
)
from lapp_sim.rig import read_rigs
from pipelines.common import config_hash, producer_info, remove_leftovers

log = logging.getLogger("pipelines.ingest_real")

STAGE = "ingest_real"
OUTPUT_PREFIX = EPISODE_PREFIX


def output_name(name: str) -> str:
    """The episode file a recording ``name`` becomes (``build_shards`` reads every ``*.mcap``)."""
    return f"{real_scene_id(name)}.mcap"


@dataclass(frozen=True)
class Problem:
    """An input that cannot be paired into a recording: ``name`` is the recording it would be."""

    name: str
    file: str
    reason: str


# --- discovery --------------------------------------------------------------------------------

def discover(input_dir: Path) -> tuple[list[Recording], list[Problem]]:
    """Recordings with their label files, and the inputs that cannot be paired.

    Only the top level of ``input_dir`` is searched: ``NAME.bag`` and ``NAME.db3`` files, folders
    with a ``metadata.yaml`` (ROS 2 bags) and ``NAME.labels.yaml`` files.
    """
    bags: dict[str, list[Path]] = {}
    labels: dict[str, Path] = {}
    for entry in sorted(input_dir.iterdir()):
        if entry.is_file() and entry.name.endswith(LABEL_SUFFIX):
            labels[entry.name[: -len(LABEL_SUFFIX)]] = entry
        elif entry.is_file() and entry.suffix in (".bag", DB3_SUFFIX):
            bags.setdefault(entry.stem, []).append(entry)
        elif is_ros2_bag(entry):
            bags.setdefault(entry.name, []).append(entry)

    recordings, problems = [], []
    for name in sorted(set(bags) | set(labels)):
        found = bags.get(name, [])
        if len(found) > 1:
            both = " and ".join(p.name + ("/" if p.is_dir() else "") for p in found)
            problems.append(Problem(name, found[0].name, f"both {both} exist; rename one"))
        elif not found:
            folder = input_dir / name
            why = (f"{folder.name}/ is not a ROS 2 bag (no metadata.yaml)" if folder.is_dir()
                   else f"no recording {name}.bag or ROS 2 bag folder {name}/ (or {name}{DB3_SUFFIX}) beside it")
            problems.append(Problem(name, labels[name].name, why))
        elif name not in labels:
            problems.append(Problem(name, found[0].name, f"missing label file {name}{LABEL_SUFFIX} beside it"))
        else:
            recordings.append(Recording(name=name, bag=found[0], labels=labels[name]))
    return recordings, problems


# --- resuming ---------------------------------------------------------------------------------

def episode_config_hash(recording: Recording, config: RealEpisodeConfig) -> str:
    """sha256 of the options and the label file (and joint CSV) bytes: what the episode is made from.

    The bag itself is not hashed (recordings are large and never edited in place); paths and
    ``--force`` do not enter it, so moving the folders keeps episodes done.
    """
    label_bytes = recording.labels.read_bytes()
    csv_digest = None
    try:
        name = recording.labels.name  # parsed as load_labels parses the file (bounded), from the bytes hashed
        labels = parse_labels(parse_yaml(document_text(label_bytes, "label file", name), name), name)
        csv_path = joint_csv_path(recording.labels, labels)
        if csv_path is not None and csv_path.is_file():
            csv_digest = sha256_file(csv_path)
    except (SpecError, OSError):
        pass  # a broken label file (or a CSV outside its folder) fails properly when it is loaded
    return config_hash({"stage": STAGE, "episode": recording.name, "options": config.record(),
                        "labels_sha256": hashlib.sha256(label_bytes).hexdigest(), "joints_csv_sha256": csv_digest})


def _existing_config_hash(path: Path) -> str | None:
    return (read_producer(path) or {}).get("config_hash")


# --- the output folder ------------------------------------------------------------------------

PARTIAL_PATTERN = f"{OUTPUT_PREFIX}*.mcap.partial-*"
"""What ``EpisodeWriter`` leaves when this stage is killed mid-episode."""


def prepare_out(out: Path) -> None:
    """Create ``--out`` and check that it can be written, before any recording is read:
    a bad ``--out`` is one error, not one failure per recording after minutes of reading bags."""
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserInputError(f"--out {out}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserInputError(f"--out {out}: the folder is not writable")


def retire_stale_output(out_path: Path, digest: str | None, name: str) -> str:
    """After recording ``name`` was skipped: remove its earlier episode unless it is current.

    The earlier episode is current (and kept) only when it is complete and carries
    ``digest``, the config hash of this run's label file, CSV and options: then a run without
    ``--force`` calls it done, and only the unhashed bag can have changed since. Any other
    episode of ours is derived from input that is now invalid or gone; left in place,
    ``build_shards`` (which reads every ``*.mcap``) would use it although this run reports
    nothing written. It is deleted rather than renamed aside: this tool wrote it and
    rebuilds it from the recording once the input is fixed, and a renamed copy would be a
    second, unversioned thing in a dataset folder for the user to find and clean up.
    A file under that name that this stage did not write is left alone, with a warning.
    Returns a note for the summary ("" when nothing was there).
    """
    if not out_path.exists():
        return ""
    producer = read_producer(out_path)
    if producer is None or producer.get("stage") != STAGE:
        log.warning("%s: %s was not written by %s (or is unreadable); left alone, but build_shards would "
                    "read it", name, out_path, STAGE)
        return f"; {out_path.name}, not written by {STAGE}, left alone"
    if digest is not None and producer.get("config_hash") == digest and is_complete_episode(out_path):
        log.info("%s: kept %s: it was made from these same labels and options", name, out_path)
        return f"; the earlier {out_path.name}, made from these same labels and options, is kept"
    out_path.unlink(missing_ok=True)
    log.warning("%s: removed %s, made from earlier labels or options, so that build_shards does not use it "
                "(derived data this tool wrote; a rerun rebuilds it once the input is fixed)", name, out_path)
    return f"; its stale earlier episode {out_path.name} was removed"


def retire_orphan_episodes(out: Path, names: set[str]) -> int:
    """Remove the episodes of ours in ``out`` whose recording ``NAME`` is not in ``--input`` any more.

    ``names`` are the recordings (and unpairable inputs) this run found. An episode of a
    recording whose bag and label file were both deleted has nothing left to skip it, so
    without this ``build_shards`` would still read it; after it ``--out`` holds exactly what
    the input makes. Like ``retire_stale_output``, only files whose producer is this stage go
    (derived data, rebuilt if the recording comes back); anything else is left, with a warning.
    Returns how many were removed.
    """
    removed = 0
    for path in sorted(out.glob(f"{OUTPUT_PREFIX}*.mcap")):
        name = path.stem[len(OUTPUT_PREFIX):]
        if name in names:
            continue
        producer = read_producer(path)
        if producer is None or producer.get("stage") != STAGE:
            log.warning("%s: not written by %s (or unreadable) and no recording %s is in --input; left alone, but "
                        "build_shards would read it", path, STAGE, name)
            continue
        path.unlink(missing_ok=True)
        removed += 1
        log.warning("removed %s: its recording %s is no longer in --input (derived data this tool wrote; it is "
                    "rebuilt if the recording comes back)", path, name)
    return removed


# --- CLI --------------------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pipelines.ingest_real", description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", type=Path, required=True,
                        help="folder with NAME.bag / NAME/ (ROS 2) recordings and NAME.labels.yaml files")
    parser.add_argument("--out", type=Path, required=True, help="folder for the real_NAME.mcap episodes")
    parser.add_argument("--reader", choices=READERS, default=READERS[0],
                        help="who reads the recordings: rosbag, the pure reader of every layout (default), or "
                             "librealsense, what librealsense opens (.db3; joint states from the label file's CSV)")
    parser.add_argument("--color-topic", default=None,
                        help="colour image topic of every bag (default: auto-detect)")
    parser.add_argument("--camera-info-topic", default=None,
                        help="CameraInfo topic of every bag (default: the colour topic's camera_info)")
    parser.add_argument("--depth-tolerance-ms", type=float, default=DEFAULT_DEPTH_TOLERANCE_MS,
                        help="how far (header stamps) a colour frame's depth frame may be "
                             f"(default {DEFAULT_DEPTH_TOLERANCE_MS:g} ms)")
    parser.add_argument("--force", action="store_true", help="redo episodes whose output already exists")
    parser.add_argument("--rig", type=Path, action="append", default=[], metavar="RIG.yaml",
                        help="a rig file (configs/rigs/*.yaml) whose own objects (mesh entries, lapp_sim.user_objects) the label files may name; repeat for several (catalog-only rigs change nothing)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    if not args.input.is_dir():
        parser.error(f"--input {args.input}: not a folder")
    if args.reader != READERS[0] and (args.color_topic or args.camera_info_topic):
        parser.error(f"--color-topic / --camera-info-topic: only with --reader {READERS[0]} "
                     f"(librealsense plays the recording's one colour stream)")
    if not 0 <= args.depth_tolerance_ms < float("inf"):  # also refuses nan
        parser.error(f"--depth-tolerance-ms: must be a non-negative number of milliseconds, got {args.depth_tolerance_ms}")
    return args


@user_errors
def main(argv=None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    read_rigs(args.rig)  # before anything is written: a bad rig is one line
    if args.reader == "librealsense":  # and so is a missing librealsense, once rather than per recording
        import_pyrealsense2("ingest_real --reader librealsense (the default reader needs none)")
    prepare_out(args.out)
    remove_leftovers(args.out, (PARTIAL_PATTERN,), log)  # never a concurrent ingest's partial episode
    config = RealEpisodeConfig(color_topic=args.color_topic, camera_info_topic=args.camera_info_topic,
                               depth_tolerance_ms=args.depth_tolerance_ms, reader=args.reader)
    recordings, problems = discover(args.input)
    removed = retire_orphan_episodes(args.out, {r.name for r in recordings} | {p.name for p in problems})
    skipped: list[tuple[str, str]] = []
    for problem in problems:
        log.error("skipping %s: %s", problem.file, problem.reason)
        note = retire_stale_output(args.out / output_name(problem.name), None, problem.name)
        skipped.append((problem.file, problem.reason + note))
    written = done = 0
    with logging_redirect_tqdm():
        for recording in tqdm(recordings, desc="ingest_real", unit="episode"):
            outcome = _ingest_one(recording, args.out / output_name(recording.name), config, args.force)
            if isinstance(outcome, tuple):
                skipped.append(outcome)
            elif outcome == "done":
                done += 1
            else:
                written += 1

    log.info("ingest_real: %d written, %d already done, %d skipped%s", written, done, len(skipped),
             f", {removed} removed (their recordings are gone)" if removed else "")
    if skipped:
        lines = "\n".join(f"  {reason}" if reason.startswith(f"{file}:") else f"  {file}: {reason}"
                           for file, reason in skipped)
        log.error("skipped %d input(s) for bad input; nothing was written for them:\n%s", len(skipped), lines)
        return 1
    return 0


def _ingest_one(recording: Recording, out_path: Path, config: RealEpisodeConfig,
                force: bool) -> str | tuple[str, str]:
    """``"done"`` (already there), ``"written"``, or ``(file, reason)`` when it is skipped."""
    try:
        digest = episode_config_hash(recording, config)
    except OSError as exc:
        reason = f"cannot read label file ({exc})"
        log.error("skipping %s: %s", recording.bag.name, reason)
        return recording.labels.name, reason + retire_stale_output(out_path, None, recording.name)
    except Exception as exc:  # an input we did not foresee: this recording's error, never the run's
        reason = f"unexpected {type(exc).__name__}: {exc} (a bug? please report)"
        log.exception("skipping %s: unexpected error", recording.bag.name)
        return recording.labels.name, reason + retire_stale_output(out_path, None, recording.name)
    if not force and out_path.exists():
        if is_complete_episode(out_path) and _existing_config_hash(out_path) == digest:
            log.debug("%s: already done (%s)", recording.name, out_path)
            return "done"
        log.info("%s: %s is incomplete or from other labels/options; redoing it", recording.name,
                 out_path.name)
    try:
        make = make_real_episode if config.reader == READERS[0] else make_librealsense_episode
        result = make(recording, out_path, config, producer_info(STAGE, digest))
    except UserInputError as exc:  # RealEpisodeError, BagError, EpisodeError, label-file and librealsense errors
        reason = str(exc)
        log.error("skipping %s: %s", recording.bag.name, exc)
    except Exception as exc:  # a bug or an input we did not foresee: report it, go on with the rest
        reason = f"unexpected {type(exc).__name__}: {exc} (a bug? please report)"
        log.exception("skipping %s: unexpected error", recording.bag.name)
    else:
        log.info("wrote %s (%d frames, %d states)", out_path, result.n_frames, result.n_states)
        return "written"
    return recording.bag.name, reason + retire_stale_output(out_path, digest, recording.name)


if __name__ == "__main__":
    raise SystemExit(main())
