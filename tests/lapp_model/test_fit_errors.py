"""``python -m lapp_model fit`` given a bad ``--model.init_from`` or ``--ckpt_path`` (issue 25).

Each is the user's mistake: one line ``error: ...`` naming the path, exit 1, and ``-v`` shows the
traceback, as every stage reports one (``lapp_data.cli.user_errors``); never LightningCLI's raw
``ModelLoadError`` or torch's ``UnpicklingError``. The errors come before a step is trained (the
runs below would train for 100 steps), so the tests take seconds.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.support.paths import ROOT
from tests.support.trained_models import tiny_config


class RunsCode:
    """A pickle payload: unpickling it calls ``os.system``, which here creates a marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _fit_args(shards: Path, out: Path, *extra: str) -> list[str]:
    """A tiny RGB run of 100 steps on ``shards``: if the error came after training began, it would show."""
    return ["fit", "-c", str(tiny_config(out.parent / "tiny.yaml")), "--data.shards", str(shards),
            "--data.val_splits", "[train]", "--data.num_workers", "0", "--trainer.max_steps", "100",
            "--trainer.default_root_dir", str(out), "--trainer.logger", "false", "--trainer.callbacks", "null",
            *extra]


def _fit(shards: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    """``python -m lapp_model fit ...`` in its own process, as a user runs it (Lightning logs to the stderr it
    found first, so in-process runs would share one stream between tests)."""
    command = [sys.executable, "-m", "lapp_model", *_fit_args(shards, out, *extra)]
    return subprocess.run(command, check=False, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=300)


def _one_line_error(rc: int, err: str, *words: str) -> str:
    """One line says what is wrong, the last; before it at most Lightning's log of a run's start
    (``Seed set to 0``), which every run prints."""
    assert rc == 1, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert lines and lines[-1].startswith("error: "), err
    assert sum(line.startswith("error") for line in lines) == 1 and len(lines) <= 2, err
    for word in words:
        assert word in lines[-1], (word, err)
    return lines[-1]


def _not_an_export(tmp_path: Path) -> Path:
    folder = tmp_path / "not_a_model"
    folder.mkdir()
    (folder / "config.json").write_text("{}")
    return folder


@pytest.mark.parametrize("folder", ["missing", "not an export"])
def test_init_from_a_bad_directory_is_one_line(colour_shards, tmp_path, folder):
    model = tmp_path / "no_such_model" if folder == "missing" else _not_an_export(tmp_path)
    done = _fit(colour_shards, tmp_path / "run", "--model.init_from", str(model))
    _one_line_error(done.returncode, done.stderr, str(model))
    assert not (tmp_path / "run").exists(), "nothing was trained"


def test_init_from_with_verbose_shows_the_traceback(colour_shards, tmp_path):
    model = _not_an_export(tmp_path)
    done = _fit(colour_shards, tmp_path / "run", "--model.init_from", str(model), "-v")
    assert done.returncode == 1, done.stderr
    assert "Traceback" in done.stderr and "ModelLoadError" in done.stderr and f"error: {model}" in done.stderr


def _crafted(tmp_path: Path, kind: str) -> Path:
    """A checkpoint file of the given kind of wrong."""
    ckpt = tmp_path / f"{kind.replace(' ', '_')}.ckpt"
    if kind in ("runs code", "runs code (legacy format)"):
        torch.save({"state_dict": {}, "hyper_parameters": {"network": RunsCode(tmp_path / "ran")}}, ckpt,
                   _use_new_zipfile_serialization=kind == "runs code")
    elif kind == "truncated":
        torch.save({"state_dict": {"w": torch.zeros(64)}}, ckpt)
        data = ckpt.read_bytes()
        ckpt.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        ckpt.write_bytes(b"PK\x03\x04 not a zip, not a pickle" * 4)
    elif kind == "no state_dict":
        torch.save({"weights": torch.zeros(3)}, ckpt)
    return ckpt


BAD_CHECKPOINTS = [("runs code", ("refused", "not a LAPP checkpoint", "system")),
                   ("runs code (legacy format)", ("refused", "system")),
                   ("truncated", ("not a readable checkpoint",)),
                   ("garbage", ("not a readable checkpoint",)),
                   ("no state_dict", ("not a Lightning checkpoint",))]


@pytest.mark.parametrize("kind, words", BAD_CHECKPOINTS, ids=[kind for kind, _ in BAD_CHECKPOINTS])
def test_a_bad_ckpt_path_is_refused_naming_it(tmp_path, kind, words):
    from lapp_model.training.checkpoint import CheckpointError, check_resume_checkpoint

    ckpt = _crafted(tmp_path, kind)
    with pytest.raises(CheckpointError) as refused:
        check_resume_checkpoint(str(ckpt))
    message = str(refused.value)
    assert message.startswith(f"--ckpt_path {ckpt}: "), message
    assert all(word in message for word in words), message
    assert not (tmp_path / "ran").exists(), "unpickling the checkpoint ran its code"


def test_a_missing_ckpt_path_is_refused_and_lightning_names_pass():
    from lapp_model.training.checkpoint import CheckpointError, check_resume_checkpoint

    with pytest.raises(CheckpointError, match=r"^--ckpt_path nope.ckpt: no such checkpoint$"):
        check_resume_checkpoint("nope.ckpt")
    for name in (None, "last", "best", "hpc", "registry:model", "s3://bucket/run.ckpt"):
        check_resume_checkpoint(name)  # Lightning resolves these itself


@pytest.mark.parametrize("kind", ["runs code", "garbage"])
def test_fit_refuses_a_bad_checkpoint_in_one_line(colour_shards, tmp_path, kind):
    """Through the command line: one line on stderr, exit 1, before anything is trained."""
    ckpt = _crafted(tmp_path, kind)
    done = _fit(colour_shards, tmp_path / "run", "--ckpt_path", str(ckpt))
    _one_line_error(done.returncode, done.stderr, f"--ckpt_path {ckpt}", dict(BAD_CHECKPOINTS)[kind][0])
    assert not (tmp_path / "ran").exists(), "unpickling the checkpoint ran its code"
    assert not (tmp_path / "run").exists(), "nothing was trained"


def test_fit_with_verbose_shows_the_checkpoint_traceback(colour_shards, tmp_path):
    done = _fit(colour_shards, tmp_path / "run", "--ckpt_path", str(_crafted(tmp_path, "runs code")), "-v")
    assert done.returncode == 1 and "Traceback" in done.stderr and "UnpicklingError" in done.stderr, done.stderr
    assert not (tmp_path / "ran").exists()


@pytest.mark.slow
def test_a_real_checkpoint_still_resumes(rgb_checkpoint, colour_shards, tmp_path):
    """The check lets a checkpoint that fit wrote through, and Lightning's own load then reads it."""
    from lapp_model.__main__ import main

    args = _fit_args(colour_shards, tmp_path / "run", "--ckpt_path", str(rgb_checkpoint))
    args[args.index("100")] = "5"  # one step past the checkpoint's four
    assert main(args) == 0
