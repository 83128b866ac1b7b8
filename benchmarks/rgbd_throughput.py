"""The RGB-D LACO's query costs, as a planner pays them: the fast query against the exact head in the
same process, the FLOPs per state and the share of the cores' measured limit.

Targets: issue 13, conditioning <= 50 ms per (image, prompt); issue 29, conditioned ``prob_and_grad``
>= 30,000 states/s at batch 256 on 2 cores, within 1e-4 of the exact head
(:mod:`lapp_model.rgbd.fast_query`). Conditioning is timed two ways: the whole call on a new frame (front
end, point encoder, prompt, grounding) and a further prompt on a frame whose points are known; each the
fastest of ``--repeats`` passes over the frames.

    python -m benchmarks.rgbd_throughput --model models/laco_rgbd_quick [--rgb models/laco_rgb_quick] \\
        [--shards datasets/shards] [--frames 5] [--batch 256] [--repeats 5] [--threads 2]
    python -m benchmarks.rgbd_throughput --random   # no trained model: configs/laco_rgbd_quick.yaml's
        # network with random weights on a scene rendered now (pipelines.sim_render, seed 11)

The states are uniform in [-2, 2] rad. ``FLOP per state`` counts the exact head's dense work (every link
point x every kept point: distance, R sigmoids and weighted sums, the head MLP; the backward as much
again for the counts and once more the head's input products) and the fast path's (only the pairs within
its cutoff); the ``limit`` is this process's own float32 matrix product on the same threads (GFLOP/s), so
the share is of what these cores do at their best under today's load. Prints one line per measurement,
the machine load, and, last, ``ratio: X`` = fast ``prob_and_grad`` states/s / exact ``prob_and_grad``
states/s (the same states, interleaved passes, one process: the load-independent figure).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lapp_model import load
from lapp_model.rgbd.network import RgbdNetworkConfig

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


def _interleaved_rates(fns: list, states: int, repeats: int) -> list[float]:
    """Best states/s of each function, their passes alternated so that a burst of load hits all alike."""
    for fn in fns:
        fn()
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            start = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - start)
    return [states / b for b in best]


def matmul_limit(repeats: int) -> float:
    """FLOP/s of a 1024^3 float32 matrix product on the current threads: the cores' practical limit."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    return 2 * 1024 ** 3 / _best_pass(lambda: a @ b, repeats)


def flops_per_state(cfg: RgbdNetworkConfig, links: int, pairs_per_link: float) -> float:
    """Forward + backward FLOPs of one state's collision head with ``pairs_per_link`` points per link point."""
    r = len(cfg.radii)
    sizes = [2 * r + 1 + 8, *cfg.head_hidden, 2]
    head = sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:]))  # multiply-adds, forward
    per_pair = 9 + 8 * r  # distance (3 sub, 3 mul, 2 add, sqrt); per radius a sigmoid (~4) and 2 weighted adds
    forward = links * (pairs_per_link * per_pair + head)
    return 2 * forward + links * head  # backward: the counts' and the head's input products again


def _random_model_and_frames():
    """configs/laco_rgbd_quick.yaml's network (random weights) and one frame of a scene rendered now."""
    import io  # function-level: only --random renders a scene and decodes its PNG

    from PIL import Image

    from lapp_data.episode import read_episode
    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.core.frame import RgbdFrame
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from pipelines import sim_render

    torch.manual_seed(0)
    model = RgbdLacoModel(RgbdLacoConfig(
        text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
        network=RgbdNetworkConfig(phrase_thresholds=True, near_points=96)))
    with tempfile.TemporaryDirectory() as out:
        assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "1", "--out", out]) == 0
        image = read_episode(next(Path(out).glob("*.mcap"))).images[0]
    colour = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))
    return model, [RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera,
                             capture_joints=image.capture_joints)], None


def _trained_model_and_frames(args):
    from lapp_model.inputs.point_bank import index_frame  # function-level: shards only without --random
    from lapp_model.inputs.shard_index import load_shard_index

    index = load_shard_index(args.shards, splits=["test"])
    frames = [index_frame(index, i) for i in range(min(args.frames, len(index.image_bytes)))]
    return load(args.model), frames, index


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="an exported RGB-D LACO")
    source.add_argument("--random", action="store_true", help="the quick config's network, random weights")
    parser.add_argument("--rgb", help="an exported RGB LACO to compare with")
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the target is 2 cores)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    model, frames, index = _random_model_and_frames() if args.random else _trained_model_and_frames(args)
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
    exact = predictor.exact()
    fast = predictor.fast
    n_points = predictor.ctx.xyz.shape[1]
    print(f"obstacle points kept for the states: {n_points}; fast cutoff {100 * fast.cutoff:.1f} cm "
          f"(bound on |p - p_exact|: {fast.neglect_bound():.1e}; near_points in use: {fast.near})")
    p_fast, g_fast = predictor.prob_and_grad(q)
    p_exact, g_exact = exact.prob_and_grad(q)
    print(f"fast vs exact: max |p diff| {float((p_fast - p_exact).abs().max()):.2e}, "
          f"max |grad diff| {float((g_fast - g_exact).abs().max()):.2e} (|grad| max {float(g_exact.abs().max()):.2e})")

    with torch.no_grad():
        rate_prob, rate_prob_exact = _interleaved_rates([lambda: predictor.prob(q), lambda: exact.prob(q)],
                                                        args.batch, args.repeats)
    rate_grad, rate_grad_exact = _interleaved_rates([lambda: predictor.prob_and_grad(q),
                                                     lambda: exact.prob_and_grad(q)], args.batch, args.repeats)
    print(f"RGB-D prob: fast {rate_prob:,.0f}, exact {rate_prob_exact:,.0f} states/s at batch {args.batch}")
    print(f"RGB-D prob_and_grad: fast {rate_grad:,.0f}, exact {rate_grad_exact:,.0f} states/s at batch {args.batch}")

    cfg = model.network.cfg
    links = torch.as_tensor(q, dtype=torch.float32)
    flat = model.network.link_points(links).reshape(-1, 3)
    k = cfg.kinematics.n_points
    near = min(n_points, fast.near or n_points)
    pairs = float((torch.cdist(flat, fast.xyz) < fast.cutoff).sum()) / len(flat)
    moving = len(fast.moving)  # the fast path computes the fixed link points once per frame
    flop_exact, flop_fast = flops_per_state(cfg, k, near), flops_per_state(cfg, moving, min(pairs, near))
    limit = matmul_limit(args.repeats)
    print(f"FLOP per state: exact head {flop_exact / 1e6:.2f} M ({k} link points x {near} points), fast "
          f"{flop_fast / 1e6:.2f} M ({moving} moving link points, {pairs:.1f} pairs per link point within the cutoff)")
    print(f"limit: {limit / 1e9:.1f} GFLOP/s (float32 matmul, {torch.get_num_threads()} threads); fast "
          f"prob_and_grad uses {100 * rate_grad * flop_fast / limit:.1f} % of it ({100 * rate_grad * flop_exact / limit:.1f} "
          f"% in exact-head FLOPs), exact {100 * rate_grad_exact * flop_exact / limit:.1f} %; "
          f"the limit / fast FLOPs = {limit / flop_fast:,.0f} states/s")
    if args.rgb:
        from lapp_data.image_codec import decode_colour  # function-level: only with --rgb

        rgb_predictor = load(args.rgb).condition(decode_colour(index.image_bytes[0]), PROMPT)
        rate_rgb = _best_rate(lambda: rgb_predictor.prob_and_grad(q), args.batch, args.repeats)
        print(f"RGB prob_and_grad: {rate_rgb:,.0f} states/s at batch {args.batch}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cpus)")
    print(f"ratio: {rate_grad / rate_grad_exact:.3f}")


if __name__ == "__main__":
    main()
