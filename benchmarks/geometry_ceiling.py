"""How well the labels can be predicted from exact object geometry: perfect perception.

``benchmarks/laco_ceiling.py`` asks what LACO's network reaches from its image (``blind``)
or from ground-truth object tokens (``oracle``). This asks the question under both: are
the collision labels of a dataset a learnable function of where the objects are and how
big they are? A per-object MLP sees the arm's link points (the DH chain of
``lapp_model.core.kinematics``, tool tip and in-between points) in each object's own
frame (full pose, orientation included), the object's axis-aligned bounds (from the
catalog, scaled) and its category, and is trained on the per-object contact labels the
states carry. A sample's ``y_l`` is then "touches an object the prompt does not allow".

It also checks, for every sample, that the per-object labels give back the sample's
``y_l`` (they must: the shards store both).

    python benchmarks/geometry_ceiling.py [--shards datasets/shards] [--steps 3000]

Prints accuracy / balanced accuracy per ``n_conditioned`` on val and test (default
prompts) for the geometry model and for "always free", then ``ratio: X`` = the geometry
model's mean test accuracy over n = 0..4 / that of "always free".
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from lapp_data.columns import KeyIndex, as_numpy, combined, fixed_size_rows, list_column, offsets, positions_in
from lapp_data.dataset import LappDataset
from lapp_model.core.kinematics import KinematicChain, LinkPoints
from lapp_model.core.metrics import grouped_metrics
from lapp_sim.catalog import get_category
from lapp_sim.xarm7 import DH_A, DH_ALPHA, DH_D, TOOL_LENGTH

MAX_OBJECTS = 5


def pair_features(dataset: LappDataset):
    """Per (state, object slot): link points in the object frame, bounds, category one-hot;
    the per-object label; and which slots hold an object. Also each state's split and a
    (scene, state id) -> row lookup."""
    scenes = dataset.scenes(columns=["scene_id", "split"])
    scene_ids = combined(scenes, "scene_id")
    specs = dict(dataset.scene_specs())
    categories = sorted({o.category for spec in specs.values() for o in spec.objects})
    states = dataset.states(columns=["scene_id", "state_id", "joints", "object_collision"])
    chain = KinematicChain(d=tuple(DH_D), a=tuple(DH_A), alpha=tuple(DH_ALPHA), tool_length=TOOL_LENGTH,
                           subdivisions=3)
    joints = torch.from_numpy(fixed_size_rows(states, "joints").astype(np.float64))
    points = LinkPoints(chain)(joints).reshape(len(joints), -1, 3).numpy()
    n_states, n_points = points.shape[:2]
    width = 3 * n_points + 6 + len(categories)
    features = np.zeros((n_states, MAX_OBJECTS, width), np.float32)
    labels = np.zeros((n_states, MAX_OBJECTS), np.float32)
    present = np.zeros((n_states, MAX_OBJECTS), bool)
    n_flags, flags = list_column(states, "object_collision")
    first_flag = offsets(n_flags)[:-1]
    state_scene = as_numpy(states, "scene_id")
    bounds_of: dict[tuple, np.ndarray] = {}
    order = np.argsort(state_scene, kind="stable")
    scene_of, starts = np.unique(state_scene[order], return_index=True)
    for sid, rows in zip(scene_of, np.split(order, starts[1:])):
        for j, obj in enumerate(specs[sid].objects[:MAX_OBJECTS]):
            key = (obj.category, obj.instance, obj.scale)
            if key not in bounds_of:
                bounds_of[key] = get_category(obj.category).build(obj.instance).scaled(obj.scale).bounds()
            rot = Rotation.from_quat(obj.pose.orientation).as_matrix()
            local = (points[rows] - np.asarray(obj.pose.position)) @ rot  # world -> object frame
            features[rows, j, :3 * n_points] = local.reshape(len(rows), -1)
            features[rows, j, 3 * n_points:3 * n_points + 6] = bounds_of[key].ravel()
            features[rows, j, 3 * n_points + 6 + categories.index(obj.category)] = 1.0
            labels[rows, j] = flags[first_flag[rows] + j]
            present[rows, j] = True
    split = as_numpy(scenes, "split")
    state_split = split[positions_in(states.column("scene_id"), scene_ids)]
    state_rows = KeyIndex(positions_in(states.column("scene_id"), scene_ids),
                          as_numpy(states, "state_id").astype(np.int64))
    return features, labels, present, state_split, state_rows, scene_ids, split


def train(features, labels, present, train_rows, steps: int, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    pairs = np.argwhere(present[train_rows])
    pairs[:, 0] = train_rows[pairs[:, 0]]
    x, y = torch.from_numpy(features), torch.from_numpy(labels)
    net = torch.nn.Sequential(torch.nn.Linear(features.shape[-1], 512), torch.nn.GELU(), torch.nn.Linear(512, 512),
                              torch.nn.GELU(), torch.nn.Linear(512, 256), torch.nn.GELU(), torch.nn.Linear(256, 1))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-3, total_steps=steps, pct_start=0.05)
    for _ in range(steps):
        b = pairs[rng.integers(0, len(pairs), 4096)]
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[b[:, 0], b[:, 1]]).squeeze(-1),
                                                                    y[b[:, 0], b[:, 1]])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return net.eval()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    dataset = LappDataset.open(args.shards)
    features, labels, present, state_split, state_rows, scene_ids, split = pair_features(dataset)
    net = train(features, labels, present, np.nonzero(state_split == "train")[0], args.steps, args.seed)
    with torch.no_grad():
        touches = (net(torch.from_numpy(features)).squeeze(-1) > 0).numpy() & present
    samples = dataset.samples(columns=["scene_id", "state_id", "prompt_kind", "allowed", "n_conditioned", "y_l"])
    sample_scene = positions_in(samples.column("scene_id"), scene_ids)
    rows = state_rows.rows(sample_scene, as_numpy(samples, "state_id").astype(np.int64))
    if (rows < 0).any():
        raise SystemExit(f"geometry_ceiling: {int((rows < 0).sum())} samples refer to a missing state")
    n_allowed, allowed_objects = list_column(samples, "allowed")
    owner = np.repeat(np.arange(len(rows)), n_allowed)
    slot = allowed_objects < MAX_OBJECTS
    allowed = np.zeros((len(rows), MAX_OBJECTS), bool)
    allowed[owner[slot], allowed_objects[slot]] = True
    y_l = as_numpy(samples, "y_l").astype(bool)
    from_objects = ((labels[rows] > 0.5) & present[rows] & ~allowed).any(axis=1)
    mismatched = int((from_objects != y_l).sum())
    if mismatched:
        raise SystemExit(f"geometry_ceiling: {mismatched} samples' y_l disagree with their states' per-object labels")
    pred = (touches[rows] & ~allowed).any(axis=1)
    kind = as_numpy(samples, "prompt_kind")
    sample_split = split[sample_scene]
    n = as_numpy(samples, "n_conditioned").astype(np.int64)
    means = {}
    for want in ("val", "test"):
        keep = (kind == "default") & (sample_split == want)
        for name, p in (("geometry", pred[keep]), ("always free", np.zeros(int(keep.sum()), bool))):
            m = grouped_metrics(p, y_l[keep], n[keep])
            means[(want, name)] = np.mean([v["accuracy"] for v in m.values()])
            print(f"{want:4s} {name:11s}: " + ", ".join(
                f"n={k} {100 * v['accuracy']:.1f}/{100 * v['balanced_accuracy']:.1f}" for k, v in m.items()))
    print(f"per-object labels reproduce y_l on all {len(y_l)} samples; {time.perf_counter() - start:.0f} s")
    print(f"ratio: {means[('test', 'geometry')] / means[('test', 'always free')]:.3f}")


if __name__ == "__main__":
    main()
