"""DVC itself leaves the per-run records out of its hashes, and only them.

A run record (``NAME.run.json``: timings, what one run did), a Rerun recording (``*.rrd``) and a
writer lock differ between two runs of the same commit and seed; were DVC to hash them, ``make
run`` on a fresh clone would rewrite the committed ``dvc.lock`` (issue 25). The names come from
``lapp_data.files``, where the stages get them, and DVC's ``check-ignore`` answers for each.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from lapp_data.files import RUN_RECORD_SUFFIX, WRITER_LOCK_SUFFIX, run_record_path

REPO = Path(__file__).resolve().parents[2]
DVC = Path(sys.executable).with_name("dvc")

NOT_DATA = [
    str(run_record_path(Path("datasets/sim_train/sim_render.json"))),
    f"datasets/proxy_real/make_proxy_real{RUN_RECORD_SUFFIX}",
    f"datasets/sim_train/.sim_render-0123456789abcdef{WRITER_LOCK_SUFFIX}",
    f"outputs/plan_eval/reach_1lang-trajopt-laco/timings{RUN_RECORD_SUFFIX}",
    f"outputs/plan_eval/metrics{RUN_RECORD_SUFFIX}",
    "outputs/plan_eval/reach_1lang-trajopt-laco/reach_1lang-s0-0000.rrd",
]
DATA = [
    "datasets/sim_train/sim_render.json",
    "datasets/sim_train/sim-train-s0-000000.mcap",
    "datasets/proxy_real/make_proxy_real.json",
    "datasets/shards/manifest.json",
    "outputs/plan_eval/metrics.json",
    "outputs/plan_eval/reach_1lang-trajopt-laco/journal.jsonl",
    "outputs/plan_eval/reach_1lang-trajopt-laco/results.json",
    "outputs/train/laco_rgbd_quick/checkpoints/best.ckpt",
]


def check_ignore(paths: list[str]) -> set[str]:
    proc = subprocess.run([str(DVC), "check-ignore", *paths], cwd=REPO, capture_output=True, text=True,
                          env={"PATH": str(DVC.parent), "HOME": str(Path.home()), "DVC_NO_ANALYTICS": "1"},
                          check=False)
    assert proc.returncode in (0, 1), proc.stderr  # 1: none of them is ignored
    return set(proc.stdout.split())


def test_dvc_ignores_the_per_run_records():
    assert check_ignore(NOT_DATA) == set(NOT_DATA)


def test_dvc_hashes_the_data():
    assert check_ignore(DATA) == set()
