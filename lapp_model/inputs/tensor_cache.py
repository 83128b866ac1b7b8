"""Tensors computed once per input and kept on disk: what training and evaluation both cache.

A point bank (every frame's scene points) and a frozen encoder's tokens are pure functions of
the shards and the model config; recomputing them costs minutes, so they are saved under a
key of both, and a killed or concurrent run can never leave or read a half-written file.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from lapp_data.files import folder_lock, tmp_path

__all__ = ["cached_tensors"]


def cached_tensors(path: Path, compute):
    """``path``'s tensors if it exists, else ``compute()``'s, saved there first.

    Streamed to a temporary name (the values can be large), then renamed into place, so a
    killed run never leaves a truncated cache that a later run would trust. Processes that miss
    the same file at once (the ranks of a DDP run, two runs on one machine) take turns under a
    lock on its folder (``lapp_data.files.folder_lock``): the first computes and writes it, the
    others wait and then read it. A file lock rather than a barrier: it needs no process group,
    and a long first computation (a paper-scale point bank) cannot run into a collective's timeout.
    """
    path = Path(path)
    if path.exists():
        return torch.load(path, weights_only=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with folder_lock(path.parent):
        if path.exists():  # another process wrote it while this one waited
            return torch.load(path, weights_only=True)
        value = compute()
        tmp = tmp_path(path)
        try:
            torch.save(value, tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    return value
