"""LACO conditioned-query throughput: ``full`` one state per call against ``context_cached`` batches.

Target (issue "LACO network"): the paper-size network with random weights (D=768, 4 layers,
16 heads, 197 image tokens + 77 CLIP text tokens of 512 dims with 8 real ones, state MLP
4096 x 3, fp32, all available cores, 2 here) answers >= 1,000 conditioned states/s with
``context_cached`` and batches of 256, >= 100x the ``full`` network queried one state per
call (what the public planner does). Rows with gradients (``prob_and_grad``) are printed
too. Both networks share the same weights and are measured in this one run.

    python benchmarks/laco_throughput.py [--batch 256] [--full-calls 6] [--repeats 5] [--layers 4]

Prints a table (mode, batch, grad?, states/s) and, last, ``ratio: X`` = cached batched
(no grad) states/s / full one-state-per-call (no grad) states/s.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

try:
    from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig
except ModuleNotFoundError:  # run as a script from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig

IMAGE_TOKENS, IMAGE_DIM = 197, 768  # CLIP ViT-B/16
TEXT_TOKENS, TEXT_DIM, TEXT_VALID = 77, 512, 8  # CLIP text, a short prompt
PUBLIC_TEXT_TOKENS = 53  # the public LACO config pads prompts to 53 tokens and attends to all of them


def best_rates(cases: list[tuple[Callable[[], object], int, int]], rounds: int) -> list[float]:
    """Best states/s of each ``(fn, states_per_call, calls)`` case over ``rounds`` rounds.

    Each round times every case once (``calls`` calls), so a burst of other work on the
    machine hits all cases alike instead of one row; the best round is kept, as timeit
    advises: other jobs only ever slow a timing down. One warm-up call per case first.
    """
    for fn, _, _ in cases:
        fn()
    best = [0.0] * len(cases)
    for _ in range(rounds):
        for i, (fn, per_call, calls) in enumerate(cases):
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            best[i] = max(best[i], calls * per_call / (time.perf_counter() - start))
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=256, help="states per cached call")
    parser.add_argument("--full-calls", type=int, default=6, help="one-state calls per full-mode timing")
    parser.add_argument("--repeats", type=int, default=5, help="rounds of timings (the best is printed)")
    parser.add_argument("--layers", type=int, default=4, help="transformer layers (the public config uses 2)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: the cores we may use)")
    args = parser.parse_args(argv)
    threads = args.threads or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    cached_net = LacoNetwork(LacoNetworkConfig(n_layers=args.layers, attention="context_cached")).eval()
    full_net = LacoNetwork(LacoNetworkConfig(n_layers=args.layers, attention="full")).eval()
    full_net.load_state_dict(cached_net.state_dict())  # same weights; only the attention mask differs
    n_params = sum(p.numel() for p in cached_net.parameters())

    image = torch.randn(IMAGE_TOKENS, IMAGE_DIM)
    text = torch.randn(TEXT_TOKENS, TEXT_DIM)
    mask = torch.arange(TEXT_TOKENS) < TEXT_VALID
    q = (torch.rand(args.batch, 7) * 2 - 1) * torch.pi

    full = full_net.condition(image, text, mask, chunk_size=1)  # the public planner: one state per call
    # for reference only: the sequence the public code builds (padding attended, not trimmed)
    public_mask = torch.arange(TEXT_TOKENS) < PUBLIC_TEXT_TOKENS
    full_public = full_net.condition(image, text, public_mask, chunk_size=1)
    start = time.perf_counter()
    for _ in range(3):
        cached = cached_net.condition(image, text, mask)
    condition_ms = (time.perf_counter() - start) / 3 * 1e3

    cases = [  # (mode, batch, grad?, fn, calls per timing)
        ("full", 1, False, lambda: full.prob(q[:1]), args.full_calls),
        ("full", 1, True, lambda: full.prob_and_grad(q[:1]), max(args.full_calls // 2, 1)),
        (f"full, {PUBLIC_TEXT_TOKENS} text*", 1, False, lambda: full_public.prob(q[:1]), args.full_calls),
        ("context_cached", 1, False, lambda: cached.prob(q[:1]), 50),
        ("context_cached", 1, True, lambda: cached.prob_and_grad(q[:1]), 25),
        ("context_cached", args.batch, False, lambda: cached.prob(q), 4),
        ("context_cached", args.batch, True, lambda: cached.prob_and_grad(q), 2),
    ]
    rates = best_rates([(fn, batch, calls) for _, batch, _, fn, calls in cases], args.repeats)
    rows = [(mode, batch, grad, value) for (mode, batch, grad, _, _), value in zip(cases, rates)]
    print(f"LACO {n_params / 1e6:.1f}M parameters, D=768, {args.layers} layers, 16 heads, {IMAGE_TOKENS} image + "
          f"{TEXT_TOKENS} text tokens ({TEXT_VALID} real), state MLP 4096x3, fp32, {threads} threads; "
          f"context_cached condition(): {condition_ms:.0f} ms")
    print(f"{'mode':<20}{'batch':>6}{'grad':>6}{'states/s':>12}")
    for mode, batch, grad, value in rows:
        print(f"{mode:<20}{batch:>6}{'yes' if grad else 'no':>6}{value:>12,.1f}")
    by_key = {(mode, batch, grad): value for mode, batch, grad, value in rows}
    base, best = by_key[("full", 1, False)], by_key[("context_cached", args.batch, False)]
    grad_ratio = by_key[("context_cached", args.batch, True)] / by_key[("full", 1, True)]
    public_ratio = best / by_key[(f"full, {PUBLIC_TEXT_TOKENS} text*", 1, False)]
    print(f"* the public code's sequence: {PUBLIC_TEXT_TOKENS} padded text tokens, all attended "
          f"(197 + {PUBLIC_TEXT_TOKENS} + 1 tokens); the 'full' rows trim padding (197 + {TEXT_VALID} + 1), "
          f"an exact saving, so they are the stricter baseline")
    print(f"target: cached batched >= 1,000 states/s ({best / 1000:.2f}x); ratio >= 100x; "
          f"with gradients {grad_ratio:.0f}x; against the public sequence {public_ratio:.0f}x")
    print(f"ratio: {best / base:.1f}")


if __name__ == "__main__":
    main()
