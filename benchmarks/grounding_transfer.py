"""Does an RGB-D LACO's grounding carry over to classes it never saw? Where their points land.

Table 3's held-out classes fail on grounding, not geometry (the oracle checker scores 97-98 % on
them). A phrase-similarity model grounds a name by snapping it onto the training vocabulary
(``RgbdLacoNetwork.snap``) and comparing it with each point's vector in the sentence space, so
an unseen class can be grounded only if two maps agree: the text model's (which training name
the class's name is near, e.g. "train" -> "bus") and the point encoder's (which training name
the class's *shape* is near). This measures both, per class, on a test split's frames:

- ``snaps to``: the anchors the class name's mixture weighs most;
- ``points nearest``: the training names nearest each object's mean point vector (counts);
- ``agree``: the share of objects whose nearest training name is the one their name snaps to.

The baseline is the same question on the seen classes of ``--seen-split`` (an object's points
nearest its own name); ``ratio`` = held-out agreement / seen agreement.

    python -m benchmarks.grounding_transfer [--model models/laco_rgbd_quick] [--shards datasets/shards] [--images 300]
"""

from __future__ import annotations

import argparse
import collections
import json

import torch
import torch.nn.functional as F

from lapp_model import load
from lapp_model.evaluation.predict import SharedInputs
from lapp_model.inputs.shard_index import load_shard_index
from lapp_model.rgbd.vocabulary import training_categories


def _object_vectors(model, index, shared: SharedInputs, images: int):
    """(category, unit mean point vector) of every object with at least 3 points in the first ``images``."""
    net, bank = model.network, shared.points(model)
    out = []
    with torch.no_grad():
        for image in range(min(images, len(index.image_scene))):
            objects = json.loads(index.scene_json[index.image_scene[image]])["objects"]
            encoded = net.encode_frame(bank.xyz[image], bank.rgb[image], bank.valid[image],
                                       float(bank.table_height[image]))
            z = net.point_text_embedding(encoded.features)[0]
            segment = bank.segment[image]
            for k, obj in enumerate(objects):
                on = segment == k + 1
                if int(on.sum()) >= 3:
                    out.append((obj["category"], F.normalize(z[on].mean(0), dim=-1)))
    return out


def _agreement(model, vectors, names: list[str], snapped_to: dict[str, str]) -> tuple[float, dict]:
    bare = model.point_space_embeddings(names)
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for category, v in vectors:
        counts[category][names[int((bare @ v).argmax())]] += 1
    agree = sum(c[snapped_to[cat]] for cat, c in counts.items()) / max(1, sum(sum(c.values()) for c in counts.values()))
    return agree, counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="models/laco_rgbd_quick")
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--split", default="test_unseen_class")
    parser.add_argument("--seen-split", default="test")
    parser.add_argument("--images", type=int, default=300)
    args = parser.parse_args(argv)

    model = load(args.model)
    model.eval()
    if not model.network.by_similarity or not model.config.network.anchor_phrases:
        raise SystemExit(f"{args.model}: not a phrase-similarity RGB-D model with anchors")
    anchors = list(model.config.network.anchor_phrases)
    names = training_categories(load_shard_index(args.shards, splits=["train"]), ["train"])
    def snaps(phrase: str) -> tuple[str, list[tuple[str, float]]]:
        with torch.no_grad():
            w = model.network.anchor_weights(model.prompt_tokens(phrase)[0][0])
        by_name = collections.Counter()
        for a, weight in zip(anchors, w.tolist()):
            by_name[next(n for n in sorted(names, key=len, reverse=True) if a.endswith(n))] += weight
        return by_name.most_common(1)[0][0], [(n, round(v, 2)) for n, v in by_name.most_common(3)]

    rows = {}
    for split, label in ((args.seen_split, "seen"), (args.split, "held-out")):
        index = load_shard_index(args.shards, splits=[split])
        vectors = _object_vectors(model, index, SharedInputs(index), args.images)
        classes = sorted({c for c, _ in vectors})
        snapped = {c: (c if c in names else snaps(c)[0]) for c in classes}
        agree, counts = _agreement(model, vectors, names, snapped)
        rows[label] = agree
        print(f"\n{label} classes ({split}, {len(vectors)} objects): agreement {100 * agree:.1f} %")
        for c in classes:
            top = ", ".join(f"{n} {k}" for n, k in counts[c].most_common(3))
            said = "" if c in names else f"snaps to {snaps(c)[1]}; "
            print(f"  {c:12s} {said}points nearest: {top}")
    print(f"\nratio: {rows['held-out'] / max(rows['seen'], 1e-9):.2f} (held-out agreement / seen agreement)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
