"""The RGB-D LACO's query costs, as a planner pays them, against the RGB LACO in the same process.

Targets (issue 13): conditioned ``prob_and_grad`` >= 2,000 states/s at batch 256 on 2 cores;
conditioning <= 50 ms per (image, prompt). Conditioning is timed two ways: the whole call on a
new frame (front end: depth median, back-projection, arm removal, voxels; then the point
encoder, the prompt and grounding), and a further prompt on a frame whose points are known
(what plan_eval and evaluate pay for a scene's second prompt); each the fastest of ``--repeats``
passes over the frames.

    python -m benchmarks.rgbd_throughput --model models/laco_rgbd_quick [--rgb models/laco_rgb_quick] \\
        [--shards datasets/shards] [--frames 5] [--batch 256] [--repeats 5]

Prints one line per measurement and, last, ``ratio: X`` = the RGB-D model's ``prob_and_grad``
states/s / the RGB model's (when ``--rgb`` is given; else against the RGB-D model's ``prob``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from lapp_model import load
from lapp_model.inputs.point_bank import index_frame
from lapp_data.image_codec import decode_colour
from lapp_model.inputs.shard_index import load_shard_index

PROMPT = "you may touch the red mug"


def _best_pass(fn, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls (s), after one untimed: this machine's other load
    only ever slows a pass down, so the minimum is the figure that repeats."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _best_rate(fn, states: int, repeats: int) -> float:
    return states / _best_pass(fn, repeats)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="an exported RGB-D LACO")
    parser.add_argument("--rgb", help="an exported RGB LACO to compare with")
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    model = load(args.model)
    index = load_shard_index(args.shards, splits=["test"])
    frames = [index_frame(index, i) for i in range(min(args.frames, len(index.image_bytes)))]
    rng = np.random.default_rng(0)
    q = rng.uniform(-2.0, 2.0, (args.batch, 7))

    model.condition(frames[0], PROMPT)  # warm-up
    whole = _best_pass(lambda: [model.condition(frame, PROMPT) for frame in frames], args.repeats) / len(frames)
    points = [model.frame_points(f) for f in frames]
    cached = _best_pass(lambda: [model.condition(frame, "you may touch the bottle", points=p)
                                 for frame, p in zip(frames, points)], args.repeats) / len(frames)
    print(f"conditioning, new frame: {1000 * whole:.1f} ms per (image, prompt)")
    print(f"conditioning, frame's points known: {1000 * cached:.1f} ms per prompt")

    predictor = model.condition(frames[0], PROMPT, points=points[0])
    print(f"obstacle points kept for the states: {predictor.ctx.xyz.shape[1]}")
    with torch.no_grad():
        rate_prob = _best_rate(lambda: predictor.prob(q), args.batch, args.repeats)
    rate_grad = _best_rate(lambda: predictor.prob_and_grad(q), args.batch, args.repeats)
    print(f"RGB-D prob: {rate_prob:,.0f} states/s at batch {args.batch}")
    print(f"RGB-D prob_and_grad: {rate_grad:,.0f} states/s at batch {args.batch}")
    baseline = rate_prob
    if args.rgb:
        rgb = load(args.rgb)
        rgb_predictor = rgb.condition(decode_colour(index.image_bytes[0]), PROMPT)
        baseline = _best_rate(lambda: rgb_predictor.prob_and_grad(q), args.batch, args.repeats)
        print(f"RGB prob_and_grad: {baseline:,.0f} states/s at batch {args.batch}")
    print(f"ratio: {rate_grad / baseline:.3f}")


if __name__ == "__main__":
    main()
