"""The tiny RGB LACO the planning tests condition, built once per run (random weights, not trained).

Session-scoped: the tests only condition the loaded model, never change it or its folder."""

from __future__ import annotations

import pytest

from tests.support.trained_models import random_rgb_laco


@pytest.fixture(scope="session")
def random_rgb_laco_export(tmp_path_factory):
    """(the export folder, the loaded model) of a random-weight LACO with small scratch encoders."""
    from lapp_model.export import load

    out = random_rgb_laco(tmp_path_factory.mktemp("rgb_laco_tiny"))
    return out, load(out)
