"""Helpers for the reliability tests: kill a stage at a random point, compare folders byte for byte.

A kill test runs a stage once uninterrupted (the reference), then runs it again into a fresh
folder, SIGKILLs it at a seeded random moment after it has shown progress, reruns it, and
checks that the result is byte-identical to the reference and that nothing was left behind.
"""

from __future__ import annotations

import hashlib
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

LEFTOVER_MARKERS = (".partial-", ".tmp-", ".old-", ".tmp")

ENV = {**os.environ, "DVC_NO_ANALYTICS": "1", "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}


def stage(module: str, *args: object) -> list[str]:
    """The command line of ``python -m module args...`` with this interpreter."""
    return [sys.executable, "-m", module, *map(str, args)]


def run_stage(cmd: list[str], cwd: Path | None = None, timeout: float = 600,
              env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` to the end; ``env`` replaces ``ENV`` (e.g. to pass the session's cache folder)."""
    return subprocess.run(cmd, check=False, cwd=cwd, env=env or ENV, capture_output=True, text=True, timeout=timeout)


def kill_at_random_point(cmd: list[str], started: Callable[[], bool], seed: int, max_delay_s: float,
                         cwd: Path | None = None, timeout: float = 300, env: dict[str, str] | None = None) -> bool:
    """Start ``cmd``, wait until ``started()`` is true, sleep a seeded random time, SIGKILL it.

    Returns True when the process was killed, False when it finished first (the caller then
    knows the kill point fell after the end and may retry with a shorter delay).
    """
    delay = random.Random(seed).uniform(0.0, max_delay_s)
    proc = subprocess.Popen(cmd, cwd=cwd, env=env or ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + timeout
    try:
        while not started():
            if proc.poll() is not None:
                return False
            if time.monotonic() > deadline:
                raise TimeoutError(f"{cmd}: showed no progress in {timeout} s")
            time.sleep(0.02)
        time.sleep(delay)
        if proc.poll() is not None:
            return False
        os.killpg(proc.pid, signal.SIGKILL)  # the whole group: worker processes die with it
        proc.wait()
        return True
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def tree_digest(root: Path, ignore: Iterable[str] = ()) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root`` (names in ``ignore`` are skipped)."""
    root = Path(root)
    skip = set(ignore)
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip}


def leftovers(root: Path) -> list[str]:
    """Temporary or partial files and folders under ``root`` and beside it."""
    root = Path(root)
    found = [p for p in root.rglob("*") if any(m in p.name for m in LEFTOVER_MARKERS)]
    found += [p for p in root.parent.glob(f".{root.name}*") if p != root]
    found += [p for p in root.parent.glob(f"{root.name}.*") if any(m in p.name for m in LEFTOVER_MARKERS)]
    return sorted(str(p) for p in found)
