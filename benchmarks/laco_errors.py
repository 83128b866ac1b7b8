"""Where a LACO model's errors lie on a test split (default prompts), per number of named objects.

Table 1's balanced accuracy falls with n: is that geometry (shallow contacts that the depth's
noise hides) or grounding (a forbidden object's points taken for an allowed one)? For every n
this prints the true-positive and true-negative rates and, for the missed collisions (FN) beside
the caught ones (TP), the median depth of the deepest forbidden contact and the share of states
that touch an allowed object too (the contact that grounding must tell apart). The oracle
point-cloud checker (``outputs/eval/tables.md``) is the geometry side's reference. ``--split
test_unseen_class`` asks the same of the held-out classes (Table 3's last column).

    python -m benchmarks.laco_errors [--model models/laco_rgbd_quick] [--shards datasets/shards] [--split test]
"""

from __future__ import annotations

import argparse

import numpy as np

from lapp_data.dataset import LappDataset
from lapp_model import load
from lapp_model.evaluation.predict import predict
from lapp_model.inputs.shard_index import load_shard_index


def _contact_summary(rows: np.ndarray, states: np.ndarray, allowed: np.ndarray, collision: list, distance: list
                     ) -> tuple[float, float]:
    """(share of ``rows`` whose state also touches an allowed object, median forbidden distance in m)."""
    mixed, deepest = 0, []
    for i in rows:
        touched = np.asarray(collision[states[i]], dtype=bool)
        dist = np.asarray(distance[states[i]], dtype=np.float64)
        is_allowed = (int(allowed[i]) >> np.arange(len(touched))) & 1 == 1
        mixed += bool((touched & is_allowed).any())
        deepest.append(dist[~is_allowed].min(initial=np.inf))
    return (mixed / len(rows), float(np.median(deepest))) if len(rows) else (float("nan"), float("nan"))


def error_rows(model_dir: str, shards: str, split: str = "test") -> list[dict]:
    """One row per n: the counts and the contact summaries of the module docstring."""
    index = load_shard_index(shards, splits=[split])
    states = LappDataset.open(shards).states([split], ["scene_id", "state_id", "object_collision", "object_distance"])
    # the index's state rows are this table's rows (load_shard_index reads the same splits, in order)
    if len(states) != len(index.joints):
        raise SystemExit(f"{shards}: states table has {len(states)} rows, the index {len(index.joints)}")
    collision, distance = states.column("object_collision").to_pylist(), states.column("object_distance").to_pylist()
    rows = np.flatnonzero((index.split == split) & (index.prompt_kind == "default"))
    pred = predict(load(model_dir), index, rows) > 0.5
    target = index.y_l[rows].astype(bool)
    n, state, allowed = index.n_conditioned[rows], index.sample_state[rows], index.sample_allowed[rows]
    out = []
    for k in np.unique(n):
        at = n == k
        fn, tp = np.flatnonzero(at & target & ~pred), np.flatnonzero(at & target & pred)
        tn, fp = int(np.sum(at & ~target & ~pred)), int(np.sum(at & ~target & pred))
        fn_mixed, fn_depth = _contact_summary(fn, state, allowed, collision, distance)
        tp_mixed, tp_depth = _contact_summary(tp, state, allowed, collision, distance)
        out.append(dict(n=int(k), collisions=len(fn) + len(tp), fn=len(fn), tp=len(tp), tn=tn, fp=fp,
                        tpr=len(tp) / (len(fn) + len(tp)) if len(fn) + len(tp) else float("nan"),
                        tnr=tn / (tn + fp) if tn + fp else float("nan"),
                        fn_touching_allowed=fn_mixed, fn_median_forbidden_distance=fn_depth,
                        tp_touching_allowed=tp_mixed, tp_median_forbidden_distance=tp_depth))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="models/laco_rgbd_quick")
    parser.add_argument("--shards", default="datasets/shards")
    parser.add_argument("--split", default="test", help="test (Table 1), test_unseen_instance, test_unseen_class")
    args = parser.parse_args(argv)
    rows = error_rows(args.model, args.shards, args.split)
    print(f"{args.model} on {args.shards}, split {args.split}, default prompts")
    print("| n | collisions | TPR | TNR | FN | FN also touching an allowed object | FN median forbidden "
          "distance (cm) | TP also touching an allowed object | TP median forbidden distance (cm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n']} | {r['collisions']} | {r['tpr']:.3f} | {r['tnr']:.3f} | {r['fn']} | "
              f"{r['fn_touching_allowed']:.2f} | {100 * r['fn_median_forbidden_distance']:.2f} | "
              f"{r['tp_touching_allowed']:.2f} | {100 * r['tp_median_forbidden_distance']:.2f} |")


if __name__ == "__main__":
    main()
