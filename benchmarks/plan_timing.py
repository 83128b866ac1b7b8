"""Planning benchmark: success per task and planner, and LACO planning time against one state per call.

Targets (issue "planning"):

1. Ground truth ("Built-In Collision"): LAPP-TrajOpt success >= 95% on the reach tasks (the
   wrong-prompt control ``reach_1lang_wrong`` included) and >= 90% on push, over >= 30 problems each;
   RRTConnect beside it. The table gives each row's violation rate and, for the control, the share
   of plans accepted through the forbidden blocking object (issue 13: <= 10 % with LACO).
2. LACO (``--model DIR``, default ``models/laco_rgb_quick`` if it exists, else a random-weights model with
   small scratch encoders exported to a temporary directory): LAPP-TrajOpt success per task beside the
   paper's 7/10, 8/10, 9/10 and the ground-truth run, on the same problems.
3. Time: median LAPP-TrajOpt planning time per reach problem <= 1 s with the paper-size network
   (``LacoNetworkConfig()``: D=768, 4 layers, 16 heads, state MLP 4096 x 3; random weights) in
   ``context_cached`` mode, conditioned directly on random tokens (197 x 768 image, 77 x 512 text with
   8 real), every TrajOpt iteration's states in one batched call; and the ratio against one state per
   call (the same cached predictor with ``chunk_size=1``), measured side by side on the same problems.

   Two workloads: ``laco`` plans with the random network itself (its output is nearly constant, so
   TrajOpt stops after a couple of iterations: a floor); ``paced`` takes constraint values and
   gradients from the ground truth (one row per state, like LACO: ``d_safe`` minus the distance to
   the closest forbidden body) so the optimiser runs its real iteration counts, and calls the
   paper-size network on the same batch at every evaluation, paying LACO's full cost: the planning
   time a trained LACO would take. Both modes of a workload make the same iterations.

    python -m benchmarks.plan_timing [--problems 30] [--timing-problems 8] [--repeats 2] [--workers 2] \\
        [--model DIR] [--out outputs/benchmarks/planning.json]

Prints the success table, the timing table and, last, ``ratio: X`` = median planning time with one
state per call / median planning time batched (paced workload).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

from planning.collision import ConstraintValues, GroundTruthCollision, GroundTruthConfig, LacoCollision
from planning.problems import TASKS, ProblemGenerator
from planning.results import success_table, summarise
from planning.robot import RobotModel
from planning.run_config import RunConfig
from planning.runner import run_matrix
from planning.trajopt import TrajOpt

IMAGE_TOKENS, IMAGE_DIM = 197, 768
TEXT_TOKENS, TEXT_DIM, TEXT_VALID = 77, 512, 8


def random_model(out: Path) -> Path:
    """A LACO model with random weights (scratch encoders, the quick profile's network sizes)."""
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec  # torch
    from lapp_model.export import export_model
    from lapp_model.rgb.model import LacoConfig, LacoModel
    from lapp_model.rgb.network import LacoNetworkConfig

    cfg = LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=112, patch_size=16, width=128, layers=2, heads=4),
        text_encoder=TextEncoderSpec(kind="scratch", context_length=32, width=128, layers=2, heads=4),
        network=LacoNetworkConfig(d_model=256, n_layers=2, n_heads=8, state_hidden=(512, 512),
                                  head_hidden=(256, 128)))
    return export_model(LacoModel(cfg), out)


class PacedLaco:
    """Ground-truth constraint rows (one per state, like LACO), plus LACO's cost: every evaluation also
    runs the given predictor's ``prob_and_grad`` on the same batch."""

    name = "paced"
    n_constraints = 1

    def __init__(self, gt: GroundTruthCollision, predictor):
        self.gt, self.predictor = gt, predictor
        self.calls = 0
        self.network_time = 0.0

    def constraints(self, q) -> ConstraintValues:
        self.calls += 1
        t0 = time.perf_counter()
        self.predictor.prob_and_grad(np.asarray(q))
        self.network_time += time.perf_counter() - t0
        cv = self.gt.constraints(q)  # rows="bodies": one row per forbidden body
        i = cv.value.argmax(axis=1)
        rows = np.arange(len(i))
        return ConstraintValues(value=cv.value[rows, i][:, None], grad=cv.grad[rows, i][:, None, :])

    def prob(self, q):  # pragma: no cover - not used by TrajOpt
        return self.gt.prob(q)

    def prob_and_grad(self, q):  # pragma: no cover
        return self.gt.prob_and_grad(q)

    def collides(self, q):  # pragma: no cover
        return self.gt.collides(q)


def paper_predictors(threads: int):
    import torch

    from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = LacoNetwork(LacoNetworkConfig()).eval()
    assert net.cfg.attention == "context_cached"
    g = torch.Generator().manual_seed(1)
    image = torch.randn(IMAGE_TOKENS, IMAGE_DIM, generator=g)
    text = torch.randn(TEXT_TOKENS, TEXT_DIM, generator=g)
    mask = torch.zeros(TEXT_TOKENS, dtype=torch.bool)
    mask[:TEXT_VALID] = True
    t0 = time.perf_counter()
    batched = net.condition(image, text, mask)
    condition_time = time.perf_counter() - t0
    single = net.condition(image, text, mask, chunk_size=1)
    n_params = sum(p.numel() for p in net.parameters())
    return net, (image, text, mask), batched, single, condition_time, n_params


def full_one_state_rate(net, tokens, states: int = 2) -> float:
    """States/s of a ``full``-attention copy queried one state per call (with gradients)."""
    import copy
    from dataclasses import replace

    from lapp_model.rgb.network import LacoNetwork

    full = LacoNetwork(replace(net.cfg, attention="full")).eval()
    full.load_state_dict(copy.deepcopy(net.state_dict()))
    pred = full.condition(*tokens, chunk_size=1)
    q = np.zeros((states, 7))
    pred.prob_and_grad(q[:1])
    t0 = time.perf_counter()
    pred.prob_and_grad(q)
    return states / (time.perf_counter() - t0)


def timing(n_problems: int, threads: int, seed: int, repeats: int = 2) -> dict:
    net, tokens, batched, single, condition_time, n_params = paper_predictors(threads)
    problems = []
    for k in range(n_problems):
        task = ("reach_nolang", "reach_1lang")[k % 2]
        problems.append(ProblemGenerator(task, seed=seed).problem(k // 2))
    out = {"laco": {"batched": [], "single": [], "evaluations": []},
           "paced": {"batched": [], "single": [], "evaluations": [], "network_share": []}}
    # warm-up: compile both subproblem shapes (K = 1 row per state) and touch the network once
    with GroundTruthCollision(problems[0].scene, problems[0].prompt, GroundTruthConfig(rows="bodies")) as gt:
        TrajOpt(PacedLaco(gt, batched), RobotModel(problems[0].scene)).plan(problems[0].start, problems[0].goal)
    for i, p in enumerate(problems):
        robot = RobotModel(p.scene)
        with GroundTruthCollision(p.scene, p.prompt, GroundTruthConfig(rows="bodies")) as gt:
            order = (("batched", batched), ("single", single)) if i % 2 == 0 else (("single", single),
                                                                                   ("batched", batched))
            for mode, pred in order:
                laco = LacoCollision(pred, p.prompt)
                r = TrajOpt(laco, robot).plan(p.start, p.goal, p.init)
                out["laco"][mode].append(r.plan_time)
                if mode == "batched":
                    out["laco"]["evaluations"].append(r.info["evaluations"])
                best = None
                for _ in range(repeats):  # the planner is deterministic: keep the fastest of identical runs
                    paced = PacedLaco(gt, pred)
                    r = TrajOpt(paced, robot).plan(p.start, p.goal, p.init)
                    if best is None or r.plan_time < best[0].plan_time:
                        best = (r, paced)
                r, paced = best
                out["paced"][mode].append(r.plan_time)
                if mode == "batched":
                    out["paced"]["evaluations"].append(r.info["evaluations"])
                    out["paced"]["network_share"].append(paced.network_time / r.plan_time)
        print(f"  timing {p.problem_id}: paced batched {out['paced']['batched'][-1]:.2f} s, one state per call "
              f"{out['paced']['single'][-1]:.2f} s ({out['paced']['evaluations'][-1]} evaluations)", flush=True)
    full_rate = full_one_state_rate(net, tokens)
    return dict(out, condition_time=condition_time, n_params=n_params, threads=threads,
                full_one_state_per_s=full_rate, problems=[p.problem_id for p in problems])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.plan_timing", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", type=int, default=30, help="problems per task for the success rates")
    parser.add_argument("--timing-problems", type=int, default=8, help="reach problems for the timing")
    parser.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the success runs")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the timing")
    parser.add_argument("--repeats", type=int, default=2,
                        help="paced timing: runs per problem and mode, the fastest kept (other jobs only slow down)")
    parser.add_argument("--model", type=Path, default=None,
                        help="exported LACO model (default models/laco_rgb_quick if present, else random weights)")
    parser.add_argument("--scenes", type=Path, default=None, help="shard directory (test-split scenes)")
    parser.add_argument("--planners", default="trajopt,rrtconnect", help="planners with the ground truth")
    parser.add_argument("--skip-success", action="store_true", help="skip the success runs")
    parser.add_argument("--skip-timing", action="store_true", help="skip the paper-size LACO timing")
    parser.add_argument("--out", type=Path, default=None, help="write every number here (JSON)")
    args = parser.parse_args(argv)
    report: dict = {"load_average": os.getloadavg(), "cpus": os.cpu_count()}
    print(f"load average {report['load_average'][0]:.2f} on {report['cpus']} CPUs (other jobs slow every timing)")

    if not args.skip_success:
        tmp = None
        model = args.model
        if model is None and Path("models/laco_rgb_quick/config.json").exists():
            model = Path("models/laco_rgb_quick")
        if model is None:
            tmp = tempfile.TemporaryDirectory(prefix="lapp-random-laco-")
            model = random_model(Path(tmp.name))
            report["model"] = "random weights (scratch encoders, quick-profile network)"
        else:
            report["model"] = str(model)
        print(f"LACO model: {report['model']}")
        combos = [(p, "ground_truth") for p in args.planners.split(",") if p] + [("trajopt", "laco")]
        cfg = RunConfig(seed=args.seed, problems=args.problems, scenes=str(args.scenes) if args.scenes else None,
                        model=str(model), record=False, workers=args.workers)
        with tempfile.TemporaryDirectory(prefix="lapp-bench-") as out:
            t0 = time.perf_counter()
            rows = run_matrix(list(TASKS), combos, cfg, Path(out))
            wall = time.perf_counter() - t0
        summaries = [summarise([r for r in rows if r["task"] == t and r["planner"] == p and r["collision"] == k],
                               t, p, k) for t in TASKS for p, k in combos]
        report["success"] = summaries
        report["success_wall_s"] = wall
        print(f"\nsuccess over {args.problems} problems per task (seed {args.seed}, {wall:.0f} s with "
              f"{args.workers} workers):")
        print(success_table(summaries), end="")
        targets = {"reach_nolang": 0.95, "reach_1lang": 0.95, "push_1lang": 0.90, "reach_1lang_wrong": 0.95}
        for s in summaries:
            if s["planner"] == "trajopt" and s["collision"] == "ground_truth":
                ok = s["success_rate"] >= targets[s["task"]]
                print(f"target {s['task']} ground truth >= {targets[s['task']]:.0%}: {'met' if ok else 'NOT met'}")
        if tmp is not None:
            tmp.cleanup()

    if not args.skip_timing:
        print(f"\ntiming: paper-size LACO (context_cached, random weights), {args.timing_problems} reach problems, "
              f"{args.threads} torch thread(s)")
        t = timing(args.timing_problems, args.threads, args.seed, args.repeats)
        report["timing"] = t
        print(f"network: {t['n_params'] / 1e6:.1f}M parameters; conditioning once per (image, prompt): "
              f"{t['condition_time']:.2f} s (not part of planning time)")
        print(f"{'workload':<10}{'mode':<22}{'median s':>10}{'mean s':>10}{'max s':>10}{'evals':>8}")
        for workload in ("laco", "paced"):
            for mode, label in (("batched", "batched (one call)"), ("single", "one state per call")):
                v = np.array(t[workload][mode])
                print(f"{workload:<10}{label:<22}{np.median(v):>10.3f}{v.mean():>10.3f}{v.max():>10.3f}"
                      f"{np.median(t[workload]['evaluations']):>8.0f}")
        for task in ("reach_nolang", "reach_1lang"):
            idx = [i for i, pid in enumerate(t["problems"]) if pid.startswith(task)]
            b = np.array(t["paced"]["batched"])[idx]
            e = np.array(t["paced"]["evaluations"])[idx]
            print(f"paced {task}: median {np.median(b):.3f} s batched over {len(idx)} problems "
                  f"({np.median(e):.0f} evaluations, {np.median(b) / np.median(e) * 1e3:.0f} ms each)")
        share = float(np.median(t["paced"]["network_share"]))
        print(f"paced: the network takes {share:.0%} of the planning time")
        print(f"full attention, one state per call (public planner): {t['full_one_state_per_s']:.2f} states/s "
              "(a plan's ~35 states x evaluations: too slow to plan with here)")
        med = float(np.median(t["paced"]["batched"]))
        print(f"target median planning time per reach problem <= 1 s (paced, batched): {med:.3f} s, "
              f"{'met' if med <= 1.0 else 'NOT met'}")
        ratio = float(np.median(t["paced"]["single"]) / med)
        report["ratio"] = ratio
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report, indent=2, default=float) + "\n")
        print(f"ratio: {ratio:.1f}")
    elif args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
