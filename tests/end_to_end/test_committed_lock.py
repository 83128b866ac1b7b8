"""The committed ``dvc.lock`` is what the code makes: its data stages are re-run and compared.

Issue 25: ``make run`` on a fresh clone rewrote 155 lines of the committed lock, because outputs
carried per-run timings and absolute paths. Those are gone (``docs/GUARANTEES.md``, "The same bytes
on every machine"), and this test keeps it so: it copies the repository's tracked files (the
working tree's, so an uncommitted change counts) into a scratch folder, runs the smallest data
stages there with DVC itself (``dvc repro --single-item``, the stages' own commands and params) and
requires their ``dvc.lock`` entries, the hash of every output file included, to equal the
committed ones. A change to the code that the stages depend on therefore fails here until the
lock is recorded again (``make run``, then commit ``dvc.lock``).

The whole pipeline is too long for a test; ``make run`` on a fresh clone leaving ``git status``
clean is the full check (docs/RESULTS.md says when it was last done).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
STAGES = ("sim_render@unseen_instance", "sim_render@unseen_class", "preview")
"""Data stages of a minute or so each on 2 cores, between them reading every package that renders."""


def _tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return [name for name in out.decode().split("\0") if name and (REPO / name).is_file()]


def _copy_of_the_repository(dest: Path) -> Path:
    for name in _tracked_files():
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    subprocess.run(["git", "init", "-q"], cwd=dest, check=True)  # DVC wants a Git repository around it
    return dest


def _lock_entries(lock: Path) -> dict:
    stages = yaml.safe_load(lock.read_text())["stages"]
    return {name: stages.get(name) for name in STAGES}


@pytest.mark.slow
def test_the_committed_lock_is_what_the_data_stages_make(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    copy = _copy_of_the_repository(tmp_path / "repo")
    bin_dir = Path(sys.executable).parent  # the stages' `python` is this environment's
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", "DVC_NO_ANALYTICS": "1",
           "RERUN_ANALYTICS": "0", "PYTHONPATH": str(copy)}
    proc = subprocess.run([str(bin_dir / "dvc"), "repro", "--single-item", *STAGES], cwd=copy, env=env,
                          capture_output=True, text=True, timeout=1500, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    made, committed = _lock_entries(copy / "dvc.lock"), _lock_entries(REPO / "dvc.lock")
    differ = [name for name in STAGES if made[name] != committed[name]]
    assert not differ, (f"dvc.lock is not what the code makes for {differ}: run `make run` and commit dvc.lock\n"
                        + "\n".join(f"{name}:\n  committed {committed[name]}\n  made      {made[name]}"
                                    for name in differ))
