"""The RGB-D LACO's training step, as ``python -m lapp_model fit`` runs it, against the same step
with autograd through the link-point distances (what the step cost before the state head learnt
to skip them; planning's ``prob_and_grad`` still needs that graph), in one process.

    python -m benchmarks.rgbd_train_step [-c configs/laco_rgbd_quick.yaml] [--steps 30] [--warmup 5] \\
        [-- --model.rgbd_network.near_points=null ...]

Both variants see the same batches and start from the same weights; the script also checks that
their losses and weight gradients agree. Prints seconds per step for each and, last,
``ratio: X`` = baseline seconds per step / the default's (above 1: the default is faster).
"""

from __future__ import annotations

import argparse
import copy
import itertools
import time

import torch


def _build(config: str, overrides: list[str]):
    from lightning.pytorch.cli import LightningCLI

    from lapp_model.training.datamodule import LacoDataModule
    from lapp_model.training.module import LacoTrainingModule

    cli = LightningCLI(LacoTrainingModule, LacoDataModule, run=False,
                       args=["-c", config, *overrides, "--trainer.logger", "false", "--trainer.callbacks", "[]",
                             "--trainer.enable_checkpointing", "false"],
                       trainer_defaults={"use_distributed_sampler": False}, save_config_callback=None)
    module, data = cli.model, cli.datamodule
    data.trainer = cli.trainer
    cli.trainer.strategy.connect(module)  # what fit does first: the module knows its trainer
    data.setup("fit")
    return module, data


def _step(module, batch: dict, geometry_graph: bool) -> tuple[float, list[torch.Tensor]]:
    module.zero_grad(set_to_none=True)
    if geometry_graph:
        batch = dict(batch, q=batch["q"].float().requires_grad_(True))
    loss = module.training_step(batch, 0)
    loss = loss["loss"] if isinstance(loss, dict) else loss
    loss.backward()
    return float(loss.detach()), [p.grad for p in module.parameters() if p.grad is not None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-c", "--config", default="configs/laco_rgbd_quick.yaml")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("overrides", nargs="*", help="further LightningCLI arguments, e.g. "
                        "--model.rgbd_network.near_points=null")
    args = parser.parse_args(argv)

    module, data = _build(args.config, args.overrides)
    module.log = lambda *a, **k: None  # no trainer loop to log into
    module.train()
    batches = list(itertools.islice(iter(data.train_dataloader()), args.warmup + args.steps))
    baseline = copy.deepcopy(module)

    # the same first batch through both: the loss and every weight gradient must agree
    loss_a, grads_a = _step(module, batches[0], geometry_graph=False)
    loss_b, grads_b = _step(baseline, batches[0], geometry_graph=True)
    worst = max(float((a - b).abs().max() / b.abs().max().clamp(min=1e-12)) for a, b in zip(grads_a, grads_b))
    print(f"check: loss {loss_a:.6f} vs {loss_b:.6f}; largest relative weight-gradient difference {worst:.2e}")

    def seconds_per_step(m, geometry_graph: bool) -> float:
        for batch in batches[:args.warmup]:
            _step(m, batch, geometry_graph)
        start = time.perf_counter()
        for batch in batches[args.warmup:]:
            _step(m, batch, geometry_graph)
        return (time.perf_counter() - start) / args.steps

    # alternate, so a change in the machine's speed hits both alike
    fast, slow = [], []
    for _ in range(2):
        fast.append(seconds_per_step(module, geometry_graph=False))
        slow.append(seconds_per_step(baseline, geometry_graph=True))
    t_fast, t_slow = min(fast), min(slow)
    print(f"training step (forward + backward), {args.config}: {1000 * t_fast:.0f} ms")
    print(f"baseline, autograd through the link-point distances: {1000 * t_slow:.0f} ms")
    print(f"ratio: {t_slow / t_fast:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
