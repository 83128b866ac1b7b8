"""Reading a librealsense ``.db3`` recording: one ROS 2 sqlite3 storage file, no ``metadata.yaml``.

The current RealSense SDK (``rs.recorder``, the RealSense Viewer, ``rs-record``) records to a
single ``NAME.db3``: the ``topics`` and ``messages`` tables of ROS 2's sqlite3 storage, CDR
messages, and no ``metadata.yaml`` beside it (so ``rosbags``' ROS 2 reader, which starts from
that file, cannot open it). ``Db3Reader`` reads the two tables with Python's ``sqlite3`` and
offers what ``RosbagSource`` uses of a ``rosbags`` reader (``topics``, ``connections`` with
their message counts, ``messages(connections=...)``), so the rest of ``lapp_data.rosbag``
deserialises and decodes its messages exactly as it does a bag's. The file is opened read-only
and immutable: reading a recording never writes beside it (no ``-journal`` / ``-wal`` files).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lapp_data.rosbag.errors import BagError

DB3_SUFFIX = ".db3"
SQLITE_MAGIC = b"SQLite format 3\x00"
"""The first 16 bytes of every sqlite3 database file."""


def is_db3_recording(path: Path) -> bool:
    """A ``NAME.db3`` file (what the reader is for; whether it really is sqlite is checked on opening)."""
    path = Path(path)
    return path.suffix == DB3_SUFFIX and path.is_file()


@dataclass(frozen=True)
class TopicInfo:
    msgtype: str | None


class Db3Reader:
    """The ``rosbags`` reader surface over one ``.db3`` file (``open``, ``close``, ``topics``,
    ``connections``, ``messages``); errors are raised as they come (``RosbagSource`` words them)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._db: sqlite3.Connection | None = None
        self.connections: list[Any] = []
        self.topics: dict[str, TopicInfo] = {}

    def open(self) -> None:
        # rosbags (heavy): its Connection types, so RosbagSource treats these like a bag's
        from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat

        with open(self.path, "rb") as file:
            magic = file.read(len(SQLITE_MAGIC))
        if magic != SQLITE_MAGIC:
            raise ValueError(f"not an sqlite3 database (first bytes {magic!r}, expected {SQLITE_MAGIC!r})")
        db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        try:
            tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            missing = {"topics", "messages"} - tables
            if missing:
                raise ValueError(f"not a ROS 2 sqlite3 recording: no {' or '.join(sorted(missing))} table")
            counts = dict(db.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
            rows = db.execute("SELECT id, name, type, serialization_format FROM topics ORDER BY id").fetchall()
        except BaseException:
            db.close()
            raise
        self._db = db
        msgdef = MessageDefinition(MessageDefinitionFormat.NONE, "")
        self.connections = [Connection(id=int(topic_id), topic=str(name), msgtype=str(msgtype), msgdef=msgdef,
                                       digest="", msgcount=int(counts.get(topic_id, 0)),
                                       ext=ConnectionExtRosbag2(serialization_format=str(fmt),
                                                                offered_qos_profiles=[]),
                                       owner=self)
                            for topic_id, name, msgtype, fmt in rows]
        types: dict[str, set[str]] = {}
        for connection in self.connections:
            types.setdefault(connection.topic, set()).add(connection.msgtype)
        self.topics = {name: TopicInfo(next(iter(found)) if len(found) == 1 else None)
                       for name, found in types.items()}

    def close(self) -> None:
        if self._db is not None:
            db, self._db = self._db, None
            db.close()

    def messages(self, connections: Sequence[Any]) -> Iterator[tuple[Any, int, bytes]]:
        """``(connection, log_time_ns, raw CDR bytes)`` of these connections, in recording order."""
        if self._db is None:
            raise BagError(f"{self.path.name}: the recording is not open")
        by_id = {c.id: c for c in connections}
        if not by_id:
            return
        marks = ",".join("?" * len(by_id))
        query = f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) ORDER BY timestamp, id"
        for topic_id, timestamp, data in self._db.execute(query, list(by_id)):
            yield by_id[topic_id], int(timestamp), data


__all__ = ["DB3_SUFFIX", "SQLITE_MAGIC", "Db3Reader", "is_db3_recording"]
