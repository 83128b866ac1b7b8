"""Fixtures for every test: an isolated cache and no analytics.

Builders the tests share are plain functions in ``tests/support/``; the fixtures that build a tiny
dataset or model once per run live in the ``conftest.py`` of the folder whose tests use them."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("RERUN_ANALYTICS", "0")


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Caches (mesh decompositions, textures) go to a per-run temp dir, never ~/.cache."""
    previous = os.environ.get("LAPP_CACHE_DIR")
    os.environ["LAPP_CACHE_DIR"] = str(tmp_path_factory.mktemp("lapp-cache"))
    yield
    if previous is None:
        os.environ.pop("LAPP_CACHE_DIR", None)
    else:
        os.environ["LAPP_CACHE_DIR"] = previous


@pytest.fixture(scope="session")
def sim2real_shards(tmp_path_factory):
    """Table 5's tiny dataset (twin test + proxy-real test scenes, ``tests.support.sim2real``), built
    once per run for the evaluation tests and the notebooks' small ``make run``; read only."""
    from tests.support.sim2real import build_sim2real_shards

    return build_sim2real_shards(tmp_path_factory.mktemp("sim2real"))
