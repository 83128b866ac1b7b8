"""How much of LACO's accuracy can come from the image at all, on a given dataset.

Trains the quick profile's network (``configs/laco_rgb_quick.yaml``, grouped batches) twice on
the same shards, with the image tokens replaced by:

- ``oracle``: one token per object from the scene spec -- position, scale, colour RGB and
  a one-hot category -- i.e. a perfect image encoder (orientation left out);
- ``blind``: zeros, so the network sees only the prompt and the state.

A trained LACO that scores like ``blind`` has learned nothing from its images; the gap to
``oracle`` is what a better image tower could still add, and ``oracle`` itself is what the
collision-geometry side reaches with this much data.

    python benchmarks/laco_ceiling.py [--shards datasets/shards] [--steps 1500]

Prints validation accuracy / balanced accuracy per ``n_conditioned`` for both, then
``ratio: X`` = oracle / blind mean accuracy over n = 0..4.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import yaml

from lapp_data.scene import SceneSpec
from lapp_model.backbones import TextEncoderSpec, build_text_encoder
from lapp_model.core.losses import bce_loss
from lapp_model.core.metrics import grouped_metrics
from lapp_model.inputs.shard_index import load_shard_index
from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig
from lapp_model.training.datamodule import ContextDataset, collate_contexts

MAX_OBJECTS = 5
COLLISION_WEIGHT = 3.0


def object_tokens(scene_json: dict[str, str], image_scene: list[str]) -> torch.Tensor:
    """``(n_images, MAX_OBJECTS, 7 + n_categories)`` ground-truth object tokens, from the
    scene specs the shard index already holds."""
    specs = {sid: SceneSpec.from_json(scene_json[sid], f"scene {sid}") for sid in set(image_scene)}
    categories = sorted({o.category for s in specs.values() for o in s.objects})
    out = np.zeros((len(image_scene), MAX_OBJECTS, 7 + len(categories)), np.float32)
    out[:, :, :3] = (5.0, 5.0, -5.0)  # absent objects: far below the table
    for i, sid in enumerate(image_scene):
        for j, obj in enumerate(specs[sid].objects[:MAX_OBJECTS]):
            out[i, j, :3] = obj.pose.position
            out[i, j, 3] = obj.scale
            out[i, j, 4:7] = obj.rgb
            out[i, j, 7 + categories.index(obj.category)] = 1.0
    return torch.from_numpy(out)


def train_and_score(index, image_tokens: torch.Tensor, text_tokens, text_mask, steps: int, seed: int) -> dict:
    torch.manual_seed(seed)
    cfg = yaml.safe_load(open("configs/laco_rgb_quick.yaml"))["model"]["network"]
    cfg.update(image_token_dim=image_tokens.shape[-1], text_token_dim=text_tokens.shape[-1])
    net = LacoNetwork(LacoNetworkConfig(**cfg))
    opt = torch.optim.AdamW(net.parameters(), lr=5e-4, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 5e-4, total_steps=steps, pct_start=0.07)
    train = ContextDataset(index, index.select(["train"]), with_pixels=False)
    val = ContextDataset(index, index.select(["val"]), with_pixels=False)
    loader = torch.utils.data.DataLoader(train, batch_size=32, shuffle=True, collate_fn=collate_contexts,
                                         drop_last=True, generator=torch.Generator().manual_seed(seed))

    def logits(batch):
        return net.forward_grouped(image_tokens[batch["image"]], text_tokens[batch["prompt"]],
                                   text_mask[batch["prompt"]], batch["q"])

    step = 0
    while step < steps:
        for batch in loader:
            weight = batch["valid"] * torch.where(batch["y_l"] > 0.5, COLLISION_WEIGHT, 1.0)
            loss = bce_loss(logits(batch), batch["y_l"], batch["y"], 1.0, weight=weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            if step >= steps:
                break
    net.eval()
    p, y, n = [], [], []
    with torch.no_grad():
        for start in range(0, len(val), 64):
            ids = range(start, min(start + 64, len(val)))
            batch = collate_contexts([val[i] for i in ids])
            valid = batch["valid"]
            p.append(torch.sigmoid(logits(batch).y_l - np.log(COLLISION_WEIGHT))[valid].numpy())
            y.append(batch["y_l"][valid].numpy() > 0.5)
            n.append(np.concatenate([index.n_conditioned[val.rows[val.bounds[i]:val.bounds[i + 1]]] for i in ids]))
    p, y, n = map(np.concatenate, (p, y, n))
    return grouped_metrics(p > 0.5, y, n)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    index = load_shard_index(args.shards, splits=["train", "val"])
    text_tokens, text_mask = build_text_encoder(TextEncoderSpec(kind="sentence_transformers"))(index.prompts)
    oracle = object_tokens(index.scene_json, index.image_scene)
    results = {}
    for name, tokens in (("blind", torch.zeros_like(oracle)), ("oracle", oracle)):
        start = time.perf_counter()
        results[name] = train_and_score(index, tokens, text_tokens, text_mask, args.steps, args.seed)
        print(f"{name:7s} ({time.perf_counter() - start:.0f} s): " + ", ".join(
            f"n={k} {100 * m['accuracy']:.1f}/{100 * m['balanced_accuracy']:.1f}" for k, m in results[name].items()))
    mean = {k: np.mean([m["accuracy"] for m in r.values()]) for k, r in results.items()}
    print(f"ratio: {mean['oracle'] / mean['blind']:.3f}")


if __name__ == "__main__":
    main()
