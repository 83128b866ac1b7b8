"""``planning.plan`` from a loaded model, per frame: the median time and each part's share.

Target (issue 27): ``planning.plan`` (conditioning, the grounding report, IK, LAPP-TrajOpt, TOPP-RA with its
checks) median <= 1.0 s per frame on 2 cores, on the paper's real-robot case as ``plan_frames`` poses it:
held-out proxy-real recordings read by ``RecordingFrame`` (the rig's camera pose), a reach problem per
recording posed in its true scene, the prompt in a user's words, a tool-tip position goal, the model
already loaded (``lapp_model.load`` once, as a user's script or a server would).

Two baselines in the same process, on the same frames and problems:

- **unbatched**: the same ``planning.plan`` with LACO's predictor answering one state per network call
  (``chunk_size=1``), where the shipped code hands TrajOpt's every constrained state of an iteration to the
  network in one batch; ``ratio`` = its median / the batched median;
- **cold**: the first call of the process (torch's first forward passes, the text encoder's first phrase),
  beside the warm median.

    python -m benchmarks.plan_frame [--model models/laco_finetune] [--recordings datasets/proxy_real] \\
        [--rig configs/rigs/xarm7_d435_table.yaml] [--frames 10] [--repeats 2] [--out outputs/benchmarks/plan_frame.json]

Without ``--recordings`` (or when the folder is absent) it writes a few proxy recordings of the default rig
to a temporary folder with ``make_proxy_real``; without a model folder (``models/laco_finetune``, else
``models/laco_rgbd_quick``) it exports a random-weight RGB-D model (its times are LACO's cost, its plans
not a trained model's). Prints a table of the parts, the load average, and last ``ratio: X``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.real_labels import load_labels
from lapp_sim.rig import load_rig
from planning import scene_plan
from planning.frame_problems import TASK, position_goal, user_prompt
from planning.frame_sources import EpisodeFrame, RecordingFrame
from planning.plan_frames import capture_joints, held_out_recordings, true_scene
from planning.problems import ProblemGenerator
from planning.scene_plan import PlanSettings, plan
from planning.scenes import ProblemScenes

DEFAULT_RIG = Path("configs/rigs/xarm7_d435_table.yaml")
MODELS = (Path("models/laco_finetune"), Path("models/laco_rgbd_quick"))
PARTS = (("condition_s", "conditioning"), ("grounding_s", "grounding report"), ("goal_s", "IK"),
         ("plan_s", "TrajOpt"), ("timing_s", "TOPP-RA + checks"))
TARGET_S = 1.0


def random_rgbd_model(out: Path) -> Path:
    """A random-weight RGB-D LACO of the quick profile's network size (configs/laco_rgbd_quick.yaml)."""
    import torch
    import yaml

    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    network = yaml.safe_load(Path("configs/laco_rgbd_quick.yaml").read_text())["model"]["rgbd_network"]
    torch.manual_seed(0)
    cfg = RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
                         network=RgbdNetworkConfig(**{k: tuple(v) if isinstance(v, list) else v
                                                      for k, v in network.items()}))
    return export_model(RgbdLacoModel(cfg), out)


def proxy_recordings(out: Path, scenes: int) -> Path:
    from pipelines import make_proxy_real  # the stage itself: the recordings make run plans

    assert make_proxy_real.main(["--rig", str(DEFAULT_RIG), "--scenes", str(scenes), "--test-scenes", str(scenes),
                                 "--frames-per-scene", "1", "--states-per-scene", "8", "--format", "db3",
                                 "--out", str(out)]) == 0
    return out


def cases(recordings: Path, rig: Path, n: int) -> list[tuple]:
    """(frame, prompt, position goal, start) of problem 0 of the first ``n`` held-out recordings."""
    rig_config = load_rig(rig)
    out = []
    for held in held_out_recordings(recordings, n):
        spec = true_scene(held)
        joints = capture_joints(held.labels, load_labels(held.labels))
        frame = RecordingFrame(held.recording, 0, rig_config, joints=joints).read().frame
        problem = ProblemGenerator(TASK, 0, ProblemScenes([(held.name, spec)])).problem(0)
        out.append((frame, user_prompt(problem.prompt), position_goal(problem), problem.start))
    return out


def episode_cases(episodes: Path, n: int) -> list[tuple]:
    """(frame, prompt, position goal, start) of problem 0 in each of the first ``n`` episodes (by name) of a
    folder of simulated held-out scenes (``datasets/sim_unseen_instance``): frames whose names a model trained
    on the simulated catalog knows."""
    out = []
    for path in sorted(Path(episodes).glob("*.mcap"))[:n]:
        sourced = EpisodeFrame(path, 0).read()
        problem = ProblemGenerator(TASK, 0, ProblemScenes([(path.stem, sourced.scene)])).problem(0)
        out.append((sourced.frame, user_prompt(problem.prompt), position_goal(problem), problem.start))
    return out


def run_all(model, frames: list[tuple], settings: PlanSettings) -> list[dict]:
    rows = []
    for frame, prompt, goal, start in frames:
        t0 = time.perf_counter()
        result = plan(frame, prompt, goal, model, start=start, settings=settings)
        rows.append(dict(result.timings, wall_s=time.perf_counter() - t0, status=result.status))
    return rows


def unbatched(fn):
    """``LacoCollision.from_model`` with a predictor of one state per network call."""
    original = scene_plan.LacoCollision.from_model

    def one_state(model, frame, prompt, **kwargs):
        return original(model, frame, prompt, chunk_size=1, **kwargs)

    scene_plan.LacoCollision.from_model = one_state
    try:
        return fn()
    finally:
        scene_plan.LacoCollision.from_model = original


def summary(rows: list[dict]) -> dict:
    with_path = [r["wall_s"] for r in rows if r["status"] == "ok"]
    wall = np.array([r["wall_s"] for r in rows])
    parts = {key: float(np.median([r.get(key, 0.0) for r in rows])) for key, _ in PARTS}
    total = float(np.median(wall))
    return dict(median_s=total, p90_s=float(np.quantile(wall, 0.9)), n=len(rows), median_parts_s=parts,
                share={key: float(np.sum([r.get(key, 0.0) for r in rows]) / wall.sum()) for key, _ in PARTS},
                ok=sum(r["status"] == "ok" for r in rows),
                median_ok_s=float(np.median(with_path)) if with_path else None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.plan_frame", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--recordings", type=Path, default=Path("datasets/proxy_real"))
    p.add_argument("--rig", type=Path, default=DEFAULT_RIG)
    p.add_argument("--episodes", type=Path, default=None,
                   help="plan on these simulated held-out episodes instead of --recordings (a model trained on "
                        "the simulated catalog, models/laco_rgbd_quick, knows their names)")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2, help="batched passes over the frames (the median over all)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (plan_eval's default: 1)")
    p.add_argument("--threshold", type=float, default=None,
                   help="LACO's threshold (default plan_eval's 0.03; 0.6 with the random model, which calls every "
                        "state about 0.5 and would stop every plan at its start)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    from lapp_model import load  # torch

    report: dict = {"load_average_before": os.getloadavg(), "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = args.model or next((m for m in MODELS if m.is_dir()), None)
        random = model_dir is None
        if random:
            model_dir = random_rgbd_model(Path(tmp) / "model")
            print(f"no trained model: a random-weight RGB-D model of the quick profile's size ({model_dir})")
        recordings = args.recordings
        if args.episodes is None and not recordings.is_dir():
            recordings = proxy_recordings(Path(tmp) / "proxy_real", min(args.frames, 4))
            print(f"no {args.recordings}: {min(args.frames, 4)} proxy recordings made in {recordings}")
        threshold = args.threshold or (0.6 if random else PlanSettings().laco_threshold)
        settings = PlanSettings(torch_threads=args.threads, laco_threshold=threshold)
        t0 = time.perf_counter()
        model = load(model_dir)
        load_s = time.perf_counter() - t0
        frames = (episode_cases(args.episodes, args.frames) if args.episodes is not None
                  else cases(recordings, args.rig, args.frames))
        cold = run_all(model, frames[:1], settings)[0]
        batched = [row for _ in range(args.repeats) for row in run_all(model, frames, settings)]
        single = unbatched(partial(run_all, model, frames, settings))
    report.update(model=str(model_dir), random_model=random, laco_threshold=threshold,
                  frames_from=str(args.episodes or args.recordings), frames=len(frames), load_s=load_s,
                  cold_first_call_s=cold["wall_s"], batched=summary(batched), unbatched=summary(single),
                  load_average_after=os.getloadavg())
    b, u = report["batched"], report["unbatched"]
    report["ratio"] = u["median_s"] / b["median_s"]
    print(f"model {model_dir} (loaded in {load_s:.2f} s), {len(frames)} frames x {args.repeats}, "
          f"torch threads {args.threads}, LACO threshold {threshold:g}")
    print("| part | batched median (s) | share | unbatched median (s) | share |")
    print("|---|---|---|---|---|")
    for key, name in PARTS:
        print(f"| {name} | {b['median_parts_s'][key]:.3f} | {b['share'][key]:.0%} | {u['median_parts_s'][key]:.3f} | "
              f"{u['share'][key]:.0%} |")
    print(f"| **planning.plan per frame** | **{b['median_s']:.3f}** (p90 {b['p90_s']:.3f}) | | {u['median_s']:.3f} | |")
    print(f"plans ok: batched {b['ok']}/{b['n']} (median of those {b['median_ok_s'] or float('nan'):.3f} s), "
          f"unbatched {u['ok']}/{u['n']}; cold first call {cold['wall_s']:.3f} s")
    print(f"target: median <= {TARGET_S} s per frame: {'met' if b['median_s'] <= TARGET_S else 'NOT met'}")
    print(f"load average {report['load_average_before'][0]:.2f} before, {report['load_average_after'][0]:.2f} after, "
          f"on {report['cpus']} cores")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"ratio: {report['ratio']:.2f} (unbatched / batched median per frame)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
