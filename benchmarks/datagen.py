"""Dataset generation throughput: sim_render scenes/s and build_shards samples/s.

Targets (issue "Dataset pipelines"): the paper's scale (5,000 scenes x ~40 states x ~10
prompts, about 2 M samples) in <= 20 minutes with 2 workers, i.e. >= 4.2 scenes/s overall;
build_shards >= 200,000 samples/s. Issue 12: the shards' bytes per image for colour, depth and
mask (mean over the dataset, per image size), with depth PNGs <= 60 KB at 224 x 224.

The baselines, run in the same command: the same scenes with one worker, so the printed
ratios are the parallel speed-ups. Time per phase of sim_render comes from the stage's own
summary. build_shards is timed in this process after its imports are loaded, so the rate is
the stage's work, not interpreter start-up; each worker count is built ``--repeat`` times and
the fastest run counts (the machine may be shared), and the outputs of all worker counts
must be byte-identical.

    python benchmarks/datagen.py [--scenes 100] [--workers 2]
    python benchmarks/datagen.py --shards-only --episodes datasets/sim_train datasets/sim_unseen_instance \
        datasets/sim_unseen_class
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

PAPER_SCENES = 5000
SHARDS_TARGET = 200_000
DEPTH_PNG_TARGET_BYTES = 60_000
"""At 224 x 224 (``DEPTH_PNG_TARGET_SIZE``)."""
DEPTH_PNG_TARGET_SIZE = (224, 224)


def render(out: Path, scenes: int, workers: int, start: int = 0) -> dict:
    from pipelines import sim_render

    code = sim_render.main(["--scenes", str(scenes), "--start", str(start), "--seed", "0", "--split", "train",
                            "--workers", str(workers), "--out", str(out)])
    if code != 0:
        raise SystemExit(f"sim_render failed with exit code {code}")
    # the folder's summary and this run's figures (timings: the run record)
    return {**json.loads((out / "sim_render.json").read_text()), **json.loads((out / "sim_render.run.json").read_text())}


def bench_render(tmp: Path, args: argparse.Namespace) -> Path:
    base = render(tmp / "one_worker", args.baseline_scenes, 1, start=10_000)
    run = render(tmp / "episodes", args.scenes, args.workers)
    one = base["scenes_per_second"]
    rate = run["scenes_per_second"]
    print(f"sim_render, 1 worker : {one:.2f} scenes/s ({args.baseline_scenes} scenes)")
    print(f"sim_render, {args.workers} workers: {rate:.2f} scenes/s ({args.scenes} scenes), "
          f"{rate / args.workers:.2f} per worker; speed-up {rate / one:.2f}x")
    print(f"  states touching an object: {100 * run['fraction_states_touching_an_object']:.1f}%")
    total = sum(run["seconds_by_phase"].values())
    print("  time by phase (worker seconds): " + ", ".join(
        f"{k} {100 * v / total:.0f}%" for k, v in sorted(run["seconds_by_phase"].items(), key=lambda kv: -kv[1])))
    minutes = PAPER_SCENES / rate / 60
    print(f"  projection, {PAPER_SCENES} scenes: {minutes:.1f} min (target <= 20 min: "
          f"{rate / 4.2:.2f}x of 4.2 scenes/s)")
    return tmp / "episodes"


def build_shards_once(episodes: list[Path], out: Path, workers: int) -> tuple[float, dict]:
    from pipelines import build_shards

    start = time.perf_counter()
    code = build_shards.main(["--episodes", *map(str, episodes), "--out", str(out), "--workers", str(workers)])
    seconds = time.perf_counter() - start
    if code != 0:
        raise SystemExit(f"build_shards failed with exit code {code}")
    return seconds, json.loads((out / "manifest.json").read_text())


def bytes_per_image(shards: Path) -> None:
    """Mean (and largest) stored bytes of colour, depth and mask per image, by image size."""
    from lapp_data.dataset import LappDataset

    images = LappDataset.open(shards).images(columns=["width", "height", "data", "depth", "segmentation"])
    sizes = list(zip(images.column("width").to_pylist(), images.column("height").to_pylist()))
    stored = {name: images.column(column).to_pylist()
              for name, column in (("colour", "data"), ("depth", "depth"), ("mask", "segmentation"))}
    for size in sorted(set(sizes)):
        lengths = {name: [len(v) for v, s in zip(values, sizes) if s == size and v is not None]
                   for name, values in stored.items()}
        mean = {name: sum(n) / len(n) if n else None for name, n in lengths.items()}
        print(f"  bytes per image at {size[0]} x {size[1]}: " + ", ".join(
            f"{name} {mean[name] / 1e3:.1f} KB (max {max(n) / 1e3:.1f}, {len(n)} images)" if n else f"{name} none"
            for name, n in lengths.items()))
        if size == DEPTH_PNG_TARGET_SIZE and mean["depth"] is not None:
            print(f"  depth PNG at {size[0]} x {size[1]}: mean {mean['depth'] / 1e3:.1f} KB, target <= "
                  f"{DEPTH_PNG_TARGET_BYTES / 1e3:.0f} KB: {'met' if mean['depth'] <= DEPTH_PNG_TARGET_BYTES else 'NOT met'}")


def bench_shards(tmp: Path, episodes: list[Path], workers: int, repeat: int) -> None:
    from lapp_sim.catalog import vocabulary

    vocabulary()  # load the catalog once, so neither timing pays for its import
    print(f"build_shards on {', '.join(map(str, episodes))} (best of {repeat}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores before)")
    rates, checksums = {}, {}
    for n in (1, workers):
        best = float("inf")
        for i in range(repeat):
            seconds, card = build_shards_once(episodes, tmp / f"shards_{n}_{i}", n)
            best = min(best, seconds)
            checksums.setdefault(n, [s["sha256"] for s in card["shards"]])
        samples = sum(card["counts"]["samples"].values())
        rates[n] = samples / best
        print(f"build_shards, {n} worker(s): {samples:,} samples in {best:.2f} s = {rates[n]:,.0f} samples/s "
              f"(target >= {SHARDS_TARGET:,}: {rates[n] / SHARDS_TARGET:.2f}x)")
    print(f"  speed-up {workers} workers vs 1: {rates[workers] / rates[1]:.2f}x; "
          f"outputs identical: {'yes' if checksums[1] == checksums[workers] else 'NO'}")
    bytes_per_image(tmp / f"shards_{workers}_0")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--baseline-scenes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--episodes", type=Path, nargs="+",
                        help="time build_shards on these episode folders instead of rendered ones")
    parser.add_argument("--shards-only", action="store_true", help="skip the sim_render benchmark (needs --episodes)")
    parser.add_argument("--repeat", type=int, default=3, help="build_shards runs per worker count; the fastest counts")
    args = parser.parse_args(argv)
    if args.shards_only and args.episodes is None:
        parser.error("--shards-only needs --episodes DIR (a directory of existing *.mcap episodes)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rendered = None if args.shards_only else bench_render(tmp, args)
        bench_shards(tmp, args.episodes or [rendered], args.workers, args.repeat)


if __name__ == "__main__":
    main()
