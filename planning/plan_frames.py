"""``python -m planning.plan_frames``: held-out proxy-real frames planned as a user plans them, judged by the truth.

    python -m planning.plan_frames --recordings datasets/proxy_real --rig configs/rigs/xarm7_d435_table.yaml \
        --model models/laco_finetune --problems 3 --out outputs/plan_frames --metrics outputs/plan_frames.json

The paper's real-robot case, the way ``python -m planning.plan`` serves it (the DVC stage ``plan_frames``,
issue 27): for each held-out recording (its label file's ``split: test``), frame ``--frame`` of the
recording itself is read by ``planning.frame_sources.RecordingFrame`` (the pure reader, as ``ingest_real``
reads it: the colour, the aligned depth, the recording's joint states at capture, the rig file's
calibrated camera pose; no label file, no dataset), and ``planning.plan`` plans on it with the model,
the prompt in a user's words (``"you may touch the <name>"``) and ``plan_eval``'s defaults, twice per
problem: to the tool-tip position (``PositionGoal``, solved by IK inside ``planning.plan``) and to the
problem's goal joints (``JointGoal``).

The problems are ``reach_1lang``'s (``planning.problems``) posed in the recording's true scene
(``make_proxy_real``'s ``NAME.truth.json``, which nothing but the judge reads): a start and a tool-tip
goal on either side of one object, the straight path through it, the prompt naming it, so the plan
may go through the object the prompt allows or around it but touch nothing else. Each plan is judged
by ``planning.judge`` in the true scene on the timed trajectory itself (every sample, densified): it
starts at the start and ends at the goal the plan reached, within the joint limits, touching no
forbidden object, not the table and not itself; every sample within the scaled velocity and
acceleration limits; and for a position goal its tool tip within ``--tip-tolerance`` of the position
asked for.

Writes to ``--out``: ``plans.json`` (one row per plan: the recording, problem, goal kind, prompt, status,
the judge's verdict, the tool tip's error, the trajectory's length), ``trajectories/ID.csv`` (``t,q1..q7``
of each plan with a trajectory), ``metrics.json`` (per goal kind: problems, plans with a path,
successes, violations; per recording) and with ``--metrics FILE`` the headline counts there. Timings go to
``plans.run.json``, a run record DVC does not hash, so the outputs of one commit and seed are the same
bytes on every machine. One recording that cannot be read, or a problem that cannot be posed, is that
recording's or problem's failed rows, not the end of the run.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.bounds import MAX_PROBLEMS, MAX_SCENES
from lapp_data.cli import UserInputError, command_parser, one_line, setup_logging, user_errors
from lapp_data.files import run_record_path, write_text_atomic
from lapp_data.real_labels import RealLabels, joint_csv_path, load_labels, read_joint_csv
from lapp_data.scene import SceneSpec
from lapp_data.specs import read_document_text
from lapp_sim.proxy_real import TRUTH_SUFFIX
from lapp_sim.rig import RigConfig, load_rig
from lapp_sim.world import World
from lapp_sim.xarm7 import HOME
from planning.frame_problems import TASK, USER_PROMPT, judge_plan, position_goal, user_prompt
from planning.frame_sources import RecordingFrame
from planning.judge import JudgeConfig
from planning.plan import trajectory_csv
from planning.problems import ProblemConfig, ProblemGenerator, problem_id
from planning.results import write_json_strict
from planning.scene_plan import JointGoal, Plan, PlanSettings, plan
from planning.scenes import ProblemScenes

log = logging.getLogger(__name__)

LABEL_SUFFIX = ".labels.yaml"
RECORDING_SUFFIXES = (".bag", ".db3")
GOAL_KINDS = ("position", "joints")


class PlanFramesError(UserInputError, ValueError):
    """The recordings folder gives nothing to plan on; the message names the flag."""


@dataclass(frozen=True)
class PlanFramesConfig:
    """Every setting of a run (``metrics.json`` records it)."""

    problems: int = 3
    """Problems per recording, each planned to a position goal and to a joint goal."""
    max_recordings: int = 10
    frame: int = 0
    """The recording's colour frame planned on."""
    seed: int = 0
    tip_tolerance: float = 0.005
    """m: a position goal is reached when the trajectory's last tool tip is this close to it."""
    problem: ProblemConfig = field(default_factory=lambda: ProblemConfig(max_scenes_per_problem=4))
    """How problems are posed (each recording is the only scene its problems draw)."""
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    settings: PlanSettings = field(default_factory=PlanSettings)

    def __post_init__(self) -> None:
        if not 1 <= self.problems:
            raise PlanFramesError(f"--problems: must be >= 1, got {self.problems}")
        MAX_PROBLEMS.check(self.problems, "--problems", PlanFramesError)
        if not 1 <= self.max_recordings:
            raise PlanFramesError(f"--max-recordings: must be >= 1, got {self.max_recordings}")
        MAX_SCENES.check(self.max_recordings, "--max-recordings", PlanFramesError)
        if not self.frame >= 0 or not self.seed >= 0:
            raise PlanFramesError(f"--frame and --seed: must be >= 0, got {self.frame}, {self.seed}")
        if not 0 < self.tip_tolerance <= 0.1:
            raise PlanFramesError(f"--tip-tolerance: must lie in (0, 0.1] m, got {self.tip_tolerance}")


@dataclass(frozen=True)
class HeldOut:
    """One held-out recording: its name, the recording, its label file and its true scene's file."""

    name: str
    recording: Path
    labels: Path
    truth: Path


def held_out_recordings(folder: Path, limit: int) -> list[HeldOut]:
    """The first ``limit`` recordings (by name) whose label file says ``split: test``, each with the
    recording (``NAME.bag``, ``NAME.db3`` or a ROS 2 bag folder ``NAME/``) and ``NAME.truth.json``
    beside it; a recording without either is still listed (its rows say what is missing)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PlanFramesError(f"--recordings {folder}: not a folder")
    found = []
    for label_file in sorted(folder.glob(f"*{LABEL_SUFFIX}")):
        if load_labels(label_file).split != "test":
            continue
        name = label_file.name.removesuffix(LABEL_SUFFIX)
        candidates = [folder / f"{name}{s}" for s in RECORDING_SUFFIXES] + [folder / name]
        recording = next((p for p in candidates if p.exists()), candidates[0])
        found.append(HeldOut(name, recording, label_file, folder / f"{name}{TRUTH_SUFFIX}"))
    if not found:
        raise PlanFramesError(f"--recordings {folder}: no label file with split: test (*{LABEL_SUFFIX})")
    return found[:limit]


def true_scene(held: HeldOut) -> SceneSpec:
    """The recording's true scene (its objects' poses): what the problems are posed and judged in."""
    if not held.truth.is_file():
        raise ValueError(f"{held.truth}: missing: the recording's true scene (make_proxy_real writes it)")
    return SceneSpec.from_json(read_document_text(held.truth, "the true scene", str(held.truth)), str(held.truth))


def capture_joints(label_file: Path, labels: RealLabels) -> np.ndarray:
    """The arm's joints at capture for a recording without a joint-state topic (librealsense's ``.db3``): the
    label file's joint CSV at its ``capture_row``, else its ``home``, else the xArm7's home (a recording
    with a topic takes its joints from there, ``RecordingFrame``)."""
    csv = joint_csv_path(label_file, labels)
    if csv is not None and labels.joint_states.capture_row is not None:
        joints, _ = read_joint_csv(csv, label_file.name)
        row = labels.joint_states.capture_row
        if row >= len(joints):
            raise ValueError(f"{label_file.name}: joint_states.capture_row {row}: {csv.name} has {len(joints)} rows")
        return np.asarray(joints[row], dtype=np.float64)
    return np.asarray(labels.home if labels.home is not None else HOME, dtype=np.float64)


def _row(held: HeldOut, pid: str, kind: str, **fields) -> dict:
    row = dict(recording=held.name, problem_id=pid, plan_id=f"{held.name}-{pid}-{kind}", goal_kind=kind,
               prompt=None, conditioned_prompt=None, status="error", reason="", success=False, violation=False,
               through_target=False, tip_error_m=None, within_dynamics=None, waypoints=0, samples=0, duration_s=None)
    row.update(fields)
    return row


def _failed_rows(held: HeldOut, pid: str, why: str, status: str = "error") -> list[dict]:
    return [_row(held, pid, kind, status=status, reason=why) for kind in GOAL_KINDS]


def plan_recording(held: HeldOut, model, rig: RigConfig, config: PlanFramesConfig) -> tuple[list[dict], list, dict]:
    """(rows, (plan_id, Plan) of each plan with a trajectory, timings) of one held-out recording, its frames
    placed by the rig's calibrated camera."""
    t0 = time.perf_counter()
    labels = load_labels(held.labels)
    spec = true_scene(held)
    sourced = RecordingFrame(held.recording, config.frame, rig, joints=capture_joints(held.labels, labels)).read()
    timings = dict(read_s=time.perf_counter() - t0, plans={})
    scenes = ProblemScenes([(held.name, spec)])
    generator = ProblemGenerator(TASK, config.seed, scenes, config.problem)
    rows, planned = [], []
    with World(spec) as world:
        for index in range(config.problems):
            pid = problem_id(TASK, config.seed, index)
            try:
                problem = generator.problem(index)
            except Exception as exc:  # noqa: BLE001 - a problem that cannot be posed is its rows, not the run's end
                rows += _failed_rows(held, pid, one_line(exc), "generation_error")
                continue
            prompt = user_prompt(problem.prompt)
            for kind, goal in (("position", position_goal(problem)), ("joints", JointGoal(tuple(problem.goal)))):
                result = plan(sourced.frame, prompt, goal, model, start=problem.start, settings=config.settings)
                verdict = judge_plan(problem, result, world, goal, config.tip_tolerance, config.judge)
                row = _row(held, pid, kind, prompt=prompt, conditioned_prompt=result.conditioned_prompt,
                           status=result.status, **verdict,
                           waypoints=0 if result.waypoints is None else len(result.waypoints),
                           samples=0 if result.trajectory is None else len(result.trajectory.t),
                           duration_s=None if result.trajectory is None else result.trajectory.duration)
                rows.append(row)
                timings["plans"][row["plan_id"]] = dict(result.timings)
                if result.trajectory is not None:
                    planned.append((row["plan_id"], result))
    return rows, planned, timings


def metrics_of(rows: list[dict], config: PlanFramesConfig) -> dict:
    """Per goal kind: problems, plans with a path, successes (and the rate), violations, generation errors;
    successes per recording."""
    out = {}
    for kind in GOAL_KINDS:
        mine = [r for r in rows if r["goal_kind"] == kind]
        successes = sum(r["success"] for r in mine)
        out[kind] = dict(problems=len(mine), plans_with_path=sum(r["samples"] > 0 for r in mine),
                         successes=successes, success_rate=successes / len(mine) if mine else None,
                         violations=sum(r["violation"] for r in mine),
                         generation_errors=sum(r["status"] == "generation_error" for r in mine))
    recordings = sorted({r["recording"] for r in rows})
    out["per_recording"] = {name: {kind: sum(r["success"] for r in rows if r["recording"] == name
                                             and r["goal_kind"] == kind) for kind in GOAL_KINDS}
                            for name in recordings}
    out.update(recordings=len(recordings), problems_per_recording=config.problems, seed=config.seed,
               frame=config.frame, task=TASK, prompt_form=USER_PROMPT)
    return out


def headline(metrics: dict) -> dict:
    return {**{kind: {k: metrics[kind][k] for k in ("problems", "successes")} for kind in GOAL_KINDS},
            "recordings": metrics["recordings"], "seed": metrics["seed"]}


def write_trajectories(folder: Path, planned: Sequence[tuple[str, Plan]]) -> None:
    """``folder/ID.csv`` per plan with a trajectory; CSVs of earlier runs that this one did not write are removed."""
    folder.mkdir(parents=True, exist_ok=True)
    keep = set()
    for plan_id, result in planned:
        write_text_atomic(folder / f"{plan_id}.csv", trajectory_csv(result))
        keep.add(f"{plan_id}.csv")
    for stale in folder.glob("*.csv"):
        if stale.name not in keep:
            stale.unlink()


def run(recordings: Path, rig: Path, model_dir: Path, out: Path, config: PlanFramesConfig,
        metrics_file: Path | None = None) -> dict:
    """Plan every held-out recording of ``recordings``; write the outputs; the metrics."""
    from lapp_model import load  # heavy: torch, only once the arguments are checked

    t_run = time.perf_counter()
    rig_config = load_rig(Path(rig))  # once: a bad rig file is one line before anything is planned
    held = held_out_recordings(recordings, config.max_recordings)
    model = load(model_dir)
    rows, planned, timings = [], [], {}
    for item in held:
        try:
            got, trajectories, timings[item.name] = plan_recording(item, model, rig_config, config)
        except Exception as exc:  # noqa: BLE001 - one unreadable recording is its rows, not the run's end
            log.error("%s: %s", item.name, one_line(exc))
            got, trajectories = [r for i in range(config.problems)
                                 for r in _failed_rows(item, problem_id(TASK, config.seed, i), one_line(exc))], []
        rows += got
        planned += trajectories
        done = sum(r["success"] for r in got)
        log.info("%s: %d/%d plans succeed", item.name, done, len(got))
    out.mkdir(parents=True, exist_ok=True)
    write_trajectories(out / "trajectories", planned)
    write_json_strict(out / "plans.json", dict(rows=rows))
    metrics = metrics_of(rows, config)
    metrics["model"] = str(model_dir)
    write_json_strict(out / "metrics.json", metrics)
    if metrics_file is not None:
        write_json_strict(metrics_file, headline(metrics))
    write_json_strict(run_record_path(out / "plans.json"), dict(recordings=timings,
                                                                 wall_time_s=time.perf_counter() - t_run))
    return metrics


def parser():
    p = command_parser("planning.plan_frames", __doc__)
    d = PlanFramesConfig()
    p.add_argument("--recordings", type=Path, required=True, help="make_proxy_real's folder (recordings, label "
                                                                   "files, NAME.truth.json)")
    p.add_argument("--rig", type=Path, required=True, help="the rig file whose calibrated camera places the frames")
    p.add_argument("--model", type=Path, required=True, help="exported LACO model directory (lapp_model.load)")
    p.add_argument("--problems", type=int, default=d.problems, help=f"problems per recording (default {d.problems})")
    p.add_argument("--max-recordings", type=int, default=d.max_recordings,
                   help=f"held-out recordings planned, by name (default {d.max_recordings})")
    p.add_argument("--frame", type=int, default=d.frame, help=f"the recordings' frame planned on (default {d.frame})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"problem seed (default {d.seed})")
    p.add_argument("--tip-tolerance", type=float, default=d.tip_tolerance,
                   help=f"m: a position goal's tool tip error allowed (default {d.tip_tolerance})")
    p.add_argument("--threshold", type=float, default=d.settings.laco_threshold,
                   help=f"LACO's threshold (default {d.settings.laco_threshold}, plan_eval's)")
    p.add_argument("--threads", type=int, default=d.settings.torch_threads, help="torch threads for LACO")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--metrics", type=Path, default=None, help="also write the headline counts to this JSON")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress; tracebacks with errors")
    return p


@user_errors
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.verbose, level=logging.WARNING, verbose_level=logging.INFO, timestamps=False)
    config = PlanFramesConfig(problems=args.problems, max_recordings=args.max_recordings, frame=args.frame,
                              seed=args.seed, tip_tolerance=args.tip_tolerance,
                              settings=PlanSettings(laco_threshold=args.threshold, torch_threads=args.threads))
    metrics = run(args.recordings, args.rig, args.model, args.out, config, args.metrics)
    for kind in GOAL_KINDS:
        m = metrics[kind]
        print(f"{kind} goals: {m['successes']}/{m['problems']} succeed ({m['plans_with_path']} with a path, "
              f"{m['violations']} violations, {m['generation_errors']} not posed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
