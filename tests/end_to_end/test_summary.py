"""``python -m pipelines.summary``: the lines ``make run`` ends on.

The fake outputs below are laid out as ``dvc repro`` leaves them and written in the formats of
the code that writes them: ``lapp_model.evaluation``'s ``main`` (``metrics.json`` by
``json.dumps`` with NaN allowed, ``summary.json``, ``accuracy_by_n.csv``, ``tables.md``) and
``planning.plan_eval``'s ``main`` (strict JSON metrics per task and ``planner-collision``
combination, ``success_table.md``, one folder per combination with its ``.rrd`` files).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

from pipelines import summary
from tests.support.paths import ROOT

N = ("0", "1", "2", "3", "4")
LACO_ACC = (0.945, 0.945, 0.952, 0.958, 0.971)
LACO_BAL = (0.943, 0.934, 0.924, 0.911, 0.921)
BASELINE_BAL = (0.889, 0.829, 0.790, 0.762, 0.776)


def _m(acc: float, bal: float, n: int = 400) -> dict:
    """One group's metrics as ``lapp_model``'s ``metrics_from_counts`` returns them."""
    return {"n": n, "accuracy": acc, "balanced_accuracy": bal, "f1": 0.8, "positive_rate": 0.2}


def _scores(acc, bal) -> dict:
    """One model's entry of ``metrics.json``'s ``models`` (``scores``)."""
    by_n = {n: _m(a, b) for n, a, b in zip(N, acc, bal)}
    return {"overall": _m(sum(acc) / 5, sum(bal) / 5, 2000), "by_n_conditioned": by_n,
            "by_prompt_kind": {"default": _m(0.951, 0.93), "synonym": _m(0.943, 0.92)},
            "by_colour_kind": {"colour_true": _m(0.94, 0.92)},
            "by_split": {"test": _m(0.95, 0.93), "test_unseen_class": _m(0.79, 0.6)}}


def _combo(successes: int, problems: int = 30, through=float("nan")) -> dict:
    """One combination of ``plan_eval``'s metrics (the keys ``planning.plan_eval.main`` keeps)."""
    return {"problems": problems, "successes": successes, "success_rate": successes / problems, "plans": problems,
            "violations": 1, "violation_rate": 1 / problems, "accepted_violation_rate": 0.0,
            "accepted_through_target_rate": through, "planner_solved_rate": 0.9, "median_plan_time": 0.2,
            "mean_plan_time": 0.25, "p90_plan_time": 0.4, "max_plan_time": 0.9}


def _strict(data) -> str:
    """``planning.results.write_json_strict``: NaN becomes null."""
    def clean(o):
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        return o
    return json.dumps(clean(data), indent=2, allow_nan=False) + "\n"


def make_outputs(root: Path) -> Path:
    out = root / "outputs"
    ev = out / "eval"
    ev.mkdir(parents=True)
    models = {"LACO": _scores(LACO_ACC, LACO_BAL),
              "no-language baseline": _scores((0.9,) * 5, BASELINE_BAL),
              "blind network (no image)": _scores((0.8,) * 5, (0.821, 0.745, 0.582, 0.529, 0.522))}
    models["no-language baseline"]["by_n_conditioned"]["0"]["balanced_accuracy"] = float("nan")  # an empty class
    sim2real = {"general sim model": {"twin_test": {"overall": _m(0.708, 0.7)}, "real_test": {"overall": _m(0.726, 0.7)}},
                "twin model": {"twin_test": {"overall": _m(0.957, 0.9)}, "real_test": {"overall": _m(0.870, 0.8)}},
                "twin + fine-tuned": {"twin_test": {"overall": _m(0.953, 0.9)}, "real_test": {"overall": _m(0.932, 0.9)}}}
    metrics = {"ground_truth": {"overall": _m(1.0, 1.0), "by_n_conditioned": {n: _m(1.0, 1.0) for n in N}},
               "models": models, "clip_rows": {"CLIP ViT-B/16 image + CLIP text, frozen (paper)": "not run here"},
               "paper": {"table1": {"LACO": {"0": 82.9}}}, "same_model_as": {},
               "point_checker": _scores((0.97,) * 5, (0.964, 0.963, 0.962, 0.960, 0.962)),
               "sim2real": {"shards": "datasets/shards_s2r", "models": sim2real,
                            "gap": {"twin_gap": 8.7, "recovered": 0.72, "twin_test_cost": 0.4}}}
    (ev / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")  # NaN as evaluation writes it
    (ev / "summary.json").write_text(json.dumps({"test_accuracy": 0.95, "test_balanced_accuracy": 0.93,
                                                 "test_f1": 0.8, "accuracy_by_n_conditioned": dict(zip(N, LACO_ACC))}))
    (ev / "accuracy_by_n.csv").write_text(
        "n,laco_accuracy,laco_balanced_accuracy\n" + "".join(f"{n},{a:.4f},{b:.4f}\n"
                                                              for n, a, b in zip(N, LACO_ACC, LACO_BAL)))
    (ev / "tables.md").write_text("# LACO evaluation\n")

    plan = {"reach_nolang": {"trajopt-ground_truth": _combo(30), "rrtconnect-ground_truth": _combo(29),
                             "trajopt-laco": _combo(30)},
            "push_1lang": {"trajopt-ground_truth": _combo(30), "trajopt-laco": _combo(16)},
            "reach_1lang_wrong": {"trajopt-laco": _combo(26, through=2 / 30)},
            "wall_time_s": 100.0, "problems_per_task": 30, "seed": 0}
    (out / "plan_eval.json").write_text(_strict(plan))
    (out / "plan_eval").mkdir()
    (out / "plan_eval" / "success_table.md").write_text("| task | planner |\n|---|---|\n")
    combo = out / "plan_eval" / "reach_nolang-trajopt-laco"
    combo.mkdir()
    (combo / "reach_nolang-s0-0000.rrd").write_bytes(b"RRF2")
    (combo / "reach_nolang-s0-0001.rrd").write_bytes(b"RRF2")
    proxy = {"reach_nolang": {"trajopt-laco": _combo(28)}, "reach_1lang": {"trajopt-laco": _combo(30)},
             "wall_time_s": 50.0, "problems_per_task": 30, "seed": 0}
    (out / "plan_eval_proxy.json").write_text(_strict(proxy))
    (out / "plan_eval_proxy").mkdir()
    (out / "plan_eval_proxy" / "success_table.md").write_text("| task |\n")

    (out / "notebooks").mkdir()
    for name in ("01_dataset", "02_training", "03_planning"):
        (out / "notebooks" / f"{name}.html").write_text("<html></html>")
    (out / "preview").mkdir()
    (out / "preview" / "preview.png").write_bytes(b"\x89PNG")
    (out / "validation.json").write_text(json.dumps({"valid": True, "violations": 0, "errors": []}))
    return root


def run(root: Path, capsys) -> str:
    assert summary.main(["--root", str(root)]) == 0
    return capsys.readouterr().out


def _row(text: str, label: str) -> list[str]:
    line = next(line for line in text.splitlines() if line.strip().startswith(label))
    return line[line.index(label) + len(label):].split()


def test_the_summary_of_a_whole_run_gives_table_1_planning_and_the_files(tmp_path, capsys):
    text = run(make_outputs(tmp_path), capsys)
    assert _row(text, "LACO accuracy") == ["94.5", "94.5", "95.2", "95.8", "97.1"]
    assert _row(text, "LACO balanced accuracy") == ["94.3", "93.4", "92.4", "91.1", "92.1"]
    assert _row(text, "no-language baseline, bal. acc.") == ["–", "82.9", "79.0", "76.2", "77.6"]
    assert _row(text, "point-cloud checker (oracle masks), bal. acc.")[0] == "96.4"
    assert "twin model 95.7 / 87.0" in text and "twin + fine-tuned 95.3 / 93.2" in text
    assert re.search(r"reach_nolang\s+trajopt-ground_truth 30/30, rrtconnect-ground_truth 29/30, trajopt-laco 30/30",
                     text)
    assert "push_1lang" in text and "trajopt-laco 16/30" in text
    assert "trajopt-laco 26/30 (6.7 % through the target)" in text
    sim, proxy = text.index("the dataset's test scenes"), text.index("the held-out proxy-real recordings")
    assert sim < proxy and "trajopt-laco 28/30" in text[proxy:]
    for path in ("outputs/eval/tables.md", "outputs/plan_eval/success_table.md",
                 "outputs/plan_eval_proxy/success_table.md", "outputs/notebooks/03_planning.html",
                 "outputs/preview/preview.png", "outputs/validation.json"):
        assert path in text, path
    assert "2 Rerun recordings" in text and "rerun outputs/plan_eval/reach_nolang-trajopt-laco/reach_nolang-s0-0000.rrd" in text
    assert "dataset check: valid" in text
    assert "Vega" in text and "CDN" in text
    assert "Every expected output is there." in text and "Not found" not in text


def test_an_empty_checkout_says_what_is_missing_and_exits_0(tmp_path, capsys):
    text = run(tmp_path, capsys)
    assert "Not found" in text
    for missing in ("outputs/eval/metrics.json (stage evaluate)", "outputs/plan_eval.json (stage plan_eval)",
                    "outputs/eval/tables.md (stage evaluate)", "outputs/notebooks/*.html (stage notebooks)", "(stage preview)"):
        assert missing in text, missing


def test_a_broken_metrics_file_falls_back_to_the_csv(tmp_path, capsys):
    root = make_outputs(tmp_path)
    (root / "outputs" / "eval" / "metrics.json").write_text("{not json")
    (root / "outputs" / "plan_eval.json").write_text("[1, 2]")  # not a plan_eval metrics object
    text = run(root, capsys)
    assert "could not read outputs/eval/metrics.json" in text
    assert _row(text, "LACO balanced accuracy") == ["94.3", "93.4", "92.4", "91.1", "92.1"]
    assert "could not read outputs/plan_eval.json" in text
    assert "trajopt-laco 28/30" in text  # the other planning file is still read


def test_only_the_summary_json_left_gives_the_accuracy_row(tmp_path, capsys):
    root = make_outputs(tmp_path)
    (root / "outputs" / "eval" / "metrics.json").unlink()
    (root / "outputs" / "eval" / "accuracy_by_n.csv").unlink()
    text = run(root, capsys)
    assert _row(text, "LACO accuracy") == ["94.5", "94.5", "95.2", "95.8", "97.1"]
    assert "outputs/eval/metrics.json (stage evaluate)" in text


def test_the_module_runs_from_the_command_line(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pipelines.summary", "--root", str(tmp_path / "absent")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "Not found" in done.stdout


def test_make_run_prints_the_summary_after_dvc_repro():
    recipe = (ROOT / "Makefile").read_text().split("\nrun:", 1)[1].split("\n\n", 1)[0]
    assert recipe.index("dvc repro") < recipe.index("-m pipelines.summary")
