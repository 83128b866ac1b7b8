"""Distributed (DDP) training: the real CLI on 2 CPU processes (gloo), and the per-rank pieces.

``python -m lapp_model fit --trainer.strategy ddp --trainer.devices 2`` is what a user runs, so
the end-to-end test runs exactly that in a subprocess (Lightning's ``ddp`` launcher starts the
second rank by re-running the command line, which from inside pytest would be pytest itself).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from tests.support.paths import ROOT
from tests.support.trained_models import TINY_RGBD

TRAIN_SPLITS = ["train", "test"]
CONTEXTS_PER_BATCH = 2  # with contexts_per_image 2: one image a batch


def _config(shards: Path, out: Path, **trainer) -> Path:
    """The default profile (RGB-D, DVCLive, best/last checkpoints) with a tiny network, on ``shards``."""
    config = yaml.safe_load((ROOT / "configs/laco_rgbd_quick.yaml").read_text())
    config["model"]["rgbd_network"] = {**config["model"]["rgbd_network"], **TINY_RGBD}
    config["trainer"].update(default_root_dir=str(out), max_steps=3, val_check_interval=3, **trainer)
    config["trainer"]["logger"]["init_args"]["dir"] = str(out / "dvclive")
    config["trainer"]["callbacks"][1]["init_args"]["dirpath"] = str(out / "ck")
    config["data"].update(shards=str(shards), train_splits=TRAIN_SPLITS, contexts_per_batch=CONTEXTS_PER_BATCH,
                          states_per_context=8, feature_cache_dir=str(out / "cache"))
    path = out / "config.yaml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config))
    return path


def _single_process_epoch(shards: Path) -> tuple[list[list[list[int]]], list[list[int]]]:
    """Epoch 0's training batches and the validation contexts as one process draws them, as
    (image, prompt) pairs."""
    from lapp_model.training.datamodule import LacoDataModule

    dm = LacoDataModule(str(shards), train_splits=TRAIN_SPLITS, contexts_per_batch=CONTEXTS_PER_BATCH,
                        contexts_per_image=2, max_val_samples=5000)
    dm.setup("fit")

    def pairs(contexts, ids) -> list[list[int]]:
        first = contexts.rows[contexts.bounds[:-1]]
        return [[int(dm.index.sample_image[first[c]]), int(dm.index.sample_prompt[first[c]])] for c in ids]

    train = dm.train_dataloader()
    val = dm.val_dataloader()
    return ([pairs(train.dataset, batch) for batch in train.batch_sampler],
            pairs(val.dataset, range(len(val.dataset))))


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_sees_each_sample_once_and_exports(rgbd_shards, tmp_path):
    from lapp_model import load
    from lapp_model.__main__ import cli_main, main
    from lapp_model.inputs.point_bank import index_frame
    from lapp_model.inputs.shard_index import load_shard_index

    out = tmp_path / "run"
    config = _config(rgbd_shards, out, strategy="ddp", devices=2)
    text = yaml.safe_load(config.read_text())
    text["trainer"]["callbacks"].append({"class_path": "tests.support.ddp_probe.SeenBatches",
                                         "init_args": {"out": str(out / "seen")}})
    config.write_text(yaml.safe_dump(text))
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    env.update(PYTHONPATH=f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}", TQDM_DISABLE="1", HF_HUB_OFFLINE="1",
               DVC_NO_ANALYTICS="1")
    run = subprocess.run([sys.executable, "-m", "lapp_model", "fit", "-c", str(config)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    ranks = [json.loads((out / "seen" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    # Lightning's launcher gives each of N ranks cores // N torch threads (unless OMP_NUM_THREADS is set)
    assert all(r["threads"] == max(1, len(os.sched_getaffinity(0)) // 2) for r in ranks)
    assert ranks[0]["weights"] == ranks[1]["weights"], "DDP keeps the ranks' replicas equal"

    # every training batch of the epoch on exactly one rank: rank r takes batches r, r + 2, ...
    epoch, val_contexts = _single_process_epoch(rgbd_shards)
    assert len(epoch) == 6 and all(len(r["train"]) == 3 for r in ranks)
    assert ranks[0]["train"] == epoch[0::2] and ranks[1]["train"] == epoch[1::2]
    images = [pair[0] for r in ranks for batch in r["train"] for pair in batch]
    assert sorted(set(images)) == sorted({pair[0] for batch in epoch for pair in batch})
    assert len(images) == 2 * len(set(images)), "each image of the epoch once (two prompts of it)"

    # validation: each context scored once across the ranks, and one metric for all of them
    scored = [tuple(c[:2]) for r in ranks for c in r["val"]]
    assert sorted(scored) == sorted(map(tuple, val_contexts)) and len(set(scored)) == len(scored)
    assert ranks[0]["val"] and ranks[1]["val"]
    assert ranks[0]["metrics"] == ranks[1]["metrics"] and "val/loss" in ranks[0]["metrics"]

    # the sharded validation scores what one process scores on the same weights
    checkpoints = out / "ck"
    single = cli_main(["validate", "-c", str(_config(rgbd_shards, tmp_path / "single")), "--trainer.logger",
                       "false", "--data.feature_cache_dir", str(out / "cache"),
                       "--ckpt_path", str(checkpoints / "last.ckpt")])
    for key, value in ranks[0]["metrics"].items():
        assert float(single.trainer.callback_metrics[key]) == pytest.approx(value, rel=1e-4, abs=1e-6), key

    # rank 0 wrote the checkpoints and the caches once: no other rank's temporary files are left
    assert {p.name for p in checkpoints.iterdir()} == {"best.ckpt", "last.ckpt", "config.yaml"}
    cached = sorted(p.relative_to(out / "cache").parent.name for p in (out / "cache").rglob("*") if p.is_file())
    assert len(cached) == 2 and "points" in cached, cached
    assert (out / "dvclive" / "metrics.json").is_file()
    assert main(["export", "--ckpt", str(checkpoints / "best.ckpt"), "--out", str(tmp_path / "model")]) == 0
    model = load(tmp_path / "model")
    exported = json.loads((tmp_path / "model" / "config.json").read_text())
    assert exported["trained_steps"] == 3
    assert exported["metrics"]["validation"]["val/loss"] == pytest.approx(ranks[0]["metrics"]["val/loss"])
    frame = index_frame(load_shard_index(rgbd_shards), 0)
    p = model.condition(frame, "you may touch the mug").prob(np.zeros((4, 7), np.float32))
    assert p.shape == (4,) and torch.isfinite(torch.as_tensor(p)).all()


# -- the per-rank pieces --------------------------------------------------------------------------
def _shards_of(make, world: int, even: bool) -> list[list]:
    """Each rank's items of one pass, every rank with its own sampler built from the same seed."""
    from lapp_model.training.samplers import RankShard

    return [list(RankShard(make(), rank, world, even)) for rank in range(world)]


def test_rank_shards_split_one_pass_of_each_sampler_between_the_ranks():
    from torch.utils.data import RandomSampler, SequentialSampler, WeightedRandomSampler

    from lapp_model.training.samplers import ImageGroupedBatches, RankShard

    image_of_context = np.repeat(np.arange(23), 3)
    split_of_context = np.where(image_of_context < 20, "a", "b")
    makers = {
        "image groups": lambda: ImageGroupedBatches(image_of_context, 4, 2, seed=3),
        "split weights": lambda: ImageGroupedBatches(image_of_context, 4, 1, seed=3, split_of_context=split_of_context,
                                                     split_weights={"a": 1.0, "b": 1.0}),
        "shuffled contexts": lambda: RandomSampler(range(69), generator=torch.Generator().manual_seed(3)),
        "weighted samples": lambda: WeightedRandomSampler(torch.rand(69, generator=torch.Generator().manual_seed(1)),
                                                          69, generator=torch.Generator().manual_seed(3)),
    }
    for name, make in makers.items():
        one = list(make())
        for world in (2, 3):
            shards = _shards_of(make, world, even=True)
            per_rank = len(one) // world
            assert all(len(s) == per_rank == len(RankShard(make(), r, world, True)) for r, s in enumerate(shards)), name
            for rank, shard in enumerate(shards):
                assert shard == one[rank::world][:per_rank], name
            # together: the pass without its last len % world items, each once
            merged = [item for step in zip(*shards) for item in step]
            assert merged == one[:per_rank * world], name
    # each rank's sampler moves on to the next epoch's pass with the others'
    ranks, alone = [ImageGroupedBatches(image_of_context, 4, 2, seed=3) for _ in range(2)], ImageGroupedBatches(
        image_of_context, 4, 2, seed=3)
    passes = []
    for _ in range(2):
        one, shards = list(alone), [list(RankShard(s, r, 2, True)) for r, s in enumerate(ranks)]
        assert [b for step in zip(*shards) for b in step] == one[:2 * (len(one) // 2)]
        passes.append(one)
    assert passes[0] != passes[1]
    # evaluation: every item once, uneven counts allowed
    shards = _shards_of(lambda: SequentialSampler(range(7)), 3, even=False)
    assert shards == [[0, 3, 6], [1, 4], [2, 5]]
    # a pass shorter than the ranks: one item each, so that no rank waits for the others' step
    assert _shards_of(lambda: [[0, 1]], 2, even=True) == [[[0, 1]], [[0, 1]]]
    with pytest.raises(ValueError, match="rank 2 outside"):
        RankShard([], 2, 2, True)


def _as_rank(dm, rank: int, world: int, use_distributed_sampler: bool = False):
    """``dm`` as the DataModule of rank ``rank`` of ``world`` (the attributes it reads of a Trainer)."""
    dm.trainer = SimpleNamespace(global_rank=rank, world_size=world, lightning_module=None,
                                 _accelerator_connector=SimpleNamespace(use_distributed_sampler=use_distributed_sampler))
    return dm


def _ids(batch: dict) -> list[int]:
    """A batch's items: sample rows, or contexts as image * 1000 + prompt."""
    return (batch["row"] if "row" in batch else batch["image"] * 1000 + batch["prompt"]).tolist()


@pytest.mark.slow
def test_every_loader_of_the_data_module_is_sharded_by_rank(rgbd_shards):
    from lapp_model.training.datamodule import DataConfigError, LacoDataModule

    for data in ({}, {"contexts_per_batch": 3}, {"contexts_per_batch": 2, "contexts_per_image": 2}):
        seen = []
        for rank in (None, 0, 1):
            dm = LacoDataModule(str(rgbd_shards), train_splits=TRAIN_SPLITS, max_val_samples=None, batch_size=8,
                                **data)
            dm.setup("fit")
            dm.rgbd = True  # batches of indices, no pixels (as an RGB-D model's setup makes them)
            if rank is not None:
                _as_rank(dm, rank, 2)
            seen.append({name: [_ids(b) for b in loader()] for name, loader in
                         (("train", dm.train_dataloader), ("val", dm.val_dataloader), ("test", dm.test_dataloader))})
        alone, ranks = seen[0], seen[1:]
        assert len(ranks[0]["train"]) == len(ranks[1]["train"]) == len(alone["train"]) // 2, data
        for name in ("train", "val", "test"):
            ids = [i for r in ranks for batch in r[name] for i in batch]
            every = [i for batch in alone[name] for i in batch]
            if name != "train":  # evaluation: every item once
                assert sorted(ids) == sorted(every), (data, name)
            elif data:  # whole contexts: none twice (per sample they are drawn with replacement)
                assert len(ids) == len(set(ids)) and set(ids) <= set(every), data
    with pytest.raises(DataConfigError, match="trainer.use_distributed_sampler is true"):
        _as_rank(LacoDataModule(str(rgbd_shards)), 0, 2, use_distributed_sampler=True).setup("fit")


def _fill_cache(rank: int, shards: str, cache: str, init: str, calls: str) -> None:
    """One rank of a gloo group asking for a missing point bank, with the forked pool on."""
    import time

    import torch.distributed as dist

    from lapp_model.inputs import point_bank
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.network import XARM7_CHAIN
    from lapp_model.rgbd.scene_points import ScenePointsConfig

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    compute = point_bank._compute

    def slow_compute(*args):
        Path(calls, f"rank{rank}").touch()
        time.sleep(1.0)  # long enough that both ranks find the file missing
        return compute(*args)

    point_bank._compute, point_bank.POOL_MIN_IMAGES = slow_compute, 0
    index = load_shard_index(shards)
    dist.barrier()
    bank = point_bank.PointBank.build(index, XARM7_CHAIN, ScenePointsConfig(), Path(cache), workers=2)
    Path(calls, f"xyz{rank}").write_bytes(bank.xyz.numpy().tobytes())
    dist.barrier()
    dist.destroy_process_group()


@pytest.mark.slow
def test_ranks_missing_one_cache_file_compute_it_once_with_the_pool(rgbd_shards, tmp_path):
    """The ranks of a run share the point bank (and the frozen features: the same ``cached_tensors``):
    one computes it, in its forked pool inside a gloo rank, and the other waits and reads it."""
    from lapp_model.inputs.point_bank import PointBank
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.network import XARM7_CHAIN
    from lapp_model.rgbd.scene_points import ScenePointsConfig

    calls = tmp_path / "calls"
    calls.mkdir()
    torch.multiprocessing.start_processes(_fill_cache, nprocs=2, start_method="fork", args=(
        str(rgbd_shards), str(tmp_path / "cache"), f"file://{tmp_path / 'rendezvous'}", str(calls)))
    assert sorted(p.name for p in calls.iterdir() if p.name.startswith("rank")) in (["rank0"], ["rank1"])
    assert (calls / "xyz0").read_bytes() == (calls / "xyz1").read_bytes()
    alone = PointBank.build(load_shard_index(rgbd_shards), XARM7_CHAIN, ScenePointsConfig(), tmp_path / "alone",
                            workers=1)
    assert alone.xyz.numpy().tobytes() == (calls / "xyz0").read_bytes(), "the pool computes what one process does"
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [next((tmp_path / "alone").iterdir()).name]


def test_summed_confusion_counts_give_the_metrics_of_the_whole_set():
    from lapp_model.core.metrics import binary_metrics, confusion_counts, grouped_metrics, metrics_from_counts

    rng = np.random.default_rng(0)
    pred, target, groups = rng.random(500) < 0.3, rng.random(500) < 0.2, rng.integers(0, 4, 500)
    halves = [confusion_counts(pred[s], target[s], groups[s], 5) for s in (slice(0, 200), slice(200, None))]
    summed = halves[0] + halves[1]
    for g, m in grouped_metrics(pred, target, groups).items():
        assert metrics_from_counts(summed[int(g)]) == m
    assert metrics_from_counts(summed[4])["n"] == 0
    assert metrics_from_counts(summed.sum(axis=0)) == binary_metrics(pred, target)
