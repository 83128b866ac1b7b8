"""Table 5's tiny dataset, made as ``make run`` makes ``datasets/shards_s2r``: the rig's twin scenes
(``sim_render --split twin``) and proxy-real recordings through the real-data path
(``make_proxy_real`` -> ``ingest_real``), built into one dataset (``build_shards``)."""

from __future__ import annotations

from pathlib import Path

from tests.support.paths import DEFAULT_RIG


def twin_test_start(seed: int) -> int:
    """A scene index whose twin render the hash puts in twin_test (a two-scene dataset must have one)."""
    from lapp_data.shards import SplitConfig, assign_split

    return next(i for i in range(1000)
                if assign_split(f"sim-twin-s{seed}-{i:06d}", "twin", "twin", SplitConfig()) == "twin_test")


def build_sim2real_shards(root: Path, rig: Path = DEFAULT_RIG) -> Path:
    """``root/shards_s2r`` from one twin-test scene (``root/sim_twin``) and two proxy-real recordings, one
    of them held out for test (``root/proxy_real`` ingested into ``root/real``); 12 states a scene."""
    from pipelines import build_shards, ingest_real, make_proxy_real, sim_render

    assert sim_render.main(["--split", "twin", "--rig", str(rig), "--scenes", "1", "--start", str(twin_test_start(0)),
                            "--states-per-scene", "12", "--out", str(root / "sim_twin")]) == 0
    assert make_proxy_real.main(["--rig", str(rig), "--scenes", "2", "--test-scenes", "1", "--frames-per-scene", "1",
                                 "--states-per-scene", "12", "--out", str(root / "proxy_real")]) == 0
    assert ingest_real.main(["--input", str(root / "proxy_real"), "--out", str(root / "real")]) == 0
    out = root / "shards_s2r"
    assert build_shards.main(["--episodes", str(root / "sim_twin"), str(root / "real"), "--out", str(out)]) == 0
    return out
