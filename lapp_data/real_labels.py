"""The label file of a real episode: ``NAME.labels.yaml`` beside the recording ``NAME.bag``.

A real episode is a RealSense recording (the images) plus a hand-made label file saying
what is on the table and, for each queried robot configuration, which objects it touches.
This module is the file's schema, as typed dataclasses read by the strict
``lapp_data.specs.from_dict``, and its loader. Errors name the file and the field::

    scene_03.labels.yaml: contacts[2]: expected 2 flags (one per object), got 3

It also reads the joint CSV a label file may name (``read_joint_csv``). Checks that need
more than these files are the real-episode builder's (``lapp_sim.real_episodes``): that each
category is in the object catalog, and that the number of joint states in the bag or CSV
equals the number of ``contacts`` rows. This module does not import ``lapp_sim``.

Schema (documented for dataset users in ``datasets/README.md``, "Label file schema")::

    robot: xarm7
    objects:                      # scene order = object index in every label
      - {category: pringles, colour: red}
      - {category: spam, colour: blue, pose: {position: [0.45, 0.1, 0.0], yaw: 0.3}}  # pose optional
    frames: all                   # or a list of colour-frame indices to keep
    joint_states: {topic: /xarm/joint_states}    # or {csv: NAME.joints.csv}, optionally with capture_row: 0
    contacts:                     # one row per joint state, one flag per object
      - [false, true]
    table_contacts: [false]       # optional, one per joint state
    camera_pose: {position: [x, y, z], orientation: [x, y, z, w]}   # optional
    home: [7 joint values]        # optional, radians
    split: test                   # optional: train, val or test (the dataset split real_<split>);
                                  # omitted: assigned by a hash of the scene id, as for rendered scenes
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Literal

import numpy as np

from lapp_data.colours import COLOUR_NAMES
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.rosbag import BagError, joint_order
from lapp_data.specs import SpecError, document_from_dict, read_yaml

LABEL_SUFFIX = ".labels.yaml"
_QUAT_TOLERANCE = 1e-3
"""Hand-typed quaternions ([0.7071, 0, 0, 0.7071]) are renormalised when within this of unit norm."""


@dataclass(frozen=True)
class ObjectPoseLabel:
    """A measured object pose: the object frame's origin in the world (m) and its yaw (rad)."""

    position: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class ObjectLabel:
    category: str
    """An object catalog category (``lapp_sim.catalog``); checked by the ingester."""
    colour: str
    """A palette colour name (``lapp_data.colours``)."""
    pose: ObjectPoseLabel | None = None
    """Measured pose, if any; unmeasured objects get ``ObjectSpec.pose = None``."""

    def __post_init__(self) -> None:
        if not self.category:
            raise SpecError("category: must be a non-empty catalog category name")
        if self.colour not in COLOUR_NAMES:
            raise SpecError(f"colour: unknown colour {self.colour!r}; expected one of {', '.join(COLOUR_NAMES)}")


def _check_csv_name(name: str) -> None:
    """The joint CSV is a file beside the label file (or in a folder below it), never elsewhere.

    Without this a label file could make the ingester read, and hash into an episode's
    provenance, any file the user can read (``/etc/...``, ``../../other_dataset/...``).
    Only the text is checked here; ``joint_csv_path`` also resolves symlinks.
    """
    if not name:
        raise SpecError("csv: expected a file name")
    if PurePosixPath(name).is_absolute() or PureWindowsPath(name).is_absolute():
        raise SpecError(f"csv: expected a file beside the label file, got the absolute path {name!r}")
    if ".." in PurePosixPath(name.replace("\\", "/")).parts:
        raise SpecError(f"csv: expected a file beside the label file, got {name!r} (a path with '..')")


@dataclass(frozen=True)
class JointStatesLabel:
    """Where the joint states come from: a ``sensor_msgs/JointState`` topic of the bag, or a CSV
    file (path relative to the label file) with one row of 7 joint values per state."""

    topic: str | None = None
    csv: str | None = None
    capture_row: int | None = None
    """With ``csv``: the 0-based row the arm stood in while every frame was taken (a recording without a
    joint-state topic, e.g. librealsense's); it is each image's capture configuration, time offset 0.
    Omitted: the images have none (a topic's states are matched to the images by stamp instead)."""

    def __post_init__(self) -> None:
        if (self.topic is None) == (self.csv is None):
            raise SpecError("topic/csv: expected exactly one of 'topic' (a JointState topic of the bag) "
                            "or 'csv' (a file beside the label file)")
        if self.capture_row is not None and self.csv is None:
            raise SpecError("capture_row: only with 'csv' (a topic's joint states are matched to the frames by stamp)")
        if self.capture_row is not None and self.capture_row < 0:
            raise SpecError(f"capture_row: rows are 0-based, got {self.capture_row}")
        if self.topic is not None and not self.topic.startswith("/"):
            raise SpecError(f"topic: expected an absolute ROS topic name, got {self.topic!r}")
        if self.csv is not None:
            _check_csv_name(self.csv)


@dataclass(frozen=True)
class CameraPoseLabel:
    """The colour camera's optical frame in the world (OpenCV: x right, y down, z forward)."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    """Quaternion (x, y, z, w); renormalised if within 1e-3 of unit norm."""

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(c * c for c in self.orientation))
        if abs(norm - 1.0) > _QUAT_TOLERANCE:  # from_dict has refused non-finite values already
            raise SpecError(f"orientation: not a rotation: expected a unit quaternion (x, y, z, w) within "
                            f"{_QUAT_TOLERANCE:g} of norm 1, got {list(self.orientation)} (norm {norm:.6f})")
        object.__setattr__(self, "orientation", tuple(c / norm for c in self.orientation))


@dataclass(frozen=True)
class RealLabels:
    robot: Literal["xarm7"]
    objects: tuple[ObjectLabel, ...]
    """Scene order: object ``i`` is column ``i`` of every contact row."""
    joint_states: JointStatesLabel
    contacts: tuple[tuple[bool, ...], ...]
    """One row per joint state, one collision flag per object."""
    frames: Literal["all"] | tuple[int, ...] = "all"
    """``all``, or the 0-based indices of the colour frames (recording order) to keep."""
    table_contacts: tuple[bool, ...] | None = None
    """One table-collision flag per joint state; all false when omitted."""
    camera_pose: CameraPoseLabel | None = None
    """Measured camera extrinsics; the nominal simulator camera pose when omitted."""
    home: tuple[float, float, float, float, float, float, float] | None = None
    """The robot's resting configuration in the images (radians); ``lapp_sim.xarm7.HOME`` when omitted."""
    split: Literal["train", "val", "test"] | None = None
    """Which dataset split the recording goes to (``real_train`` / ``real_val`` / ``real_test``): with a
    handful of real scenes a hash may leave the test split empty, and a person holding out recordings
    (another day, another table) decides which; omitted: by a hash of the scene id."""

    def __post_init__(self) -> None:
        if not self.objects:
            raise SpecError("objects: expected at least one object")
        n = len(self.objects)
        if not self.contacts:
            raise SpecError("contacts: expected at least one row (one per joint state)")
        for i, row in enumerate(self.contacts):
            if len(row) != n:
                raise SpecError(f"contacts[{i}]: expected {n} flag{'s' if n != 1 else ''} (one per object), "
                                f"got {len(row)}")
        if self.table_contacts is not None and len(self.table_contacts) != len(self.contacts):
            raise SpecError(f"table_contacts: expected {len(self.contacts)} flags (one per joint state, as in "
                            f"contacts), got {len(self.table_contacts)}")
        if self.frames != "all":
            if not self.frames:
                raise SpecError("frames: expected 'all' or a non-empty list of frame indices")
            seen: set[int] = set()
            for i, index in enumerate(self.frames):
                if index < 0:
                    raise SpecError(f"frames[{i}]: frame indices are 0-based, got {index}")
                if index in seen:
                    raise SpecError(f"frames[{i}]: frame {index} is listed twice")
                seen.add(index)

    @property
    def num_states(self) -> int:
        return len(self.contacts)

    def table_flags(self) -> tuple[bool, ...]:
        return self.table_contacts if self.table_contacts is not None else (False,) * len(self.contacts)


def parse_labels(data: Any, name: str) -> RealLabels:
    """``RealLabels`` from parsed YAML; SpecError messages start with ``name`` (the file name)."""
    return document_from_dict(RealLabels, data, name)


def load_labels(path: Path) -> RealLabels:
    """Read and validate one label file; raises SpecError naming the file and the field."""
    path = Path(path)
    return parse_labels(read_yaml(path, "label file", name=path.name), path.name)


def joint_csv_path(label_file: Path, labels: RealLabels) -> Path | None:
    """The joint CSV a label file names, resolved (symlinks too) and confined to the label
    file's folder; None when the joint states come from a topic.

    Raises SpecError naming the label file and ``joint_states.csv`` when the name is absolute,
    has ``..``, or leads (through a symlinked file or folder) outside the label file's folder.
    A missing file is not an error here: the reader says so, naming the file.
    """
    name = labels.joint_states.csv
    if name is None:
        return None
    label_file = Path(label_file)
    field = f"{label_file.name}: joint_states.csv"
    try:
        _check_csv_name(name)
    except SpecError as exc:  # a RealLabels built in code, not through parse_labels
        raise SpecError(f"{label_file.name}: joint_states.{exc}") from None
    folder = label_file.parent.resolve()
    target = (folder / name).resolve()
    if not target.is_relative_to(folder):
        raise SpecError(f"{field}: {name!r} resolves to {target}, outside the label file's folder {folder} "
                        f"(a symlink?); the joint CSV must be a file beside the label file")
    return target


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_joint_csv(path: Path, label_name: str) -> tuple[np.ndarray, list[str]]:
    """S x 7 joints from a CSV (optional header of joint names, in any order) and a
    ``where`` string per row for error messages; SpecError names the file, row and joint."""
    if not path.is_file():
        raise SpecError(f"{label_name}: joint_states.csv: file {path.name} not found beside the label file")
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = [(n, [c.strip() for c in row]) for n, row in enumerate(csv.reader(stream), 1)
                    if any(c.strip() for c in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SpecError(f"{path.name}: cannot read CSV ({exc})") from exc

    order = list(range(len(JOINT_NAMES)))
    if rows and not all(_is_number(c) for c in rows[0][1]):
        line, header = rows.pop(0)
        if len(header) != len(JOINT_NAMES):
            raise SpecError(f"{path.name}: header (line {line}): expected {len(JOINT_NAMES)} joint names, "
                            f"got {len(header)} columns")
        try:
            order = joint_order(header, f"{path.name}: header (line {line})")
        except BagError as exc:
            raise SpecError(str(exc)) from None
    if not rows:
        raise SpecError(f"{path.name}: no joint-state rows")
    joints, where = [], []
    for state, (line, cells) in enumerate(rows):
        at = f"{path.name}: row {state} (line {line})"
        if len(cells) != len(JOINT_NAMES):
            raise SpecError(f"{at}: expected {len(JOINT_NAMES)} values (joint1..joint7), got {len(cells)}")
        values = []
        for column in order:
            try:
                values.append(float(cells[column]))
            except ValueError:
                raise SpecError(f"{at}: {JOINT_NAMES[len(values)]}: not a number: {cells[column]!r}") from None
        joints.append(values)
        where.append(at)
    return np.asarray(joints, dtype=np.float64).reshape(-1, len(JOINT_NAMES)), where


__all__ = [
    "CameraPoseLabel", "JointStatesLabel", "LABEL_SUFFIX", "ObjectLabel", "ObjectPoseLabel",
    "RealLabels", "joint_csv_path", "load_labels", "parse_labels", "read_joint_csv",
]
