"""ShardConfig refuses what would fail later, or silently never write a shard (issue 25)."""

import pytest

from lapp_data.shards import ShardConfig
from lapp_data.specs import SpecError, from_dict


@pytest.mark.parametrize("fields, why", [
    ({"scenes_per_shard": 0}, "scenes_per_shard must be >= 1, got 0"),
    ({"seed": -1}, "seed must be >= 0, got -1"),
    ({"compression": "lzma9"}, "compression 'lzma9' is not a Parquet codec"),
])
def test_a_bad_shard_config_is_a_spec_error_naming_the_file(fields, why):
    with pytest.raises(SpecError, match=rf"shards\.yaml: {why}"):
        from_dict(ShardConfig, fields, "shards.yaml")


@pytest.mark.parametrize("codec", ["zstd", "snappy", "gzip", "none"])
def test_the_usual_codecs_are_accepted(codec):
    assert from_dict(ShardConfig, {"compression": codec}, "shards.yaml").compression == codec


def test_scenes_per_shard_over_its_bound_is_one_line_naming_the_bound():
    from lapp_data.bounds import MAX_SCENES  # the bound's constant, named in the message

    with pytest.raises(SpecError, match=r"shards\.yaml: scenes_per_shard: 1000001 scenes is over the bound of "
                                        r"1000000 \(lapp_data\.bounds\.MAX_SCENES\)"):
        from_dict(ShardConfig, {"scenes_per_shard": MAX_SCENES.limit + 1}, "shards.yaml")
