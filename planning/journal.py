"""What ``planning.run`` has finished, kept as it finishes: a kill loses one problem, not the run.

Each (task, planner, collision) output folder holds ``journal.run.jsonl``: one JSON line per
finished problem, ``{"key", "index", "row", "problem"}``, appended and fsynced the moment the
problem is done. ``results.parquet``, ``results.json``, the summary and ``problems.json`` are
rebuilt from it at the end, so they exist only for a finished run and always agree with the
journal. The journal is a run record (``lapp_data.files``): its lines come in the order the
problems finished and carry their wall-clock times, so DVC does not hash it; the files rebuilt
from it are in problem order and keep the times apart (``planning.results.TIMINGS_NAME``).

- ``key`` names the configuration that made the row (``run_config.config_key``): a rerun keeps only
  rows of its own key and plans the rest; a row of another configuration is never reused.
- A rerun starts by dropping what it will not keep: rows of another key or of problems beyond
  ``--problems``, failed rows (planned again: a fixed environment may let them pass), rows whose
  recording is gone, a line torn by a kill. The ``.rrd`` files such rows name, the results of the
  previous run and dead writers' temporaries go with them; kept lines are rewritten byte for byte.
  Only files this tool writes are removed, never others in the folder.
- A recording is written under a ``.partial-<pid>`` name and renamed into place only after its row
  is in the journal, so no ``.rrd`` ever exists that no row names (a later rerun can clean it up).
- One run at a time per output folder (``lock_output``): a second one refuses instead of
  interleaving rows.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lapp_data.files import RUN_RECORD_SUFFIX, OutputBusyError, remove_dead_leftovers, write_bytes_atomic

log = logging.getLogger(__name__)

JOURNAL_NAME = "journal.run.jsonl"  # a run record: .dvcignore's *.run.jsonl
LEGACY_JOURNAL_NAME = "journal.jsonl"
"""What the journal was called before it became a run record; a rerun renames it and resumes."""
TIMINGS_NAME = "timings" + RUN_RECORD_SUFFIX
"""Each problem's wall-clock times and the combination's time figures, apart from the results."""
RESULT_NAMES = ("results.parquet", "results.json", "summary.json", "success_table.md", "config.json",
                "problems.json", TIMINGS_NAME)
"""The files rebuilt from the journal at the end of a run (``problems.json`` only in the flat layout)."""
RECORDING_SUFFIX = ".rrd"
FAILED_STATUSES = ("error", "generation_error")
"""Row statuses of a problem that raised instead of being planned: retried by a rerun."""


@contextlib.contextmanager
def lock_output(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` for one run; refuse if another run holds it.

    ``flock`` on the folder itself: no lock file to leave behind, and the kernel releases the
    lock when the holder dies, so a killed run never blocks its rerun.
    """
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise OutputBusyError(f"{folder}: another planning run is writing this folder; wait for it "
                                      "or choose another --out") from exc
            raise
        yield
    finally:
        os.close(fd)


@dataclass(frozen=True)
class Entry:
    """One journal line: a problem's result row (and the problem, None if it could not be made)."""

    key: str
    index: int
    row: dict
    problem: dict | None
    line: bytes
    """The line as written (newline included), kept so a rewrite leaves it byte-identical."""


def encode_entry(key: str, index: int, row: dict, problem: dict | None) -> bytes:
    data = dict(key=key, index=index, row=row, problem=problem)
    return (json.dumps(data, default=json_default, allow_nan=True, separators=(",", ":")) + "\n").encode()


def decode_entry(line: bytes) -> Entry:
    data = json.loads(line)
    return Entry(key=str(data["key"]), index=int(data["index"]), row=data["row"], problem=data["problem"],
                 line=line)


def read_entries(path: Path) -> list[Entry]:
    """Every complete, readable line of the journal at ``path`` (a torn or corrupt one is skipped)."""
    if not path.exists():
        return []
    entries = []
    lines = path.read_bytes().split(b"\n")
    for number, text in enumerate(lines[:-1], 1):  # the piece after the last newline is torn (or empty)
        try:
            entries.append(decode_entry(text + b"\n"))
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("%s line %d: unreadable, planned again (%s)", path, number, exc)
    return entries


class Journal:
    """The journal of one output folder, for one configuration ``key`` (see the module docstring)."""

    def __init__(self, folder: Path, key: str):
        self.folder = Path(folder)
        self.key = key
        self.path = self.folder / JOURNAL_NAME
        self.kept: dict[int, Entry] = {}

    def resume(self, indices: range, record: bool) -> dict[int, Entry]:
        """Keep this configuration's finished rows among ``indices``; remove everything stale.

        ``record``: rows must have their ``.rrd`` (a row whose recording is missing is planned again).
        Returns the kept entries by problem index.
        """
        remove_dead_leftovers(self.folder, "*.partial-*")
        remove_dead_leftovers(self.folder, ".*.tmp-*")
        legacy = self.folder / LEGACY_JOURNAL_NAME
        if legacy.is_file() and not self.path.exists():
            os.replace(legacy, self.path)
        entries = read_entries(self.path)
        latest = {e.index: e for e in entries if e.key == self.key}  # a later line of a problem supersedes
        kept = {i: e for i, e in latest.items() if self._keeps(e, indices, record)}
        previous_results = self._previous_result_rows()
        named = {_recording_name(e.row) for e in entries} | {_recording_name(r) for r in previous_results}
        keep_names = {_recording_name(e.row) for e in kept.values()}
        for name in sorted(n for n in named - keep_names if n):
            (self.folder / name).unlink(missing_ok=True)
        if entries or previous_results:
            for name in RESULT_NAMES:
                (self.folder / name).unlink(missing_ok=True)
        self._rewrite(entries, kept)
        self.kept = kept
        return kept

    def append(self, index: int, row: dict, problem: dict | None, staged_recording: Path | None = None) -> Entry:
        """Add one finished problem (fsynced), then move its staged recording into place."""
        line = encode_entry(self.key, index, row, problem)
        with open(self.path, "ab") as stream:
            stream.write(line)
            stream.flush()
            os.fsync(stream.fileno())
        if staged_recording is not None:
            os.replace(staged_recording, self.folder / _recording_name(row))
        entry = decode_entry(line)
        self.kept[index] = entry
        return entry

    def entries(self) -> list[Entry]:
        """This run's rows, by problem index."""
        return [self.kept[i] for i in sorted(self.kept)]

    # -- helpers --------------------------------------------------------------------------------
    def _keeps(self, entry: Entry, indices: range, record: bool) -> bool:
        if entry.key != self.key or entry.index not in indices:
            return False
        if entry.row.get("status") in FAILED_STATUSES:
            return False
        name = _recording_name(entry.row)
        return not record or bool(name) and (self.folder / name).is_file()

    def _rewrite(self, entries: list[Entry], kept: dict[int, Entry]) -> None:
        """Leave exactly the kept lines (in their order, byte for byte); no write if nothing changes."""
        lines = b"".join(e.line for e in entries if kept.get(e.index) is e)
        if self.path.exists() and self.path.read_bytes() == lines:
            return
        if not lines:
            self.path.unlink(missing_ok=True)
            return
        write_bytes_atomic(self.path, lines)

    def _previous_result_rows(self) -> list[dict]:
        """The rows of an earlier run's ``results.json`` here, if it is one this tool wrote."""
        try:
            rows = json.loads((self.folder / "results.json").read_text())
        except (OSError, ValueError):
            return []
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "problem_id" in r and "recording" in r
                                                 for r in rows):
            return []
        return rows


def _recording_name(row: dict) -> str | None:
    """The file name of a row's ``.rrd`` inside its folder (None without one or for a foreign name)."""
    recording = row.get("recording")
    if not isinstance(recording, str):
        return None
    name = Path(recording).name
    return name if name.endswith(RECORDING_SUFFIX) and name == f"{row.get('problem_id')}{RECORDING_SUFFIX}" else None


def json_default(o):
    """numpy values as plain JSON; anything else as its string (strict files, no pickling)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
