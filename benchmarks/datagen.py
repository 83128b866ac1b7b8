"""Dataset generation throughput: sim_render scenes/s and build_shards samples/s.

Targets (issue "Dataset pipelines"): the paper's scale (5,000 scenes x ~40 states x ~10
prompts, about 2 M samples) in <= 20 minutes with 2 workers, i.e. >= 4.2 scenes/s overall;
build_shards >= 200,000 samples/s.

The baseline, run in the same command: the same scenes with one worker, so the printed
ratio is the parallel speed-up. Time per phase comes from the stage's own summary.

    python benchmarks/datagen.py [--scenes 100] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

PAPER_SCENES = 5000


def render(out: Path, scenes: int, workers: int, start: int = 0) -> dict:
    from pipelines import sim_render

    code = sim_render.main(["--scenes", str(scenes), "--start", str(start), "--seed", "0", "--split", "train",
                            "--workers", str(workers), "--out", str(out)])
    if code != 0:
        raise SystemExit(f"sim_render failed with exit code {code}")
    return json.loads((out / "sim_render.json").read_text())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--baseline-scenes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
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

        from pipelines import build_shards

        for workers in (1, args.workers):
            out = tmp / f"shards_{workers}"
            start = time.perf_counter()
            build_shards.main(["--episodes", str(tmp / "episodes"), "--out", str(out), "--workers", str(workers)])
            seconds = time.perf_counter() - start
            card = json.loads((out / "manifest.json").read_text())
            samples = sum(card["counts"]["samples"].values())
            print(f"build_shards, {workers} worker(s): {samples:,} samples in {seconds:.2f} s = "
                  f"{samples / seconds:,.0f} samples/s (target >= 200,000: {samples / seconds / 2e5:.2f}x)")


if __name__ == "__main__":
    main()
