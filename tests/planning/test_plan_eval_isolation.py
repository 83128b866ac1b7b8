"""plan_eval (issue 25): a problem whose scene's image cannot be read, and one whose planning raises,
are those problems' failed rows and one log line each; the other problems are still planned."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import pytest

COMBO = "reach_1lang-trajopt-ground_truth"


def _three_scenes_one_unreadable(folder: Path) -> None:
    """Test scenes a, b and c; scene b's camera image is not an image (a damaged images shard)."""
    from PIL import Image

    from planning.scenes import ProblemScenes
    from tests.support.shards import write_dataset

    sampled = [ProblemScenes().get(seed)[1] for seed in (11, 12, 13)]
    png = io.BytesIO()
    Image.new("RGB", (8, 8)).save(png, format="PNG")
    write_dataset(folder, list(zip(["a", "b", "c"], ["test"] * 3, sampled, strict=True)),
                  images={"a": png.getvalue(), "b": b"not an image", "c": png.getvalue()})


def _planning_raises_in_scene(monkeypatch, scene_id: str) -> None:
    """Make planning a problem in ``scene_id`` raise, as a planner bug would (the run is in-process)."""
    from planning import solve

    real = solve._plan_one

    def plan_one(problem, *args, **kwargs):
        if problem.scene_id == scene_id:
            raise RuntimeError("the planner blew up")
        return real(problem, *args, **kwargs)
    monkeypatch.setattr(solve, "_plan_one", plan_one)


@pytest.mark.slow
def test_bad_problems_among_good_ones_fail_alone_with_one_line_each(tmp_path, caplog, monkeypatch):
    from planning.plan_eval import main

    shards, out = tmp_path / "shards", tmp_path / "out"
    _three_scenes_one_unreadable(shards)
    _planning_raises_in_scene(monkeypatch, "c")
    with caplog.at_level(logging.WARNING):
        assert main(["--tasks", "reach_1lang", "--planners", "trajopt", "--problems", "6", "--workers", "1",
                     "--scenes", str(shards), "--out", str(out)]) == 0

    rows = json.loads((out / COMBO / "results.json").read_text())
    by_scene = {scene: [r for r in rows if r["scene_id"] == scene] for scene in "abc"}
    assert len(rows) == 6 and all(by_scene.values()), "seed 0's six problems use every scene"
    assert all(not r["success"] and r["status"] == "error" and r["reason"].startswith("ImageCodecError: ")
               and "scene b image" in r["reason"] for r in by_scene["b"])
    assert all(not r["success"] and r["reason"] == "RuntimeError: the planner blew up" for r in by_scene["c"])
    assert all(r["success"] for r in by_scene["a"])

    metrics = json.loads((out / "metrics.json").read_text())["reach_1lang"]["trajopt-ground_truth"]
    assert metrics["problems"] == 6 and metrics["successes"] == len(by_scene["a"])
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    failed = [r for r in rows if not r["success"]]
    assert len(errors) == len(failed) and not any("\n" in line for line in errors), errors
    for row in failed:
        assert [line for line in errors if line.startswith(f"{row['problem_id']} ")] == [
            f"{row['problem_id']} trajopt-ground_truth: {row['reason']}"]
