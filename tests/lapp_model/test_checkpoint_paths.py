"""A checkpoint made in one clone of the repository is byte-for-byte the one made in another.

Lightning's ``ModelCheckpoint`` stores absolute paths (its folder, the best checkpoint); DVC hashes
``outputs/train/*/checkpoints``, so a clone in another folder wrote another ``dvc.lock`` (issue 25).
Paths under the working directory are stored relative to it and resolved again on load.
"""

from __future__ import annotations

import warnings

import torch

from lapp_model.training.checkpoint_paths import make_paths_relative, resolve_relative_paths
from tests.support.trained_models import fit_rgb


def _callback_state(checkpoint: dict) -> dict:
    (state,) = [s for s in checkpoint["callbacks"].values() if "best_model_path" in s]
    return state


def test_a_checkpoint_names_no_folder_outside_the_repository_and_resumes(colour_shards, tmp_path, monkeypatch):
    from lightning.pytorch.callbacks import ModelCheckpoint

    monkeypatch.chdir(tmp_path)  # the working directory stands for the repository root
    (tmp_path / "run").mkdir()
    last = fit_rgb(colour_shards, tmp_path / "run")
    assert str(tmp_path).encode() not in last.read_bytes()
    checkpoint = torch.load(last, map_location="cpu", weights_only=False)
    state = _callback_state(checkpoint)
    assert state["dirpath"] == "run/ck" and state["last_model_path"] in ("", "run/ck/last.ckpt")
    assert all(not k.startswith("/") for k in state["best_k_models"])

    # on load (fit --ckpt_path) the paths are absolute again before ModelCheckpoint compares its folder;
    # it restores its best score only when they match
    resolve_relative_paths(checkpoint)
    callback = ModelCheckpoint(dirpath=tmp_path / "run" / "ck")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "The dirpath has changed ..." would be raised
        callback.load_state_dict(_callback_state(checkpoint))
    assert callback.best_model_path.startswith(str(tmp_path))


def test_relative_paths_resolve_against_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inside, outside = str(tmp_path / "ck" / "best.ckpt"), "/elsewhere/ck/best.ckpt"
    checkpoint = {"callbacks": {"ModelCheckpoint{}": {
        "best_model_path": inside, "dirpath": str(tmp_path / "ck"), "kth_best_model_path": outside,
        "last_model_path": "", "best_k_models": {inside: torch.tensor(0.5)}, "best_model_score": torch.tensor(0.5)}},
        "other": {"best_model_path": inside}}
    make_paths_relative(checkpoint)
    state = _callback_state(checkpoint)
    assert (state["best_model_path"], state["dirpath"], state["kth_best_model_path"], state["last_model_path"]) == \
        ("ck/best.ckpt", "ck", outside, "")
    assert list(state["best_k_models"]) == ["ck/best.ckpt"]
    resolve_relative_paths(checkpoint)
    assert (state := _callback_state(checkpoint))["best_model_path"] == inside and state["dirpath"] == str(tmp_path / "ck")
    assert list(state["best_k_models"]) == [inside]
