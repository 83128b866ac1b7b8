"""Lightning checkpoints: read without running code, and turned into an export.

A checkpoint is a pickle: it is opened with ``torch.load(weights_only=True)``, allowing only
tensors, plain containers and this project's config dataclasses, so a crafted ``.ckpt`` is
refused before it can run code. Only the training side knows checkpoints; an export
(:mod:`lapp_model.export`) is what everything else reads.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

import torch

from lapp_data.cli import UserInputError
from lapp_data.files import sha256_file
from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
from lapp_model.core.kinematics import KinematicChain
from lapp_model.export import export_model
from lapp_model.rgb.link_pixels import LinkPixelConfig
from lapp_model.rgb.network import LacoNetworkConfig
from lapp_model.rgbd.network import RgbdNetworkConfig
from lapp_model.rgbd.scene_points import ScenePointsConfig
from lapp_model.training.module import LacoTrainingModule

CHECKPOINT_TYPES = (ImageEncoderSpec, TextEncoderSpec, LacoNetworkConfig, KinematicChain, LinkPixelConfig,
                    RgbdNetworkConfig, ScenePointsConfig)
"""The only classes a checkpoint may ask to build: LacoTrainingModule's hyper-parameters when it was
made in Python (LightningCLI saves plain dicts). Everything else in our checkpoints is
tensors, numbers, strings and containers, which ``weights_only`` allows anyway."""


class CheckpointError(UserInputError, ValueError):
    """A checkpoint given to ``export`` or to ``fit --ckpt_path`` is unreadable, not ours, or asks to run code."""


# -- checkpoints ---------------------------------------------------------------------------
UNREADABLE_CHECKPOINT = (RuntimeError, EOFError, ValueError, KeyError, IndexError, TypeError, pickle.UnpicklingError)
"""What ``torch.load`` raises for a truncated, empty or non-torch file (a zip without its
directory, a pickle cut short, a text file read as opcodes)."""


def _first_sentence(exc: BaseException) -> str:
    """The gist of a library's message, which is often a paragraph of advice."""
    text = str(exc).strip()
    if " " not in text:  # EOFError(), KeyError(101): the type is the message
        text = f"{type(exc).__name__} {text}".strip()
    return re.split(r"\.\s|\n", text, maxsplit=1)[0]


def _refused_global(exc: pickle.UnpicklingError) -> str | None:
    """What the safe unpickler refused to build: the class or function named, or None when
    the file was not refused but unreadable. torch words it as ``Unsupported global: GLOBAL
    x.Y ...`` or ``unsupported GLOBAL x.Y whose module x is blocked``."""
    text = str(exc)
    if not text.startswith("Weights only load failed"):
        return None
    match = re.search(r"GLOBAL (\S+)", text)
    return match.group(1) if match else "an operation outside tensors and containers"


def read_checkpoint(ckpt: Path, option: str = "") -> dict:
    """A Lightning checkpoint's dict, unpickled with only tensors and our config types allowed.

    A crafted checkpoint (a ``__reduce__`` that runs code) is refused by the restricted
    unpickler before anything runs; a truncated or foreign file is reported in one line, naming
    the file (after ``option``, the command-line option that gave it, when there is one). A zip
    checkpoint's tensors are memory-mapped, not read: a check before Lightning's own load costs
    no second copy of the weights.
    """
    ckpt = Path(ckpt)
    where = f"{option} {ckpt}" if option else str(ckpt)
    try:
        with torch.serialization.safe_globals(list(CHECKPOINT_TYPES)):
            checkpoint = torch.load(str(ckpt), map_location="cpu", weights_only=True, mmap=zipfile.is_zipfile(ckpt))
    except UNREADABLE_CHECKPOINT as exc:
        asked = _refused_global(exc) if isinstance(exc, pickle.UnpicklingError) else None
        if asked is not None:
            raise CheckpointError(f"{where}: refused, not a LAPP checkpoint: unpickling it would run {asked}, "
                                  "which no LAPP checkpoint holds (only checkpoints written by "
                                  "`python -m lapp_model fit` are read; nothing in it was run)") from exc
        raise CheckpointError(f"{where}: not a readable checkpoint, truncated or not a torch file "
                              f"({_first_sentence(exc)})") from exc
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(f"{where}: not a Lightning checkpoint (no 'state_dict')")
    return checkpoint


LIGHTNING_CHECKPOINT_NAMES = ("last", "best", "hpc")
"""``--ckpt_path`` values Lightning resolves itself to a checkpoint it wrote (not a file name)."""


def check_resume_checkpoint(ckpt_path: str | Path | None) -> None:
    """Refuse a ``--ckpt_path`` (fit, validate, test, predict) that is missing, unreadable or asks to run
    code, in one line, before a model or dataset is built: Lightning would otherwise find out only
    after setting the data up, with a raw ``UnpicklingError`` or miniz message. The names Lightning
    resolves (``last``, ``best``, ``hpc``, a model registry) and remote URLs are left to it."""
    if ckpt_path is None:
        return
    text = str(ckpt_path)
    if text in LIGHTNING_CHECKPOINT_NAMES or text.lower().startswith("registry") or "://" in text:
        return
    if not Path(text).is_file():
        raise CheckpointError(f"--ckpt_path {text}: no such checkpoint")
    read_checkpoint(Path(text), option="--ckpt_path")


def _module_from_checkpoint(ckpt: Path):
    try:
        with torch.serialization.safe_globals(list(CHECKPOINT_TYPES)):
            # init_from=None: the checkpoint holds the weights; the export a run started from is not read again
            return LacoTrainingModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=True,
                                                           init_from=None)
    except (RuntimeError, ValueError, TypeError, KeyError) as exc:  # weights or hyper-parameters unlike ours
        raise CheckpointError(f"{ckpt}: not a LACO checkpoint of this code ({_first_sentence(exc)})") from exc


def export_checkpoint(ckpt: Path, out: Path, shards: Path | None = None) -> Path:
    """Lightning checkpoint -> exported model directory, without ever unpickling code."""
    checkpoint = read_checkpoint(ckpt)
    module = _module_from_checkpoint(ckpt)
    module.model.shift_collision_logit(float(module.y_l_logit_offset))
    dm = checkpoint.get("datamodule_hyper_parameters") or {}
    shards = Path(shards or dm.get("shards", "datasets/shards"))
    manifest = shards / "manifest.json"
    manifest_sha = sha256_file(manifest) if manifest.exists() else None
    metrics = {key: float(value) for key, value in (checkpoint.get("lapp_val_metrics") or {}).items()}
    return export_model(module.model, out, manifest_sha, {"validation": metrics},
                        extra={"checkpoint": str(ckpt), "trained_steps": int(checkpoint.get("global_step", 0))})
