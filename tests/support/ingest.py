"""What an episode ``ingest_real`` made of a synthetic recording (``tests.support.bags``) must hold,
and the bad recordings it must skip (``BAD_CASES``: name -> (how to spoil the recording ``bad``, the
words of the error)). Importing it needs ``rosbags``."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from lapp_data.episode import read_episode
from tests.support.bags import (
    JOINTS_TOPIC,
    VIEWER_DEPTH,
    H,
    K,
    Msgs,
    W,
    random_frames,
    random_joints,
    realsense_ros_episode,
    write_bag,
)


def pixels(image) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))


def check_episode(path: Path, expected: dict, color_topic: str, frame_indices=None):
    episode = read_episode(path)
    assert episode.scene.source == "real"
    assert episode.scene.render_split == "real"
    assert episode.scene.floor is None and episode.scene.lighting is None
    assert [(o.category, o.colour, o.pose, o.instance) for o in episode.scene.objects] == \
        [("pringles", "red", None, 0), ("spam", "blue", None, 0)]
    assert episode.producer["stage"] == "ingest_real"
    assert episode.producer["color_topic"] == color_topic
    assert episode.producer["bag"].startswith(expected["name"])
    indices = frame_indices if frame_indices is not None else range(len(expected["frames"]))
    assert len(episode.images) == len(indices)
    for image, index in zip(episode.images, indices, strict=True):
        if image.format == "png":
            np.testing.assert_array_equal(pixels(image), expected["frames"][index])
        cam = image.camera  # CameraSpec puts pixel centres at +0.5, camera_info K at 0
        fx, fy, cx, cy = K
        assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (W, H, fx, fy, cx + 0.5, cy + 0.5)
    np.testing.assert_allclose(episode.joints, expected["joints"].astype(np.float32))
    np.testing.assert_array_equal(episode.object_collision, np.array(expected["flags"], dtype=bool))
    assert np.isnan(episode.object_distance).all() and np.isnan(episode.table_distance).all()
    return episode


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _corrupt_middle(path: Path) -> None:
    data = bytearray(path.read_bytes())
    start = len(data) // 3
    data[start:start + 400] = os.urandom(400)
    path.write_bytes(bytes(data))


def _no_color_stream(src: Path) -> None:
    m = Msgs(ros2=False)
    (src / "bad.bag").unlink()
    write_bag(src / "bad.bag", {VIEWER_DEPTH: [m.image(f, "16UC1") for f in random_frames(2)],
                                JOINTS_TOPIC: [m.joint_state(q) for q in random_joints(2)]})


def _nan_joint_in_bag(src: Path) -> None:
    m = Msgs(ros2=False)
    joints = random_joints(3)
    joints[1, 3] = np.nan
    (src / "bad.bag").unlink()
    (src / "bad.labels.yaml").unlink()
    realsense_ros_episode(src, "bad", joint_messages=[m.joint_state(q, i=i) for i, q in enumerate(joints)])


def _missing_joint_in_bag(src: Path) -> None:
    m = Msgs(ros2=False)
    names = [f"joint{j}" for j in range(1, 7)]
    (src / "bad.bag").unlink()
    (src / "bad.labels.yaml").unlink()
    realsense_ros_episode(src, "bad", joint_messages=[m.joint_state(q[:6], names) for q in random_joints(3)])


def _edit_labels(**changes):
    def edit(src: Path) -> None:
        path = src / "bad.labels.yaml"
        data = yaml.safe_load(path.read_text())
        for key, value in changes.items():
            value = value(data) if callable(value) else value
            if value is None:
                data.pop(key, None)
            else:
                data[key] = value
        path.write_text(yaml.safe_dump(data))
    return edit


def _edit_csv(row: int, text: str):
    def edit(src: Path) -> None:
        path = src / "bad.joints.csv"
        lines = path.read_text().splitlines()
        lines[row + 1] = text
        path.write_text("\n".join(lines) + "\n")
    return edit


BAD_CASES = {
    "truncated bag": (lambda src: truncate(src / "bad.bag"), ["bad.bag", "truncated or corrupt"]),
    "corrupt bag": (lambda src: _corrupt_middle(src / "bad.bag"), ["bad.bag", "corrupt"]),
    "garbage bag": (lambda src: (src / "bad.bag").write_bytes(os.urandom(3000)), ["bad.bag: cannot open bag"]),
    "no colour stream": (_no_color_stream, ["bad.bag: no colour stream", VIEWER_DEPTH]),
    "unknown category": (_edit_labels(objects=[{"category": "unicorn", "colour": "red"},
                                               {"category": "spam", "colour": "blue"}]),
                         ["bad.labels.yaml: objects[0].category", "unknown category 'unicorn'"]),
    "unknown colour": (_edit_labels(objects=[{"category": "spam", "colour": "teal"},
                                             {"category": "spam", "colour": "blue"}]),
                       ["bad.labels.yaml: objects[0].colour: unknown colour 'teal'"]),
    "too many flags": (_edit_labels(contacts=lambda d: d["contacts"][:2] + [[True, False, True]] + d["contacts"][3:]),
                       ["bad.labels.yaml: contacts[2]: expected 2 flags (one per object), got 3"]),
    "too few contact rows": (_edit_labels(contacts=lambda d: d["contacts"][:-1]),
                             ["bad.labels.yaml: contacts: 3 row(s), one per joint state", "has 4 joint state(s)"]),
    "table_contacts length": (_edit_labels(table_contacts=[True]),
                              ["bad.labels.yaml: table_contacts: expected 4 flags"]),
    "frame out of range": (_edit_labels(frames=[0, 7]), ["bad.labels.yaml: frames[1]: frame 7 out of range"]),
    "short csv row": (_edit_csv(1, "0.1,0.2,0.3,0.4,0.5,0.6"),
                      ["bad.joints.csv: row 1 (line 3): expected 7 values (joint1..joint7), got 6"]),
    "nan joint in csv": (_edit_csv(2, "0.1,0.2,nan,0.4,0.5,0.6,0.7"),
                         ["bad.joints.csv: row 2 (line 4): joint3: joint value must be finite, got nan"]),
    "inf joint in csv": (_edit_csv(0, "0.1,0.2,0.3,0.4,0.5,0.6,inf"),
                         ["bad.joints.csv: row 0 (line 2): joint7: joint value must be finite"]),
    "missing csv": (lambda src: (src / "bad.joints.csv").unlink(),
                    ["bad.labels.yaml: joint_states.csv: file bad.joints.csv not found"]),
    "nan joint in bag": (_nan_joint_in_bag,
                         [f"bad.bag: {JOINTS_TOPIC} message 1: position: joint4: joint value must be finite, got nan"]),
    "missing joint in bag": (_missing_joint_in_bag,
                             [f"bad.bag: {JOINTS_TOPIC} message 0: name: missing joint(s) joint7"]),
    "not yaml": (lambda src: (src / "bad.labels.yaml").write_text("objects: [\n"),
                 ["bad.labels.yaml: not valid YAML"]),
    "typo field": (_edit_labels(contact=[[True, True]]), ["bad.labels.yaml", "unknown field(s) contact"]),
    "non-string key": (lambda src: (src / "bad.labels.yaml").write_text((src / "bad.labels.yaml").read_text()
                                                                        + "7: x\n"),
                       ["bad.labels.yaml", "field names must be strings, got 7"]),
    "missing label file": (lambda src: (src / "bad.labels.yaml").unlink(),
                           ["bad.bag: missing label file bad.labels.yaml"]),
}
