"""Crash-safe file writes and the clean-up of what killed processes leave behind.

Every stage writes its outputs the same way, so one rule holds everywhere: a finished file
appears under its final name in one ``os.replace``; until then it lives under a name that
carries the writer's process id. A rerun can therefore tell a dead writer's leftover (safe to
delete) from a concurrent writer's live file (never touched), by asking whether that process
still exists.

- ``<name>.partial-<pid>``: a large output being written in place (episodes, staged datasets).
- ``.<name>.tmp-<pid>``: a small file being replaced (JSON, Parquet results, weights).

Two more kinds of file live beside a stage's data without being part of it, and ``.dvcignore``
keeps both out of DVC's hashes (``tests/repo/test_dvcignore.py`` asks DVC itself), so
the same commit and seed give the same hashed bytes on any machine:

- ``<name>.run.json`` (``run_record_path``): what one run did and how long it took (timings,
  what it rendered or kept). A resumed run, a loaded machine or another thread count changes
  it; the data beside it stays the same.
- ``.<stage>-<config hash>.writer-lock`` (``config_writers``): held by the runs writing a
  folder, so that a run of another config refuses instead of replacing their files.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lapp_data.cli import UserInputError

RUN_RECORD_SUFFIX = ".run.json"
WRITER_LOCK_SUFFIX = ".writer-lock"

_PID_SUFFIX = re.compile(r"(?:\.partial|\.tmp|\.old)-(\d+)$")


def _is_zombie(pid: int) -> bool:
    """Whether ``pid`` has exited but is not yet reaped (Linux ``/proc``; elsewhere False).

    A killed stage's worker processes are orphans until init reaps them, which in a container
    can take a second or more; ``kill(pid, 0)`` still succeeds on them, yet they write nothing.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    fields = stat.rpartition(")")[2].split()  # the command name in parentheses may hold spaces
    return bool(fields) and fields[0] in ("Z", "X")


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists and can still write (ours counts as alive)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    return not _is_zombie(pid)


def writer_pid(path: Path) -> int | None:
    """The process id a ``.partial-<pid>`` / ``.tmp-<pid>`` / ``.old-<pid>`` name carries, else None."""
    match = _PID_SUFFIX.search(Path(path).name)
    return int(match.group(1)) if match else None


def partial_path(path: Path) -> Path:
    """Where this process writes ``path`` before renaming it into place."""
    path = Path(path)
    return path.with_name(f"{path.name}.partial-{os.getpid()}")


def tmp_path(path: Path) -> Path:
    """A hidden temporary name beside ``path``, unique to this process and thread.

    The thread id keeps two threads of one process from sharing (and tearing) one temporary
    file; the process id stays last so ``writer_pid`` can tell a dead writer's leftover.
    """
    path = Path(path)
    return path.with_name(f".{path.name}.t{threading.get_ident()}.tmp-{os.getpid()}")


def remove_dead_leftovers(folder: Path, pattern: str = "*") -> list[Path]:
    """Delete files or folders matching ``pattern`` whose writer process is gone.

    Only names carrying a writer pid are considered; a live process's file (this one's
    included) is never removed, so two runs into one folder do not break each other.
    """
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for candidate in folder.glob(pattern):
        pid = writer_pid(candidate)
        if pid is None or pid_alive(pid):
            continue
        if candidate.is_dir() and not candidate.is_symlink():
            shutil.rmtree(candidate, ignore_errors=True)
        else:
            candidate.unlink(missing_ok=True)
        removed.append(candidate)
    return removed


@contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``folder`` itself, waiting for any other holder.

    Locking the folder leaves no lock file behind, and the kernel releases the lock when its
    holder dies, so a killed process never blocks the next one. Processes that must not do one
    piece of work at the same time (two builds swapping one dataset, the ranks of a training run
    filling one cache entry) take it in turns; the lock is advisory, on one machine's file system.
    """
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class OutputBusyError(UserInputError):
    """Another run is writing the output folder, and sharing it would mix their results."""


def run_record_path(path: Path) -> Path:
    """Where the per-run figures of the output ``path`` go: ``NAME.run.json`` beside it."""
    path = Path(path)
    return path.with_name(path.name.removesuffix(".json") + RUN_RECORD_SUFFIX)


def _try_exclusive(path: Path) -> bool | None:
    """Whether nobody holds a lock on ``path`` (None: the file is gone)."""
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


@contextmanager
def config_writers(folder: Path, stage: str, config_sha: str) -> Iterator[None]:
    """Let the runs of one config write ``folder`` together and refuse a run of another config.

    Two runs of one config make the same files, so they may share a folder (each resumes over
    the other's work); a run of another config would replace their files under them, so it
    stops with ``OutputBusyError`` before writing anything. Each run holds a shared ``flock`` on
    ``.<stage>-<config hash>.writer-lock`` while it runs; claims and releases happen under
    ``folder_lock``, so two runs starting together cannot both pass. A killed run's lock file is
    unlocked by the kernel and removed by the next run.
    """
    folder = Path(folder)
    mine = folder / f".{stage}-{config_sha[:16]}{WRITER_LOCK_SUFFIX}"
    with folder_lock(folder):
        fd = os.open(mine, os.O_CREAT | os.O_RDWR, 0o644)
        fcntl.flock(fd, fcntl.LOCK_SH)
        try:
            for other in sorted(folder.glob(f".{stage}-*{WRITER_LOCK_SUFFIX}")):
                if other == mine:
                    continue
                free = _try_exclusive(other)
                if free:
                    other.unlink(missing_ok=True)  # a killed run's
                elif free is False:
                    theirs = other.name.removeprefix(f".{stage}-").removesuffix(WRITER_LOCK_SUFFIX)
                    raise OutputBusyError(
                        f"{folder}: another {stage} run of another config (config_hash {theirs[:12]}, this run's "
                        f"{config_sha[:12]}) is writing it; wait for it to finish or choose another --out")
        except BaseException:
            _release(mine, fd)
            raise
    try:
        yield
    finally:
        with folder_lock(folder):
            _release(mine, fd)


def _release(path: Path, fd: int) -> None:
    """Drop this run's shared lock; remove the file if no other run of its config holds it."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        path.unlink(missing_ok=True)
    except BlockingIOError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data: bytes, mode: int = 0o644) -> None:
    """Replace ``path`` with ``data`` in one rename; a kill leaves the old file or the new one.

    ``mode`` is set explicitly because a temporary file would otherwise keep the
    restrictive permissions of ``tempfile`` and a reader on another account could not open it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path(path)
    try:
        with open(tmp, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode())


def write_json_atomic(path: Path, data, **dumps_kwargs) -> None:
    """JSON (indented, trailing newline) written atomically; ``dumps_kwargs`` go to ``json.dumps``."""
    dumps_kwargs.setdefault("indent", 2)
    write_text_atomic(path, json.dumps(data, **dumps_kwargs) + "\n")


def sha256_file(path: Path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks so a large shard or weights file is never held twice."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(chunk_bytes), b""):
            digest.update(chunk)
    return digest.hexdigest()
