"""The tiny datasets and the tiny trained model the lapp_model tests share, each built once per run.

Session-scoped: every module that asks for one gets the same folder, so a test must not change it
(a test that damages a dataset or a checkpoint copies it into its own ``tmp_path`` first)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.shards import build_colour_shards
from tests.support.trained_models import build_rgbd_shards, fit_rgb


@pytest.fixture(scope="session")
def colour_shards(tmp_path_factory) -> Path:
    """10 train-render and 2 held-out-class colour-only scenes (no depth, no masks), built by build_shards."""
    return build_colour_shards(tmp_path_factory.mktemp("colour_shards"))


@pytest.fixture(scope="session")
def rgb_checkpoint(colour_shards, tmp_path_factory) -> Path:
    """The last checkpoint of four steps of the tiny RGB profile on ``colour_shards``."""
    return fit_rgb(colour_shards, tmp_path_factory.mktemp("rgb_run"))


@pytest.fixture(scope="session")
def rgbd_shards(tmp_path_factory) -> Path:
    """8 rendered train scenes with D435-like depth and masks, built by build_shards."""
    return build_rgbd_shards(tmp_path_factory.mktemp("rgbd_shards"))
