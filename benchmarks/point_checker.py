"""What one depth image is worth: the point-cloud checker alone on a dataset's test splits.

``lapp_model.evaluation.cli`` puts the point-cloud checker (``lapp_model.checker.point_checker``: the arm's
primitives against each frame's depth points, the simulator's mask deciding which points the
prompt allows) in its tables beside the models. This scores the checker alone, with its
depth extrusion as options, through ``lapp_model.evaluation.cli``'s own code, so the numbers are
the ones its tables show and a setting can be compared without evaluating any model.

    python benchmarks/point_checker.py [--shards datasets/shards] [--extrusion 0.05] [--extrusion-steps 5]

Prints the checker's Table 1 rows (accuracy and balanced accuracy per ``n_conditioned``, test
split, default prompts) beside "always free", its Table 2 and 3 cells and the seconds it took,
then ``ratio: X`` = its mean Table 1 accuracy over n = 0..4 / that of "always free".
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.checker.point_checker import PointChecker, PointCheckerConfig
from lapp_model.evaluation.scores import evaluate_point_checker, missing_geometry, scores, shard_frames
from lapp_model.evaluation.tables import POINT_CHECKER_ROW, per_n_table, simple_table
from lapp_model.inputs.shard_index import load_shard_index


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--extrusion", type=float, default=PointCheckerConfig.extrusion)
    parser.add_argument("--extrusion-steps", type=int, default=PointCheckerConfig.extrusion_steps)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    index = load_shard_index(args.shards, splits=SIM_TEST_SPLITS)
    why = missing_geometry(index, masks=True)
    if why:
        raise SystemExit(f"point_checker: in {args.shards} {why}")
    checker = PointChecker(replace(PointCheckerConfig(), extrusion=args.extrusion,
                                   extrusion_steps=args.extrusion_steps))
    result = evaluate_point_checker(index, shard_frames(index), checker)
    rows = index.select(SIM_TEST_SPLITS)
    free = scores(index, rows, np.zeros(len(rows), np.float32))
    metrics = ("accuracy", "balanced_accuracy")
    print(per_n_table({POINT_CHECKER_ROW: (result["by_n_conditioned"], metrics),
                       "always free": (free["by_n_conditioned"], metrics)}, {}))
    print()
    print(simple_table(["default", "synonym", "description", "colour"], {POINT_CHECKER_ROW: result["by_prompt_kind"]}))
    print()
    print(simple_table(["test", "test_unseen_instance", "test_unseen_class"], {POINT_CHECKER_ROW: result["by_split"]}))
    mean = {name: np.mean([m["accuracy"] for m in r["by_n_conditioned"].values()])
            for name, r in (("checker", result), ("free", free))}
    print(f"{len(rows)} samples, {len(index.image_scene)} images; {time.perf_counter() - start:.0f} s")
    print(f"ratio: {mean['checker'] / mean['free']:.3f}")


if __name__ == "__main__":
    main()
