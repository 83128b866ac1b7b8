"""Dataset load time: the training index and planning's scenes, read through ``LappDataset``.

Each figure is printed beside a baseline measured in the same process: the readers the
project had before ``lapp_data.dataset`` (kept below, verbatim in what they do):

- the training index joined row by row through Python lists (``to_pydict``) and a sha256 of
  every image on every load, against ``lapp_model.inputs.shard_index.load_shard_index`` (with each
  image's depth, mask and camera, read row by row too);
- planning's scenes found by globbing ``scenes-*.parquet`` (no manifest read) and each scene's
  image looked up in every images file in turn, against ``planning.scenes.scenes_from_shards``
  and ``ProblemScenes.frame``.

Both pairs must give the same arrays, scenes and images; the script checks that first.

    python -m benchmarks.dataset_load [--shards datasets/shards] [--repeats 3]

Prints the best of ``--repeats`` seconds for each, then ``ratio: X`` = baseline / new for the
training index over all splits.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from lapp_data.image_codec import decode_colour
from lapp_data.scene import SceneSpec
from lapp_model.inputs.shard_index import load_shard_index
from planning.scenes import ProblemScenes, scenes_from_shards

INDEX_FIELDS = ("image_scene", "image_bytes", "image_depth", "image_segmentation", "image_intrinsics",
                "image_camera_to_base", "image_capture_joints", "image_size", "joints", "prompts", "sample_state",
                "sample_image", "sample_prompt", "y", "y_l", "n_conditioned", "prompt_kind", "split", "scene",
                "scene_json")


def baseline_index(root: Path, splits=None) -> dict:
    """The training index as it was read before: row by row, every image hashed."""
    manifest = json.loads((root / "manifest.json").read_text())

    def tables(name):
        for entry in manifest["shards"]:
            if entry["table"] == name:
                yield pq.read_table(root / entry["path"])

    scene_split, scene_json = {}, {}
    for table in tables("scenes"):
        ids = table.column("scene_id").to_pylist()
        scene_split.update(zip(ids, table.column("split").to_pylist()))
        scene_json.update(zip(ids, table.column("scene_json").to_pylist()))
    wanted = set(scene_split.values()) if splits is None else set(splits)
    scene_json = {k: v for k, v in scene_json.items() if scene_split[k] in wanted}
    image_row, image_scene, image_bytes, image_digest = {}, [], [], []
    geometry = {k: [] for k in ("depth", "segmentation", "intrinsics", "camera_to_base", "capture_joints", "size")}
    for table in tables("images"):
        for row in table.to_pylist():
            sid, data = row["scene_id"], row["data"]
            if scene_split.get(sid) in wanted:
                image_row[(sid, row["image_id"])] = len(image_bytes)
                image_scene.append(sid)
                image_bytes.append(data)
                image_digest.append(hashlib.sha256(data).hexdigest())
                for key in ("depth", "segmentation", "intrinsics"):
                    geometry[key].append(row[key])
                geometry["camera_to_base"].append(np.full(16, np.nan) if row["camera_to_base"] is None
                                                  else row["camera_to_base"])
                geometry["capture_joints"].append(np.full(7, np.nan) if row["capture_joints"] is None
                                                  else row["capture_joints"])
                geometry["size"].append((row["width"], row["height"]))
    state_row, joints = {}, []
    for table in tables("states"):
        sids = table.column("scene_id").to_pylist()
        keep = np.array([scene_split.get(s) in wanted for s in sids], dtype=bool)
        values = table.column("joints").combine_chunks().flatten().to_numpy().reshape(-1, 7)[keep]
        for sid, st in zip(np.asarray(sids, dtype=object)[keep], table.column("state_id").to_numpy()[keep]):
            state_row[(sid, int(st))] = len(state_row)
        joints.append(values.astype(np.float32))
    prompt_index, cols = {}, {k: [] for k in ("state", "image", "prompt", "y", "y_l", "n", "kind", "split", "scene")}
    for table in tables("samples"):
        data = table.to_pydict()
        for sid, st, iid, prompt, kind, n, y, y_l in zip(data["scene_id"], data["state_id"], data["image_id"],
                                                         data["prompt"], data["prompt_kind"], data["n_conditioned"],
                                                         data["y"], data["y_l"]):
            split = scene_split.get(sid)
            if split not in wanted:
                continue
            cols["state"].append(state_row[(sid, st)])
            cols["image"].append(image_row[(sid, iid)])
            cols["prompt"].append(prompt_index.setdefault(prompt, len(prompt_index)))
            for key, value in (("y", y), ("y_l", y_l), ("n", n), ("kind", kind), ("split", split), ("scene", sid)):
                cols[key].append(value)
    return {"image_scene": image_scene, "image_bytes": image_bytes, "image_digest": image_digest,
            "image_depth": geometry["depth"], "image_segmentation": geometry["segmentation"],
            "image_intrinsics": np.array(geometry["intrinsics"], dtype=np.float64).reshape(-1, 4),
            "image_camera_to_base": np.array(geometry["camera_to_base"], dtype=np.float64).reshape(-1, 4, 4),
            "image_capture_joints": np.array(geometry["capture_joints"], dtype=np.float32).reshape(-1, 7),
            "image_size": np.array(geometry["size"], dtype=np.int64).reshape(-1, 2),
            "joints": np.concatenate(joints), "prompts": list(prompt_index),
            "sample_state": np.asarray(cols["state"], dtype=np.int64),
            "sample_image": np.asarray(cols["image"], dtype=np.int64),
            "sample_prompt": np.asarray(cols["prompt"], dtype=np.int64), "y": np.asarray(cols["y"], dtype=bool),
            "y_l": np.asarray(cols["y_l"], dtype=bool), "n_conditioned": np.asarray(cols["n"], dtype=np.int8),
            "prompt_kind": np.asarray(cols["kind"], dtype=object), "split": np.asarray(cols["split"], dtype=object),
            "scene": np.asarray(cols["scene"], dtype=object), "scene_json": scene_json}


def baseline_scenes(root: Path) -> list[tuple[str, SceneSpec]]:
    """Planning's test scenes as they were read before: every scenes file globbed, no manifest."""
    out = []
    for f in sorted(root.glob("scenes-*.parquet")):
        table = pq.read_table(f, columns=["scene_id", "split", "scene_json"]).to_pydict()
        for sid, split, text in zip(table["scene_id"], table["split"], table["scene_json"]):
            if split.startswith("test"):
                out.append((sid, SceneSpec.from_json(text, f"{f.name}:{sid}")))
    return sorted(out, key=lambda x: x[0])


def baseline_image(root: Path, scene_id: str) -> np.ndarray | None:
    """A scene's first image as it was read before: each images file searched in turn (decoded as
    everywhere, by ``lapp_data.image_codec.decode_colour``: the search is what is compared)."""
    for f in sorted(root.glob("images-*.parquet")):
        table = pq.read_table(f, columns=["scene_id", "image_id", "data"], filters=[("scene_id", "=", scene_id)])
        if table.num_rows:
            data = table.sort_by([("image_id", "ascending")]).column("data")[0].as_py()
            return decode_colour(data)
    return None


def best_of(fn, repeats: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def same_index(old: dict, new) -> None:
    for key in INDEX_FIELDS:
        a, b = old[key], getattr(new, key)
        equal = (a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
                 if isinstance(a, np.ndarray) else a == b)
        if not equal:
            raise SystemExit(f"dataset_load: the training index differs from the baseline in {key}")
    if old["image_digest"] != new.image_digest:
        raise SystemExit("dataset_load: the image digests differ from the baseline")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", type=Path, default=Path("datasets/shards"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    root = args.shards
    ratios = {}
    for label, splits in (("all splits", None), ("train/val/test (training)", ["test", "train", "val"]),
                          ("sim test splits (evaluate)", ["test", "test_unseen_class", "test_unseen_instance"])):
        old_s, old = best_of(lambda: baseline_index(root, splits), args.repeats)
        new_s, new = best_of(lambda: load_shard_index(root, splits), args.repeats)
        same_index(old, new)
        ratios[label] = old_s / new_s
        print(f"training index, {label}: {len(new)} samples, baseline {old_s:.2f} s, LappDataset {new_s:.2f} s "
              f"({old_s / new_s:.1f}x)")

    def old_planning():
        scenes = baseline_scenes(root)
        return scenes, [baseline_image(root, sid) for sid, _ in scenes]

    def new_planning():
        scenes = scenes_from_shards(root)
        source = ProblemScenes(scenes, shard_dir=root)
        return scenes, [source.frame(sid).colour for sid, _ in scenes]

    old_s, (old_scenes, old_images) = best_of(old_planning, args.repeats)
    new_s, (new_scenes, new_images) = best_of(new_planning, args.repeats)
    if old_scenes != new_scenes or any(not np.array_equal(a, b) for a, b in zip(old_images, new_images)):
        raise SystemExit("dataset_load: planning's scenes or images differ from the baseline")
    print(f"planning scenes + first images: {len(new_scenes)} scenes, baseline {old_s:.2f} s, LappDataset "
          f"{new_s:.2f} s ({old_s / new_s:.1f}x)")
    print(f"ratio: {ratios['all splits']:.3f}")


if __name__ == "__main__":
    main()
