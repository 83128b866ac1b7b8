"""lapp_data.realsense.canonical (issue 26 item 4): a librealsense recording rewritten so its bytes depend
only on the frames recorded, still played by librealsense and read by the pure reader.

librealsense's recorder stamps every frame message with the wall clock (its log time and
``header.stamp``), so two recordings of the same frames differ; made canonical they are the same bytes."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

from lapp_data.realsense import RealSenseFrames
from lapp_data.realsense.canonical import CanonicalError, canonical_recording
from lapp_data.rosbag import RosbagSource
from tests.support.realsense import COLOUR_TOPIC, DEPTH_TOPIC, DEPTH_UNITS_TOPIC, Geometry, write_recording

SMALL = Geometry(depth_size=(64, 48), depth_k=(52.0, 52.5, 31.6, 23.2), colour_size=(80, 60),
                 colour_k=(68.0, 68.5, 40.3, 29.8))
N_FRAMES, FPS = 4, 30


def frame_times_ns() -> list[int]:
    return [round(i * 1000.0 / FPS * 1e6) for i in range(N_FRAMES)]


def message_times(path) -> dict[str, list[int]]:
    with sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True) as db:
        rows = db.execute("SELECT t.name, m.timestamp FROM messages m JOIN topics t ON t.id = m.topic_id "
                          "ORDER BY m.id").fetchall()
    found: dict[str, list[int]] = {}
    for name, stamp in rows:
        found.setdefault(name, []).append(stamp)
    return found


@pytest.mark.parametrize("compress", [True, False])
def test_two_recordings_of_the_same_frames_become_the_same_bytes(tmp_path, compress):
    first, second = tmp_path / "a.db3", tmp_path / "b.db3"
    for path in (first, second):
        write_recording(path, SMALL, n_frames=N_FRAMES, compress=compress)
    assert first.read_bytes() != second.read_bytes()  # the recorder's wall clock
    assert message_times(first)[COLOUR_TOPIC if compress else COLOUR_TOPIC.rsplit("/", 1)[0]] != frame_times_ns()
    for path in (first, second):
        assert canonical_recording(path) == path
    assert first.read_bytes() == second.read_bytes()
    again = first.read_bytes()
    canonical_recording(first)
    assert first.read_bytes() == again  # a canonical recording is its own canonical form
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.db3", "b.db3"]  # nothing left beside them


def test_every_frame_message_is_at_its_own_time_and_the_rest_at_zero(tmp_path):
    path = tmp_path / "r.db3"
    write_recording(path, SMALL, n_frames=N_FRAMES)
    canonical_recording(path)
    times = message_times(path)
    for name, stamps in times.items():
        if "/image/" in name:
            assert stamps == frame_times_ns(), name
        else:
            assert set(stamps) == {0}, name
    with RosbagSource(path) as bag:
        colour = list(bag.iter_color_frames(COLOUR_TOPIC))
        depth = list(bag.iter_depth_frames(DEPTH_TOPIC))
    assert [f.timestamp_ns for f in colour] == [f.stamp_ns for f in colour] == frame_times_ns()
    assert [f.stamp_ns for f in depth] == frame_times_ns()


def test_librealsense_plays_the_canonical_recording_as_the_recorded_one(tmp_path):
    raw, canonical = tmp_path / "raw.db3", tmp_path / "canonical.db3"
    written = write_recording(raw, SMALL, n_frames=N_FRAMES)
    canonical.write_bytes(raw.read_bytes())
    canonical_recording(canonical)
    played = {}
    for path in (raw, canonical):
        with RealSenseFrames.recording(path, every_frame=True) as frames:
            played[path.name] = list(frames)
    assert [f.frame_number for f in played["canonical.db3"]] == list(range(N_FRAMES))
    for ours, theirs in zip(played["canonical.db3"], played["raw.db3"], strict=True):
        np.testing.assert_array_equal(ours.colour, written.colour[ours.frame_number])
        np.testing.assert_array_equal(ours.colour, theirs.colour)
        np.testing.assert_array_equal(ours.aligned_depth, theirs.aligned_depth)
        assert ours.timestamp_ms == theirs.timestamp_ms == pytest.approx(ours.frame_number * 1000.0 / FPS, abs=1e-3)
        assert ours.intrinsics == theirs.intrinsics and ours.depth_units == theirs.depth_units


def test_what_it_cannot_make_canonical_is_one_line_and_the_file_is_kept(tmp_path):
    path = tmp_path / "r.db3"
    write_recording(path, SMALL, n_frames=2)
    with sqlite3.connect(path) as db:  # an option changed while streaming: no frame time to give it
        db.execute("UPDATE messages SET timestamp = 12345 WHERE topic_id = (SELECT id FROM topics WHERE name = ?)",
                   (DEPTH_UNITS_TOPIC,))
    before = path.read_bytes()
    with pytest.raises(CanonicalError, match=rf"r\.db3: {DEPTH_UNITS_TOPIC} at 12345 ns belongs to no frame") as err:
        canonical_recording(path)
    assert "\n" not in str(err.value) and path.read_bytes() == before
    with sqlite3.connect(path) as db:  # a vendor message type rosbags does not know
        db.execute("UPDATE messages SET timestamp = 0")
        db.execute("UPDATE topics SET type = 'realsense_msgs/msg/Vendor' WHERE name = ?", (DEPTH_UNITS_TOPIC,))
    with pytest.raises(CanonicalError, match=rf"r\.db3: {DEPTH_UNITS_TOPIC} message \d+: cannot rewrite it"):
        canonical_recording(path)
    text = tmp_path / "text.db3"
    text.write_text("not a database")
    with pytest.raises(CanonicalError, match=r"text\.db3: not an sqlite3 database"):
        canonical_recording(text)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.db3", "text.db3"]


def test_a_stream_that_lost_a_frame_is_refused_when_the_count_is_given(tmp_path):
    path = tmp_path / "r.db3"
    write_recording(path, SMALL, n_frames=3)
    kept = tmp_path / "kept.db3"
    kept.write_bytes(path.read_bytes())
    canonical_recording(kept, frames_per_stream=3)  # every frame there
    with sqlite3.connect(path) as db:  # the recorder dropped colour frame 1 (all its messages)
        (stamp,), = db.execute("SELECT timestamp FROM messages WHERE topic_id = (SELECT id FROM topics WHERE name = ?) "
                               "ORDER BY id LIMIT 1 OFFSET 1", (COLOUR_TOPIC,)).fetchall()
        db.execute("DELETE FROM messages WHERE timestamp = ? AND topic_id IN (SELECT id FROM topics WHERE name LIKE "
                   "'/device_0/sensor_1/Color_0/image/%')", (stamp,))
    before = path.read_bytes()
    lost = r"^r\.db3: expected 3 frames a stream, got 2 of /device_0/sensor_1/Color_0$"
    with pytest.raises(CanonicalError, match=lost):
        canonical_recording(path, frames_per_stream=3)
    assert path.read_bytes() == before
