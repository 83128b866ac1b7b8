"""Lightning checkpoints that do not name the folder the repository was cloned into.

``ModelCheckpoint`` keeps its state (``dirpath``, ``best_model_path``, ``best_k_models``, ...) as
absolute paths, so ``best.ckpt`` made in ``/home/a/lapp`` and in ``/tmp/lapp`` differ in bytes and a
fresh clone's ``make run`` rewrites ``dvc.lock`` (issue 25). The training module writes those paths
relative to the working directory (the repository root, where DVC runs every stage) when they lie
under it, and resolves them again on load, so resuming with ``--ckpt_path`` restores the best
score as before.
"""

from __future__ import annotations

import os
from pathlib import Path

PATH_FIELDS = ("best_model_path", "dirpath", "kth_best_model_path", "last_model_path")
"""The path-valued fields of ``ModelCheckpoint.state_dict()``; ``best_k_models`` is keyed by path."""


def _relative(path, root: Path):
    if not isinstance(path, str) or not os.path.isabs(path):
        return path
    try:
        return str(Path(path).relative_to(root))
    except ValueError:  # outside the working directory: keep it as it is
        return path


def _absolute(path, root: Path):
    if not isinstance(path, str) or not path or os.path.isabs(path):
        return path
    return os.path.realpath(root / path)


def _rewrite(checkpoint: dict, convert) -> None:
    root = Path.cwd().resolve()
    for state in (checkpoint.get("callbacks") or {}).values():
        if not isinstance(state, dict) or "best_model_path" not in state:
            continue  # not a ModelCheckpoint's state
        for field in PATH_FIELDS:
            if field in state:
                state[field] = convert(state[field], root)
        if isinstance(state.get("best_k_models"), dict):
            state["best_k_models"] = {convert(k, root): v for k, v in state["best_k_models"].items()}


def make_paths_relative(checkpoint: dict) -> None:
    """Rewrite the checkpoint callbacks' paths under the working directory as relative ones (in place)."""
    _rewrite(checkpoint, _relative)


def resolve_relative_paths(checkpoint: dict) -> None:
    """Undo ``make_paths_relative`` against the working directory (in place), before the callbacks load."""
    _rewrite(checkpoint, _absolute)
