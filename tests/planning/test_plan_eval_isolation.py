"""plan_eval (issue 25): a problem whose scene's image cannot be read, one whose planning raises, and
one drawn on a scene whose spec will not load (a bad scene_json, or a missing NAME.truth.json with
--truth) are those problems' failed rows and one log line each; the other problems are still planned."""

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


# -- a scene whose spec will not load ------------------------------------------------------------

TIMES = ("plan_time", "condition_time", "judge_time")
"""Row columns that are wall-clock seconds: equal runs differ there and nowhere else."""


class _ObjectzJson:
    """A scene spec whose ``scene_json`` misspells ``objects`` (``write_dataset`` reads only these)."""

    def __init__(self, spec):
        self._spec = spec

    def __getattr__(self, name):
        return getattr(self._spec, name)

    def to_json(self) -> str:
        text = self._spec.to_json()
        assert '"objects"' in text
        return text.replace('"objects"', '"objectz"')


def _sampled() -> list:
    """Three held-out-class scenes (those the other tests here use)."""
    from planning.scenes import ProblemScenes

    return [ProblemScenes().get(seed)[1] for seed in (11, 12, 13)]


def _comparable(rows: list[dict]) -> dict[str, dict]:
    return {r["problem_id"]: {k: v for k, v in r.items() if k not in TIMES} for r in rows}


def _check_isolated(bad_rows: list[dict], good_rows: list[dict], scene: str, why: str, caplog) -> None:
    """The problems a run with every scene good puts on ``scene`` are its generation_error rows naming it
    and why; every other problem's row is the good run's (same scene, plan and verdict)."""
    good, bad = _comparable(good_rows), _comparable(bad_rows)
    assert good.keys() == bad.keys()
    on_scene = {pid for pid, r in good.items() if r["scene_id"] == scene}
    assert on_scene and len(on_scene) < len(good), "the seed's problems use the bad scene and others"
    for pid, row in bad.items():
        if pid in on_scene:
            assert row["status"] == "generation_error" and not row["success"] and row["scene_id"] == scene, row
            assert row["reason"].startswith(f"SceneUnusableError: scene {scene} could not be loaded: "), row
            assert why in row["reason"], row["reason"]
        else:
            assert row == good[pid], pid
    assert any(r["success"] for pid, r in bad.items() if pid not in on_scene), "the good problems are planned"
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    about = [line for line in warnings if f"scene {scene} " in line]
    assert len(about) == 1 and about[0].startswith(f"scene {scene} cannot be used, its problems will fail: {why}") \
        and "\n" not in about[0], warnings


@pytest.mark.slow
def test_a_scene_whose_spec_will_not_load_fails_its_problems_alone(tmp_path, caplog, capsys):
    """plan_eval on shards where scene b's scene_json is bad: b's problems are generation_error rows
    (counted as failed problems), the others are planned exactly as when b is good; all bad is one line."""
    from planning.plan_eval import main
    from tests.support.shards import write_dataset

    a, b, c = _sampled()
    write_dataset(tmp_path / "good", [("a", "test", a), ("b", "test", b), ("c", "test", c)])
    write_dataset(tmp_path / "shards", [("a", "test", a), ("b", "test", _ObjectzJson(b)), ("c", "test", c)])
    args = ["--tasks", "reach_1lang", "--planners", "trajopt", "--problems", "6", "--workers", "1", "--no-rerun"]
    assert main([*args, "--scenes", str(tmp_path / "good"), "--out", str(tmp_path / "out_good")]) == 0
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert main([*args, "--scenes", str(tmp_path / "shards"), "--out", str(tmp_path / "out")]) == 0

    rows = json.loads((tmp_path / "out" / COMBO / "results.json").read_text())
    good_rows = json.loads((tmp_path / "out_good" / COMBO / "results.json").read_text())
    _check_isolated(rows, good_rows, "b", "shards: scene b: unknown field(s) objectz", caplog)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())["reach_1lang"]["trajopt-ground_truth"]
    assert metrics["problems"] == 6 and metrics["successes"] == sum(r["success"] for r in rows)

    write_dataset(tmp_path / "all_bad", [("a", "test", _ObjectzJson(a)), ("b", "test", _ObjectzJson(b))])
    capsys.readouterr()
    assert main([*args, "--scenes", str(tmp_path / "all_bad"), "--out", str(tmp_path / "out_none")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --scenes {tmp_path / 'all_bad'}: no usable test scene, nothing to plan: "
                          "all_bad: scene a: unknown field(s) objectz") and err.count("\n") == 0, err
    assert "(and 1 more)" in err and not (tmp_path / "out_none").exists()


@pytest.mark.slow
def test_a_recording_without_its_true_scene_fails_its_problems_alone(tmp_path, caplog):
    """planning.run --truth DIR missing one recording's NAME.truth.json: that recording's problems are
    generation_error rows naming it, the others are planned exactly as with every true scene there."""
    from planning.run import main
    from tests.support.shards import write_dataset

    specs = dict(zip(["real_a", "real_b", "real_c"], _sampled(), strict=True))
    write_dataset(tmp_path / "shards", [(sid, "real_test", spec) for sid, spec in specs.items()])
    for folder, names in (("truth", ("a", "b", "c")), ("partial", ("a", "c"))):
        (tmp_path / folder).mkdir()
        for name in names:
            (tmp_path / folder / f"{name}.truth.json").write_text(specs[f"real_{name}"].to_json())
    args = ["--task", "reach_1lang", "--problems", "4", "--workers", "1", "--no-rerun", "--scenes",
            str(tmp_path / "shards")]
    assert main([*args, "--truth", str(tmp_path / "truth"), "--out", str(tmp_path / "out_good")]) == 0
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert main([*args, "--truth", str(tmp_path / "partial"), "--out", str(tmp_path / "out")]) == 0

    rows = json.loads((tmp_path / "out" / "results.json").read_text())
    good_rows = json.loads((tmp_path / "out_good" / "results.json").read_text())
    _check_isolated(rows, good_rows, "real_b", f"--truth {tmp_path / 'partial'}: no b.truth.json for recording "
                    "real_b", caplog)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["problems"] == 4 and summary["successes"] == sum(r["success"] for r in rows)
    assert {e["index"] for e in summary["generation_errors"]} == {
        int(r["problem_id"].rsplit("-", 1)[1]) for r in rows if r["scene_id"] == "real_b"}
