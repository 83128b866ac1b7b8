"""What one depth image is worth: the point-cloud checker on a dataset's test splits.

``lapp_model.evaluate`` adds the point-cloud checker (``lapp_model.point_checker``: the arm's
primitives against each frame's depth points, the simulator's mask deciding which points the
prompt allows) to its tables when the shards carry depth and masks (shard schema 2). Shards
built before that carry neither, but the episodes they were built from do (episode schema 2).
This takes the samples (states, allowed sets, labels) from the shards and each image's depth,
mask, camera pose and capture joints from its episode, and scores the checker with
``lapp_model.evaluate``'s own code, so the numbers are the ones its tables would show.

    python benchmarks/point_checker.py --shards datasets/shards \\
        --episodes datasets/sim_train datasets/sim_unseen_instance datasets/sim_unseen_class \\
        [--extrusion 0.05] [--extrusion-steps 5]

Prints Table 1's rows for the checker (accuracy and balanced accuracy per ``n_conditioned``,
test split, default prompts), its Table 2 and 3 accuracies and the seconds it took, then
``ratio: X`` = its mean Table 1 accuracy over n = 0..4 / that of answering "free" every time.
"""

from __future__ import annotations

import argparse
import io
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lapp_data.episode import read_episode
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.evaluate import evaluate_point_checker, per_n_table, scores, simple_table
from lapp_model.point_checker import PointChecker, PointCheckerConfig
from lapp_model.scene_points import RgbdFrame
from lapp_model.shard_index import load_shard_index


def episode_frames(index, folders: list[Path]):
    """A ``FrameSource`` reading image ``i``'s frame and mask from its scene's episode."""
    from PIL import Image

    paths = {p.stem: p for folder in folders for p in Path(folder).glob("*.mcap")}

    def frame(i: int):
        scene = index.image_scene[i]
        if scene not in paths:
            raise SystemExit(f"point_checker: no episode {scene}.mcap under {', '.join(map(str, folders))}")
        episode = read_episode(paths[scene])
        if len(episode.images) != 1 or episode.images[0].depth_mm is None or episode.images[0].segmentation is None:
            raise SystemExit(f"point_checker: {paths[scene]}: need exactly one frame with depth and mask")
        states = index.joints[np.unique(index.sample_state[index.scene == scene])]
        recorded = {row.tobytes() for row in episode.joints.astype(states.dtype)}
        if not all(row.tobytes() in recorded for row in states):
            raise SystemExit(f"point_checker: {paths[scene]} is not the episode the shards' scene {scene} was "
                             "built from (its joint states differ)")
        image = episode.images[0]
        colour = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))
        return (RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera,
                          capture_joints=image.capture_joints), image.segmentation)

    return frame


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--episodes", nargs="+", type=Path, required=True)
    parser.add_argument("--extrusion", type=float, default=PointCheckerConfig.extrusion)
    parser.add_argument("--extrusion-steps", type=int, default=PointCheckerConfig.extrusion_steps)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    index = load_shard_index(args.shards, splits=SIM_TEST_SPLITS)
    checker = PointChecker(replace(PointCheckerConfig(), extrusion=args.extrusion,
                                   extrusion_steps=args.extrusion_steps))
    result = evaluate_point_checker(index, episode_frames(index, args.episodes), checker)
    rows = index.select(SIM_TEST_SPLITS)
    free = scores(index, rows, np.zeros(len(rows), np.float32))
    print(per_n_table({"point-cloud checker": (result["by_n_conditioned"], ("accuracy", "balanced_accuracy")),
                       "always free": (free["by_n_conditioned"], ("accuracy", "balanced_accuracy"))}, {}))
    print()
    print(simple_table(["default", "synonym", "description", "colour"], {"point-cloud checker": result["by_prompt_kind"]}))
    print()
    print(simple_table(["test", "test_unseen_instance", "test_unseen_class"], {"point-cloud checker": result["by_split"]}))
    mean = {name: np.mean([m["accuracy"] for m in r["by_n_conditioned"].values()])
            for name, r in (("checker", result), ("free", free))}
    print(f"{len(rows)} samples, {len(index.image_scene)} images; {time.perf_counter() - start:.0f} s")
    print(f"ratio: {mean['checker'] / mean['free']:.3f}")


if __name__ == "__main__":
    main()
