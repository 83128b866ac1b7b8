"""build_shards (issue 25): bad, foreign and failing episodes among good ones are one line each, and
the good ones are built."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pyarrow.parquet as pq
from mcap.writer import Writer

from pipelines import build_shards
from tests.support.shards import write_test_episodes


def _foreign_mcap(path: Path) -> None:
    """A valid MCAP file that is not an episode (no scene metadata): someone else's recording."""
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.finish()


BAD = {
    "b_truncated.mcap": lambda path, good: path.write_bytes(good.read_bytes()[:300]),
    "c_text.mcap": lambda path, good: path.write_text("not an episode\n"),
    "d_folder.mcap": lambda path, good: path.mkdir(),
    "e_foreign.mcap": lambda path, good: _foreign_mcap(path),
    "f_raises.mcap": lambda path, good: path.write_bytes(good.read_bytes()),
}
"""Episode files beside the good ones, and how each is made; ``f_raises`` is a good episode whose rows
raise an error nobody foresaw (the test makes ``episode_rows`` raise for it)."""


def _rows_failing_for(scene_id: str):
    real = build_shards.episode_rows

    def episode_rows(episode, this_scene_id, *args):
        if this_scene_id == scene_id:
            raise KeyError("a column nobody expected")
        return real(episode, this_scene_id, *args)
    return episode_rows


def test_bad_episodes_among_good_ones_are_one_line_each_and_the_good_are_built(tmp_path, caplog, monkeypatch):
    folder = tmp_path / "mixed"
    goods = write_test_episodes(folder, 3)
    for name, make in BAD.items():
        make(folder / name, goods[0])
    monkeypatch.setattr(build_shards, "episode_rows", _rows_failing_for("f_raises"))
    out = tmp_path / "shards"
    with caplog.at_level(logging.INFO):
        assert build_shards.main(["--episodes", str(folder), "--out", str(out), "--workers", "1"]) == 1

    card = json.loads((out / "manifest.json").read_text())
    scene_ids = sorted({s for path in sorted(out.glob("scenes-*.parquet"))
                        for s in pq.read_table(path, columns=["scene_id"]).column("scene_id").to_pylist()})
    assert scene_ids == sorted(path.stem for path in goods)
    assert [s["episode"] for s in card["skipped_episodes"]] == [f"mixed/{name}" for name in BAD]
    raised = card["skipped_episodes"][-1]["reason"]
    assert raised == "unexpected KeyError: 'a column nobody expected' (a bug? please report)"

    skips = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR and
             r.getMessage().startswith("skipped mixed/")]
    assert len(skips) == len(BAD) and not any("\n" in line for line in skips), skips
    for name in BAD:
        (line,) = [line for line in skips if line.startswith(f"skipped mixed/{name}: ")]
        assert not line.startswith(f"skipped mixed/{name}: mixed/{name}"), line  # named once
    summary = caplog.text.split(f"{len(BAD)} episode(s) skipped:")[-1]
    assert all(f"  mixed/{name}" in summary for name in BAD), summary
