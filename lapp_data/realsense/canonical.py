"""A librealsense ``.db3`` recording rewritten so its bytes depend only on the frames recorded.

``rs.recorder`` stamps each message with the wall-clock time since the recording started (the
``messages.timestamp`` column and each image's and camera info's ``header.stamp``), leaves its
CDR padding bytes uninitialised, and lays out sqlite pages as its writes came; so two
recordings of the same frames differ, and so would the episodes the pure reader makes of them
(it takes a frame's time from those stamps). ``canonical_recording`` rewrites one:

- every message of a frame (a stream's ``image/data``, ``image/metadata`` and ``image/camera_info``,
  which the recorder writes with one log time) gets the frame's own time, its librealsense
  timestamp (the ``timestamp=`` of its ``image/metadata``: the sensor's clock, what librealsense
  plays back) less the first frame's, as both the log time and ``header.stamp``; messages the
  recorder writes before streaming (log time 0: info, options, extrinsics) keep theirs;
- every message is deserialised and serialised again (``rosbags``, ROS 2 Humble types), which
  zeroes the padding and changes nothing else;
- the messages are renumbered in (time, recorded order), and the file is built afresh by
  Python's ``sqlite3``: the recorder's own schema, page size and topics, one transaction, so the
  pages are a function of the rows (and of the sqlite library's version, which its header names).

The result is still the recording librealsense wrote: it plays it (``RealSenseFrames``), and both
``ingest_real`` readers read it. A message at a later log time that belongs to no frame (an
option changed while streaming) has no frame time to take: ``CanonicalError``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import sqlite3
from pathlib import Path
from typing import Any

from lapp_data.files import tmp_path
from lapp_data.rosbag.db3 import SQLITE_MAGIC
from lapp_data.rosbag.errors import BagError
from lapp_data.rosbag.librealsense import key_values

FRAME_TOPIC = re.compile(r"^(/device_\d+/sensor_\d+/[^/]+_\d+)/image/")
"""A frame message's topic; group 1 is its stream (``/device_0/sensor_1/Color_0``)."""
METADATA = "/image/metadata"


class CanonicalError(ValueError):
    """A recording this rewrite cannot make canonical; one line naming it and the message."""


def _frame_times(rows: list[tuple], names: dict[int, str], store: Any, where: str) -> dict[tuple[str, int], int]:
    """``(stream, recorded log time) -> the frame's librealsense timestamp (ns)``, from each stream's metadata."""
    stamps: dict[tuple[str, int], int] = {}
    for _, topic_id, log_time, data in rows:
        topic = names[topic_id]
        match = FRAME_TOPIC.match(topic)
        if not match or not topic.endswith(METADATA):
            continue
        text = _cdr(f"{where}: {topic}", store.deserialize_cdr, data, "std_msgs/msg/String").data
        try:
            stamp_ms = float(key_values(text, f"{where}: {topic}", strict=False)["timestamp"])
        except (KeyError, ValueError, BagError):
            raise CanonicalError(f"{where}: {topic} at {log_time} ns: no timestamp= in {text[:80]!r}") from None
        stamps[(match.group(1), int(log_time))] = round(stamp_ms * 1e6)
    return stamps


def _cdr(where: str, step: Any, *args: Any) -> Any:
    """``step(*args)``, a CDR (de)serialisation; a message it cannot handle is a ``CanonicalError`` naming it."""
    try:
        return step(*args)
    except Exception as exc:  # noqa: BLE001 -- rosbags' own errors, KeyError for an unknown type, struct errors
        raise CanonicalError(f"{where}: cannot rewrite it ({type(exc).__name__}: {exc})") from None


def _with_stamp(message: Any, ns: int) -> Any:
    stamp = dataclasses.replace(message.header.stamp, sec=ns // 10**9, nanosec=ns % 10**9)
    return dataclasses.replace(message, header=dataclasses.replace(message.header, stamp=stamp))


def canonical_rows(source: Path, frames_per_stream: int | None = None) -> tuple[list[str], int, list[tuple],
                                                                               list[tuple]]:
    """``(schema SQL, page size, topic rows, message rows)`` of ``source`` made canonical (module docstring);
    with ``frames_per_stream``, a stream with another number of frames (one the recorder dropped) is a
    ``CanonicalError``."""
    # rosbags (heavy): the CDR (de)serialiser, only when a recording is rewritten
    from rosbags.typesys import Stores, get_typestore

    source = Path(source)
    where = source.name
    with open(source, "rb") as file:
        if file.read(len(SQLITE_MAGIC)) != SQLITE_MAGIC:
            raise CanonicalError(f"{where}: not an sqlite3 database")
    db = sqlite3.connect(f"{source.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    try:
        schema = [sql for (sql,) in db.execute("SELECT sql FROM sqlite_master WHERE sql IS NOT NULL "
                                               "AND name NOT LIKE 'sqlite_%' ORDER BY rowid")]
        (page_size,), = db.execute("PRAGMA page_size").fetchall()
        topics = db.execute("SELECT * FROM topics ORDER BY id").fetchall()
        rows = db.execute("SELECT id, topic_id, timestamp, data FROM messages ORDER BY id").fetchall()
    except sqlite3.Error as exc:
        raise CanonicalError(f"{where}: not a librealsense recording ({exc})") from None
    finally:
        db.close()
    names = {int(t[0]): str(t[1]) for t in topics}
    types = {int(t[0]): str(t[2]) for t in topics}
    store = get_typestore(Stores.ROS2_HUMBLE)
    frames = _frame_times(rows, names, store, where)
    if frames_per_stream is not None:
        counts: dict[str, int] = {}
        for stream, _ in frames:
            counts[stream] = counts.get(stream, 0) + 1
        wrong = {stream: n for stream, n in sorted(counts.items()) if n != frames_per_stream}
        if wrong or not counts:
            raise CanonicalError(f"{where}: expected {frames_per_stream} frames a stream, got "
                                 f"{', '.join(f'{n} of {s}' for s, n in wrong.items()) or 'no stream'}")
    first = min(frames.values(), default=0)
    rewritten = []
    for order, (_, topic_id, log_time, data) in enumerate(rows):
        topic = names[topic_id]
        message = _cdr(f"{where}: {topic} message {order}", store.deserialize_cdr, data, types[topic_id])
        match = FRAME_TOPIC.match(topic)
        if log_time == 0:
            time_ns = 0
        elif match and (match.group(1), int(log_time)) in frames:
            time_ns = frames[(match.group(1), int(log_time))] - first
            if hasattr(message, "header"):
                message = _with_stamp(message, time_ns)
        else:
            raise CanonicalError(f"{where}: {topic} at {log_time} ns belongs to no frame (no {METADATA} "
                                 f"of its stream at that time): it has no frame time to take")
        raw = _cdr(f"{where}: {topic} message {order}", store.serialize_cdr, message, types[topic_id])
        rewritten.append((time_ns, order, topic_id, bytes(raw)))
    rewritten.sort(key=lambda row: row[:2])
    messages = [(k + 1, topic_id, time_ns, data) for k, (time_ns, _, topic_id, data) in enumerate(rewritten)]
    return schema, int(page_size), topics, messages


def canonical_recording(path: Path, frames_per_stream: int | None = None) -> Path:
    """Rewrite the librealsense ``.db3`` at ``path`` in place (whole or not at all; module docstring);
    ``frames_per_stream``: how many frames each stream must hold (``canonical_rows``)."""
    path = Path(path)
    schema, page_size, topics, messages = canonical_rows(path, frames_per_stream)
    partial = tmp_path(path)
    try:
        db = sqlite3.connect(partial, isolation_level=None)
        try:
            db.execute(f"PRAGMA page_size = {page_size}")
            db.execute("PRAGMA journal_mode = OFF")  # a new file, moved into place whole: nothing to roll back
            db.execute("BEGIN")
            for sql in schema:
                db.execute(sql)
            if topics:
                db.executemany(f"INSERT INTO topics VALUES ({','.join('?' * len(topics[0]))})", topics)
            db.executemany("INSERT INTO messages (id, topic_id, timestamp, data) VALUES (?, ?, ?, ?)", messages)
            db.execute("COMMIT")
        finally:
            db.close()
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return path


__all__ = ["FRAME_TOPIC", "CanonicalError", "canonical_recording", "canonical_rows"]
