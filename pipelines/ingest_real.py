"""Real episodes: RealSense recordings plus hand-made label files -> episode MCAP files.

    python -m pipelines.ingest_real --input DIR --out DIR [--color-topic TOPIC]
                                    [--camera-info-topic TOPIC] [--force] [-v]

Each recording in ``--input`` (a ROS 1 ``NAME.bag``, or a ROS 2 bag folder ``NAME/``) with
its label file ``NAME.labels.yaml`` beside it becomes ``<out>/real_NAME.mcap``, in the same
episode schema as the simulator's (``lapp_data.episode``) with ``source: real``. The label
file schema is in ``lapp_data.real_labels`` and ``datasets/README.md`` ("Real episodes").

An episode with bad input (a truncated or corrupt bag, no colour stream, a label file naming
an unknown category, the wrong number of flags or joint states, NaN joints, ...) is skipped
with an error naming the file and the field, and writes nothing; the others go on. An
earlier episode of a skipped recording that was made from other labels or options is
removed, so ``--out`` never offers ``build_shards`` an episode its current input no longer
supports. The run is resumable: an episode whose output is complete and was made from the
same label file and options is not redone (``--force`` redoes it); a killed run leaves only
``.partial-<pid>`` files, which the next run removes. Two runs into one ``--out`` may run at
once. Exit status: 0 when every episode is written or already done, 1 when any was skipped
(a summary lists each with its reason) or ``--out`` cannot be written, 2 for bad
command-line arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lapp_data.cli import UserInputError, user_errors
from lapp_data.files import remove_dead_leftovers
from lapp_data.specs import SpecError

log = logging.getLogger("pipelines.ingest_real")

STAGE = "ingest_real"
OUTPUT_PREFIX = "real_"
TABLE_SIZE = (1.4, 1.6, 0.05)
TABLE_CENTRE = (0.35, 0.0, 0.0)
TABLE_RGB = (0.5, 0.5, 0.5)
"""The real table's colour is not measured; a neutral grey (the images show the real one)."""


class IngestError(SpecError):
    """An episode's input is bad; the message names the file and the field."""


@dataclass(frozen=True)
class Recording:
    """One input episode: its bag (file or ROS 2 folder) and label file."""

    name: str
    bag: Path
    labels: Path

    @property
    def output_name(self) -> str:
        return output_name(self.name)


def output_name(name: str) -> str:
    """The episode file a recording ``name`` becomes (``build_shards`` reads every ``*.mcap``)."""
    return f"{OUTPUT_PREFIX}{name}.mcap"


@dataclass(frozen=True)
class Problem:
    """An input that cannot be paired into a recording: ``name`` is the recording it would be."""

    name: str
    file: str
    reason: str


@dataclass(frozen=True)
class Options:
    color_topic: str | None = None
    camera_info_topic: str | None = None

    def record(self) -> dict[str, str | None]:
        """The options that change an episode's content (they enter its config hash)."""
        return {"color_topic": self.color_topic, "camera_info_topic": self.camera_info_topic}


# --- discovery --------------------------------------------------------------------------------

def discover(input_dir: Path) -> tuple[list[Recording], list[Problem]]:
    """Recordings with their label files, and the inputs that cannot be paired.

    Only the top level of ``input_dir`` is searched: ``NAME.bag`` files, folders with a
    ``metadata.yaml`` (ROS 2 bags) and ``NAME.labels.yaml`` files.
    """
    from lapp_data.real_labels import LABEL_SUFFIX
    from lapp_data.rosbag_source import is_ros2_bag

    bags: dict[str, list[Path]] = {}
    labels: dict[str, Path] = {}
    for entry in sorted(input_dir.iterdir()):
        if entry.is_file() and entry.name.endswith(LABEL_SUFFIX):
            labels[entry.name[: -len(LABEL_SUFFIX)]] = entry
        elif entry.is_file() and entry.suffix == ".bag":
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
                   else f"no recording {name}.bag or ROS 2 bag folder {name}/ beside it")
            problems.append(Problem(name, labels[name].name, why))
        elif name not in labels:
            problems.append(Problem(name, found[0].name, f"missing label file {name}{LABEL_SUFFIX} beside it"))
        else:
            recordings.append(Recording(name=name, bag=found[0], labels=labels[name]))
    return recordings, problems


# --- one episode ------------------------------------------------------------------------------

def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def episode_config_hash(recording: Recording, options: Options) -> str:
    """sha256 of the options and the label file (and joint CSV) bytes: what the episode is made from.

    The bag itself is not hashed (recordings are large and never edited in place); paths and
    ``--force`` do not enter it, so moving the folders keeps episodes done.
    """
    import yaml

    from lapp_data.real_labels import joint_csv_path, parse_labels
    from pipelines.common import config_hash

    label_bytes = recording.labels.read_bytes()
    csv_digest = None
    try:
        csv_path = joint_csv_path(recording.labels, parse_labels(yaml.safe_load(label_bytes), recording.labels.name))
        if csv_path is not None and csv_path.is_file():
            csv_digest = _sha256(csv_path.read_bytes())
    except (yaml.YAMLError, SpecError, OSError):
        pass  # a broken label file (or a CSV outside its folder) fails properly when it is loaded
    return config_hash({"stage": STAGE, "episode": recording.name, "options": options.record(),
                        "labels_sha256": _sha256(label_bytes), "joints_csv_sha256": csv_digest})


def _producer(path: Path) -> dict[str, str] | None:
    """The producer metadata of an existing episode file; None when absent or unreadable."""
    from mcap.reader import SeekingReader

    from lapp_data.episode_schema import PRODUCER_METADATA

    try:
        with open(path, "rb") as stream:
            for record in SeekingReader(stream).iter_metadata():
                if record.name == PRODUCER_METADATA:
                    return dict(record.metadata)
    except Exception:  # unreadable: treat as stale
        return None
    return None


def _existing_config_hash(path: Path) -> str | None:
    return (_producer(path) or {}).get("config_hash")


def read_joint_csv(path: Path, label_name: str) -> tuple[np.ndarray, list[str]]:
    """S x 7 joints from a CSV (optional header of joint names, in any order) and a
    ``where`` string per row for error messages."""
    import csv

    from lapp_data.rosbag_source import JOINT_NAMES, BagError, joint_order

    if not path.is_file():
        raise IngestError(f"{label_name}: joint_states.csv: file {path.name} not found beside the label file")
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = [(n, [c.strip() for c in row]) for n, row in enumerate(csv.reader(stream), 1)
                    if any(c.strip() for c in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise IngestError(f"{path.name}: cannot read CSV ({exc})") from exc

    def is_number(cell: str) -> bool:
        try:
            float(cell)
        except ValueError:
            return False
        return True

    order = list(range(len(JOINT_NAMES)))
    if rows and not all(is_number(c) for c in rows[0][1]):
        line, header = rows.pop(0)
        if len(header) != len(JOINT_NAMES):
            raise IngestError(f"{path.name}: header (line {line}): expected 7 joint names, got {len(header)} columns")
        try:
            order = joint_order(header, f"{path.name}: header (line {line})")
        except BagError as exc:
            raise IngestError(str(exc)) from None
    if not rows:
        raise IngestError(f"{path.name}: no joint-state rows")
    joints, where = [], []
    for state, (line, cells) in enumerate(rows):
        at = f"{path.name}: row {state} (line {line})"
        if len(cells) != len(JOINT_NAMES):
            raise IngestError(f"{at}: expected 7 values (joint1..joint7), got {len(cells)}")
        values = []
        for column in order:
            try:
                values.append(float(cells[column]))
            except ValueError:
                raise IngestError(f"{at}: {JOINT_NAMES[len(values)]}: not a number: {cells[column]!r}") from None
        joints.append(values)
        where.append(at)
    return np.asarray(joints, dtype=np.float64).reshape(-1, 7), where


def check_finite_joints(joints: np.ndarray, where: list[str]) -> None:
    from lapp_data.rosbag_source import JOINT_NAMES

    bad = np.argwhere(~np.isfinite(joints))
    if bad.size:
        state, joint = (int(v) for v in bad[0])
        raise IngestError(f"{where[state]}: {JOINT_NAMES[joint]}: joint value must be finite, "
                          f"got {joints[state, joint]}")


def build_scene(recording: Recording, labels, camera_info):
    """The SceneSpec of a real episode (see ``datasets/README.md``, "What a real episode contains, and what is nominal")."""
    from lapp_data.colours import colour_rgb
    from lapp_data.scene import CameraSpec, ObjectSpec, Pose, RobotSpec, SceneSpec, TableSpec
    from lapp_sim.geometry import yaw_quat
    from lapp_sim.scene_sampler import CameraConfig
    from lapp_sim.urdf import urdf_sha256
    from lapp_sim.xarm7 import HOME

    objects = []
    for obj in labels.objects:
        pose = None if obj.pose is None else Pose(obj.pose.position, yaw_quat(obj.pose.yaw))
        objects.append(ObjectSpec(category=obj.category, instance=0, colour=obj.colour, rgb=colour_rgb(obj.colour),
                                  pose=pose))
    if labels.camera_pose is not None:
        camera_pose = Pose(labels.camera_pose.position, labels.camera_pose.orientation)
    else:
        nominal = CameraConfig()
        camera_pose = CameraSpec.look_at(nominal.eye, nominal.target, nominal.vertical_fov_deg,
                                         camera_info.width, camera_info.height).pose
    camera = CameraSpec(width=camera_info.width, height=camera_info.height, fx=camera_info.fx, fy=camera_info.fy,
                        cx=camera_info.cx, cy=camera_info.cy, pose=camera_pose)
    home = labels.home if labels.home is not None else tuple(float(v) for v in HOME)
    return SceneSpec(
        source="real", seed=episode_seed(recording.name),
        robot=RobotSpec(name="xarm7", urdf_sha256=urdf_sha256(), base_pose=Pose((0.0, 0.0, 0.0)), home=home),
        table=TableSpec(size=TABLE_SIZE, pose=Pose(TABLE_CENTRE), rgb=TABLE_RGB),
        floor=None, objects=tuple(objects), camera=camera, lighting=None, split="real")


def episode_seed(name: str) -> int:
    """A stable 31-bit seed from the episode name."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:4], "big") & 0x7FFFFFFF


def _check_category(label_name: str) -> Callable[[str, int], None]:
    from lapp_sim.catalog import get_category

    def check(category: str, index: int) -> None:
        try:
            get_category(category)
        except ValueError as exc:
            raise IngestError(f"{label_name}: objects[{index}].category: {exc}") from None

    return check


def ingest_episode(recording: Recording, out_path: Path, options: Options, digest: str) -> dict[str, int]:
    """Write one episode; raises IngestError / SpecError (naming file and field) on bad input,
    in which case nothing is written."""
    from lapp_data.episode import Contacts, EpisodeWriter
    from lapp_data.real_labels import joint_csv_path, load_labels
    from lapp_data.rosbag_source import RosbagSource
    from pipelines.common import producer_info

    labels = load_labels(recording.labels)
    label_name = recording.labels.name
    check_category = _check_category(label_name)
    for i, obj in enumerate(labels.objects):  # before opening a possibly huge bag
        check_category(obj.category, i)

    csv_joints = None
    csv_path = joint_csv_path(recording.labels, labels)
    if csv_path is not None:
        csv_joints = read_joint_csv(csv_path, label_name)

    with RosbagSource(recording.bag) as bag:
        color_topic = bag.detect_color_topic(options.color_topic)
        info_topic = bag.detect_camera_info_topic(color_topic, options.camera_info_topic)
        camera_info = bag.camera_info(info_topic)
        if any(c != 0.0 for c in camera_info.distortion):
            log.warning("%s: %s has %s distortion %s; it is ignored (episodes store pinhole intrinsics only)",
                        bag.name, info_topic, camera_info.distortion_model or "unnamed",
                        [round(c, 5) for c in camera_info.distortion])

        if csv_joints is not None:
            joints, where = csv_joints
            state_times: list[int | None] = [None] * len(joints)
            joint_source = f"joint_states.csv {labels.joint_states.csv}"
        else:
            topic = labels.joint_states.topic
            records = bag.joint_states(topic)
            joints = np.asarray([r.position for r in records], dtype=np.float64).reshape(-1, 7)
            where = [f"{bag.name}: {topic} message {r.index}: position" for r in records]
            state_times = [r.timestamp_ns for r in records]
            joint_source = f"joint_states.topic {topic} of {bag.name}"
        if len(joints) != labels.num_states:
            raise IngestError(f"{label_name}: contacts: {labels.num_states} row(s), one per joint state, but "
                              f"{joint_source} has {len(joints)} joint state(s)")
        check_finite_joints(joints, where)

        n_frames = bag.message_count(color_topic)
        if n_frames == 0:
            raise IngestError(f"{bag.name}: {color_topic}: no colour frames")
        keep = None
        if labels.frames != "all":
            for k, index in enumerate(labels.frames):
                if index >= n_frames:
                    raise IngestError(f"{label_name}: frames[{k}]: frame {index} out of range: {color_topic} of "
                                      f"{bag.name} has {n_frames} frames")
            keep = set(labels.frames)

        scene = build_scene(recording, labels, camera_info)
        producer = producer_info(STAGE, digest, bag=bag.name, labels=label_name, color_topic=color_topic,
                                 camera_info_topic=info_topic, joint_states=joint_source, bag_frames=str(n_frames))
        table = labels.table_flags()
        written = 0
        with EpisodeWriter(out_path, scene, producer) as writer:
            for frame in bag.iter_color_frames(color_topic, keep):
                if (frame.width, frame.height) != (camera_info.width, camera_info.height):
                    raise IngestError(f"{bag.name}: {color_topic} frame {frame.index}: image is "
                                      f"{frame.width}x{frame.height} but {info_topic} says "
                                      f"{camera_info.width}x{camera_info.height}")
                writer.write_image(frame.data, frame.format, timestamp_ns=frame.timestamp_ns)
                written += 1
            expected = n_frames if keep is None else len(keep)
            if written != expected:
                raise IngestError(f"{bag.name}: {color_topic}: the bag index lists {n_frames} frames but "
                                  f"{written} of the {expected} wanted were read: truncated bag?")
            for state in range(len(joints)):
                contacts = Contacts(object_collision=labels.contacts[state], object_distance=None,
                                    table_collision=table[state], table_distance=None)
                writer.write_state(joints[state], contacts, timestamp_ns=state_times[state])
    return {"frames": written, "states": len(joints)}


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


def remove_dead_partials(out: Path) -> None:
    """Delete the ``.partial-<pid>`` episodes of killed runs; a live run's (a concurrent
    ingest into the same ``--out``) is never touched."""
    for path in remove_dead_leftovers(out, PARTIAL_PATTERN):
        log.info("removed %s, left by a killed run", path.name)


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
    from lapp_data.episode import is_complete_episode

    if not out_path.exists():
        return ""
    producer = _producer(out_path)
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


# --- CLI --------------------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pipelines.ingest_real", description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", type=Path, required=True,
                        help="folder with NAME.bag / NAME/ (ROS 2) recordings and NAME.labels.yaml files")
    parser.add_argument("--out", type=Path, required=True, help="folder for the real_NAME.mcap episodes")
    parser.add_argument("--color-topic", default=None,
                        help="colour image topic of every bag (default: auto-detect)")
    parser.add_argument("--camera-info-topic", default=None,
                        help="CameraInfo topic of every bag (default: the colour topic's camera_info)")
    parser.add_argument("--force", action="store_true", help="redo episodes whose output already exists")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    if not args.input.is_dir():
        parser.error(f"--input {args.input}: not a folder")
    return args


@user_errors
def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from tqdm.contrib.logging import logging_redirect_tqdm

    prepare_out(args.out)
    remove_dead_partials(args.out)
    options = Options(color_topic=args.color_topic, camera_info_topic=args.camera_info_topic)
    recordings, problems = discover(args.input)
    skipped: list[tuple[str, str]] = []
    for problem in problems:
        log.error("skipping %s: %s", problem.file, problem.reason)
        note = retire_stale_output(args.out / output_name(problem.name), None, problem.name)
        skipped.append((problem.file, problem.reason + note))
    written = done = 0
    with logging_redirect_tqdm():
        for recording in tqdm(recordings, desc="ingest_real", unit="episode"):
            outcome = _ingest_one(recording, args.out / recording.output_name, options, args.force)
            if isinstance(outcome, tuple):
                skipped.append(outcome)
            elif outcome == "done":
                done += 1
            else:
                written += 1

    log.info("ingest_real: %d written, %d already done, %d skipped", written, done, len(skipped))
    if skipped:
        lines = "\n".join(f"  {reason}" if reason.startswith(f"{file}:") else f"  {file}: {reason}"
                           for file, reason in skipped)
        log.error("skipped %d input(s) for bad input; nothing was written for them:\n%s", len(skipped), lines)
        return 1
    return 0


def _ingest_one(recording: Recording, out_path: Path, options: Options, force: bool) -> str | tuple[str, str]:
    """``"done"`` (already there), ``"written"``, or ``(file, reason)`` when it is skipped."""
    try:
        digest = episode_config_hash(recording, options)
    except OSError as exc:
        reason = f"cannot read label file ({exc})"
        log.error("skipping %s: %s", recording.bag.name, reason)
        return recording.labels.name, reason + retire_stale_output(out_path, None, recording.name)
    if not force and out_path.exists():
        from lapp_data.episode import is_complete_episode

        if is_complete_episode(out_path) and _existing_config_hash(out_path) == digest:
            log.debug("%s: already done (%s)", recording.name, out_path)
            return "done"
        log.info("%s: %s is incomplete or from other labels/options; redoing it", recording.name,
                 out_path.name)
    try:
        counts = ingest_episode(recording, out_path, options, digest)
    except SpecError as exc:  # IngestError, BagError, EpisodeError, label-file errors
        reason = str(exc)
        log.error("skipping %s: %s", recording.bag.name, exc)
    except Exception as exc:  # a bug or an input we did not foresee: report it, go on with the rest
        reason = f"unexpected {type(exc).__name__}: {exc} (a bug? please report)"
        log.exception("skipping %s: unexpected error", recording.bag.name)
    else:
        log.info("wrote %s (%d frames, %d states)", out_path, counts["frames"], counts["states"])
        return "written"
    return recording.bag.name, reason + retire_stale_output(out_path, digest, recording.name)


if __name__ == "__main__":
    raise SystemExit(main())
