"""The ``data:`` counts of a training config are bounded (issue 25, "sizes without bounds").

``batch_size``, ``contexts_per_batch``, ``contexts_per_image``, ``states_per_context``,
``max_val_samples`` and ``num_workers`` size batches, index draws and loader processes; each is
checked against ``lapp_data.bounds`` when the DataModule is made, before any shard is read, and a
value over its bound is one ``DataConfigError`` line naming the field. The shipped configs pass.
"""

from __future__ import annotations

import pytest
import yaml

from lapp_data.bounds import MAX_BATCH_SIZE, MAX_EVAL_SAMPLES, MAX_STATES_PER_SCENE, MAX_WORKERS
from lapp_data.cli import UserInputError
from lapp_model.training.datamodule import DataConfigError, LacoDataModule
from tests.support.paths import ROOT

COUNT_FIELDS = [
    ("batch_size", MAX_BATCH_SIZE),
    ("contexts_per_batch", MAX_BATCH_SIZE),
    ("contexts_per_image", MAX_BATCH_SIZE),
    ("states_per_context", MAX_STATES_PER_SCENE),
    ("max_val_samples", MAX_EVAL_SAMPLES),
    ("num_workers", MAX_WORKERS),
]


@pytest.mark.parametrize(("name", "bound"), COUNT_FIELDS, ids=[name for name, _ in COUNT_FIELDS])
def test_a_count_over_its_bound_is_one_line_naming_the_field(name, bound, tmp_path):
    missing = str(tmp_path / "no_shards")  # nothing is read when the module is made
    LacoDataModule(missing, **{name: bound.limit})
    with pytest.raises(DataConfigError) as raised:
        LacoDataModule(missing, **{name: bound.limit + 1})
    assert str(raised.value) == f"data.{name}: {bound.describe(bound.limit + 1)}"
    assert isinstance(raised.value, UserInputError)


@pytest.mark.parametrize("config", sorted(path.name for path in (ROOT / "configs").glob("laco_*.yaml")))
def test_the_shipped_configs_data_settings_are_within_the_bounds(config):
    data = (yaml.safe_load((ROOT / "configs" / config).read_text()) or {}).get("data") or {}
    LacoDataModule(**data)
    LacoDataModule()  # the defaults
