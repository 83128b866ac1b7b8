"""Small datasets: episodes with ground-truth labels, the shards build_shards makes of them, and
hand-written dataset folders for the readers of scenes and images."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from lapp_data.episode import Contacts, EpisodeImage, EpisodeWriter
from lapp_data.files import sha256_file, write_json_atomic
from lapp_data.manifest import MANIFEST
from lapp_data.scene import SceneSpec
from lapp_data.shard_schema import SCHEMAS
from lapp_data.shards import DatasetStats, ShardConfig, image_columns, manifest
from lapp_sim.catalog import vocabulary
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from pipelines import build_shards
from tests.support.scenes import random_configs


VOCAB = vocabulary()


def _png() -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), 120, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def write_test_episodes(out: Path, n: int, split: str = "train", category_split: str = "train",
                        held_out_instances: bool = False, seed: int = 0) -> list[Path]:
    """Small real episodes: sampled scenes, random configurations, ground-truth labels."""
    sampler = SceneSampler(SamplerConfig(category_split=category_split, held_out_instances=held_out_instances,
                                         split_name=split))
    paths = []
    for i in range(n):
        spec = sampler.sample(seed * 1000 + i)
        q = random_configs(30, seed=i)
        with World(spec) as world:
            labels = world.query(q)
        path = out / f"{split}-{seed}-{i:03d}.mcap"
        with EpisodeWriter(path, spec, {"version": "test", "stage": "test", "config_hash": "0"}) as writer:
            writer.write_image(_png(), "png")
            for row in range(len(q)):
                writer.write_state(q[row], Contacts(tuple(bool(v) for v in labels.object_collision[row]),
                                                    tuple(float(v) for v in labels.object_distance[row]),
                                                    bool(labels.table_collision[row]),
                                                    float(labels.table_distance[row])))
        paths.append(path)
    return paths


def build_test_dataset(root: Path, n_train: int, n_unseen_class: int, scenes_per_shard: int) -> Path:
    """``root/shards`` built by build_shards from small train-render and held-out-class episodes."""
    write_test_episodes(root / "sim_train", n_train)
    write_test_episodes(root / "sim_unseen_class", n_unseen_class, split="unseen_class", category_split="held_out",
                        seed=1)
    config = root / "shards.yaml"
    config.write_text(f"scenes_per_shard: {scenes_per_shard}\n")
    out = root / "shards"
    assert build_shards.main(["--episodes", str(root / "sim_train"), str(root / "sim_unseen_class"),
                              "--out", str(out), "--config", str(config)]) == 0
    return out


def write_dataset(folder: Path, scenes: Sequence[tuple[str, str, SceneSpec]],
                  images: dict[str, bytes] | None = None) -> Path:
    """A small well-formed dataset folder: the given (scene id, dataset split, spec) and one
    image per scene in ``images``, no states or samples, and a manifest that lists its shards.

    For readers of scenes and images (planning); the splits are taken as given, so a test can
    place a scene in any split (``pipelines.validate`` would recompute them).
    """
    folder.mkdir(parents=True, exist_ok=True)
    images = images or {}
    specs = [spec for _, _, spec in scenes]
    tables = {
        "scenes": pa.table({
            "scene_id": [sid for sid, _, _ in scenes], "split": [split for _, split, _ in scenes],
            "source": [s.source for s in specs], "seed": [s.seed for s in specs],
            "n_objects": [len(s.objects) for s in specs], "categories": [list(s.categories) for s in specs],
            "colours": [[o.colour for o in s.objects] for s in specs],
            "instances": [[o.instance for o in s.objects] for s in specs], "scene_json": [s.to_json() for s in specs],
            "episode": [f"test/{sid}.mcap" for sid, _, _ in scenes], "episode_sha256": ["0" * 64] * len(scenes)},
            schema=SCHEMAS["scenes"]),
        "images": _images_table(images, {sid: spec for sid, _, spec in scenes}),
        "states": SCHEMAS["states"].empty_table(),
        "samples": SCHEMAS["samples"].empty_table(),
    }
    entries = []
    for name, table in tables.items():
        path = folder / f"{name}-00000.parquet"
        pq.write_table(table, path)
        entries.append({"table": name, "path": path.name, "rows": table.num_rows, "sha256": sha256_file(path)})
    card = manifest(ShardConfig(), DatasetStats(), entries, {}, {"stage": "test"}, [])
    write_json_atomic(folder / MANIFEST, card)
    return folder


def _images_table(images: dict[str, bytes], specs: dict[str, SceneSpec]) -> pa.Table:
    """One colour frame per scene, with the scene camera and no depth, segmentation or capture joints."""
    columns = {name: [] for name in SCHEMAS["images"].names}
    for sid, data in images.items():
        rows = image_columns([EpisodeImage(0, 0, "png", data, specs[sid].camera)], sid, camera_pose_known=True)
        for name, values in rows.items():
            columns[name] += values
    return pa.table(columns, schema=SCHEMAS["images"])


def build_colour_shards(root: Path) -> Path:
    """``root/shards``: 10 train-render and 2 held-out-class colour-only episodes (no depth, no masks),
    default shard config; the tiny dataset the RGB model tests train and evaluate on."""
    write_test_episodes(root / "train", 10)
    write_test_episodes(root / "unseen", 2, split="unseen_class", category_split="held_out", seed=1)
    assert build_shards.main(["--episodes", str(root / "train"), str(root / "unseen"), "--out",
                              str(root / "shards")]) == 0
    return root / "shards"
