"""Plan on your own scene: one frame, a prompt and a goal in; a timed trajectory your arm can run out.

    python -m planning.plan --episode FILE.mcap --frame 0 --model models/laco_rgbd_quick \
        --prompt "you may push the mustard bottle" --goal-position 0.45 0.1 0.08 --out outputs/my_plan

The frame is what LACO is conditioned on, once, with the prompt (``lapp_data.language``'s grammar:
``"pringles, cheezit"``, ``"the pringles and the cheez-it"``, ``"you may push the mustard bottle"``). It comes
from one of (``planning.frame_sources``): ``--episode FILE --frame K`` (a simulated or an ingested real episode);
``--recording FILE --frame K --rig RIG.yaml`` (a RealSense recording, ``.db3``, ROS 1 ``.bag`` or ROS 2 bag
folder, read as ``ingest_real`` reads it, no label file: the camera pose from the rig file, the intrinsics
from the recording, the joints at capture from its joint-state topic, else ``--start-joints``, required
then); ``--realsense [SERIAL] --rig RIG.yaml --start-joints Q..`` (a live camera through librealsense,
the same code as a recording's playback but for one config line; ``--frame K`` framesets are skipped first,
default 30, while its auto-exposure settles). The start is the frame's
capture joints unless ``--start-joints`` (7 values, rad); the goal is ``--goal-joints`` (7 values) or
``--goal-position X Y Z`` (the tool tip, the end of the 12 cm tool, in the robot base frame, metres)
with ``--goal-axis AX AY AZ`` (the tool's direction, default straight down), solved by IK from several
seeds. Defaults are ``plan_eval``'s (LACO's threshold 0.03, the support plane's 1 cm margin, TrajOpt's
and OMPL's settings); the trajectory is timed by TOPP-RA within ``--speed-scale`` (default 0.5) of the
xArm7's joint velocity and acceleration limits and sampled at ``--rate`` Hz (default 100).

Writes to ``--out``: ``plan.json`` (schema ``lapp.plan/1``: ``status`` ``ok`` or why not, ``reason``,
the prompt as given and as conditioned, the allowed objects, ``start``, ``goal``, ``waypoints``,
``trajectory`` with ``t``, ``q``, ``qd``, ``qdd`` per sample, the frame's source, the model's folder,
kind and weights' checksum, every setting, timings, ``grounding``: ``lapp_model.grounding_report`` of the
conditioned prompt, its warnings included), ``trajectory.csv`` (``t,q1..q7``, only with a
path), ``plan.rrd`` (Rerun: ``rerun OUT/plan.rrd``; ``--no-rerun`` leaves it out) and ``plan.mcap`` (Foxglove,
``planning.foxglove``: the frame's image and depth, the scene points with LACO's p(allowed) and
p(obstacle), the arm's link frames on ``/tf`` along the trajectory on its own clock, for a 3-D panel with
the URDF ``lapp_sim/assets/xarm7/xarm7.urdf``; ``--no-mcap`` leaves it out). Both recordings show what LACO
believed (``planning.beliefs``): each scene point's p(allowed) and p(obstacle) for the conditioned prompt,
the allowed points over the image, the arm coloured by its collision probability; an RGB model has no
points, and they say so. Exit 0 with a path; 2 with one line saying
why when there is none (the start or goal not free, no IK solution, no path); 1 for a user error.
Before that, stdout gets the grounding report, one line per phrase: the trained names it snaps to, how
well it matches one, the share of the frame's points it allows, and a warning when it matches no
trained name well or allows nothing in view (the plan is made all the same).
The API is ``planning.plan(frame, prompt, goal, model)`` (``planning.scene_plan``).

``--example`` plans the example that ships with the package (``planning.example``, which the pipeline
makes: a held-out frame, the default RGB-D model, a prompt, a start and a goal it was checked on) into
``--out`` (default ``example_plan``); a flag given beside it (``--prompt``, ``--goal-position``, ...) overrides
the example's. Without the example folder it says in one line how to make it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import types
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.cli import command_parser, setup_logging, user_errors
from lapp_data.files import write_text_atomic
from lapp_sim.xarm7 import N_JOINTS
from planning.frame_sources import (
    CAMERA_WARMUP_FRAMES,
    EpisodeFrame,
    FrameSource,
    FrameSourceError,
    LibrealsenseFrame,
    RecordingFrame,
)
from planning.beliefs import frame_beliefs
from planning.foxglove import write_plan_mcap
from planning.example import example_source
from planning.ik import DOWN
from planning.recording import write_plan_recording
from planning.results import versions, write_json_strict
from planning.robot import RobotModel
from planning.scene_plan import (
    PLAN_PLANNERS,
    JointGoal,
    Plan,
    PlanSettings,
    PositionGoal,
    model_record,
    plan,
)

NO_PATH_EXIT = 2
"""The exit status when the inputs are fine but there is no path (``plan.json`` says why)."""
PLAN_FILES = ("plan.json", "trajectory.csv", "plan.rrd", "plan.mcap")


def _margin_or_none(text: str):
    return None if text.lower() == "none" else float(text)


def parser() -> argparse.ArgumentParser:
    p = command_parser("planning.plan", __doc__)
    defaults = PlanSettings()
    source = p.add_argument_group("the frame")
    which = source.add_mutually_exclusive_group(required=True)
    which.add_argument("--episode", type=Path, help="an episode MCAP (sim_render's or ingest_real's)")
    which.add_argument("--recording", type=Path, metavar="FILE",
                       help="a RealSense recording (.db3, ROS 1 .bag, ROS 2 bag folder), with --rig")
    which.add_argument("--realsense", nargs="?", const="", metavar="SERIAL",
                       help="a connected RealSense camera (default: the one connected), with --rig and --start-joints")
    which.add_argument("--example", action="store_true",
                       help="the example shipped with the package (planning/example_data: a held-out frame, the "
                            "default RGB-D model, a prompt, a start and a goal; each flag given overrides it)")
    source.add_argument("--frame", type=int, default=None, metavar="K",
                        help=f"the episode's or recording's frame index (default 0); --realsense: framesets skipped "
                             f"first (default {CAMERA_WARMUP_FRAMES})")
    source.add_argument("--rig", type=Path, metavar="RIG.yaml",
                        help="--recording, --realsense: the rig file, whose calibrated camera pose is the frame's")
    source.add_argument("--joint-topic", metavar="TOPIC",
                        help="--recording: its sensor_msgs/JointState topic (default: the one it has)")
    source.add_argument("--color-topic", metavar="TOPIC", help="--recording: its colour topic (default: detected)")
    p.add_argument("--prompt", help='what may be touched: "pringles, cheezit", "you may push the mug"')
    p.add_argument("--model", type=Path, help="exported LACO model directory (lapp_model.load)")
    p.add_argument("--start-joints", type=float, nargs=N_JOINTS, metavar="Q",
                   help="the start (rad; default: the frame's capture joints)")
    goal = p.add_mutually_exclusive_group()
    goal.add_argument("--goal-joints", type=float, nargs=N_JOINTS, metavar="Q", help="the goal joints (rad)")
    goal.add_argument("--goal-position", type=float, nargs=3, metavar=("X", "Y", "Z"),
                      help="the goal tool tip in the robot base frame (m), solved by IK")
    p.add_argument("--goal-axis", type=float, nargs=3, metavar=("AX", "AY", "AZ"), default=None,
                   help="with --goal-position: the tool's direction (default straight down, 0 0 -1)")
    p.add_argument("--planner", choices=PLAN_PLANNERS, default=defaults.planner,
                   help=f"default {defaults.planner}")
    p.add_argument("--threshold", type=float, default=None,
                   help=f"a state is free when LACO's P(forbidden collision) is below this (default "
                        f"{defaults.laco_threshold}, plan_eval's)")
    p.add_argument("--accept-threshold", type=float, default=None,
                   help="the goal and every sample of the smoothed path are accepted when LACO's P is below this "
                        "(default 0.1, or --threshold when higher; the start, where the arm is, is never refused by LACO)")
    p.add_argument("--support-plane-margin", type=_margin_or_none, default=defaults.support_plane_margin,
                   metavar="M|none", help=f"RGB-D model: keep the arm this far (m) above the measured table plane "
                                          f"(default {defaults.support_plane_margin}; none: LACO alone)")
    p.add_argument("--allow-unknown", action="store_true",
                   help="plan with a phrase that matches no trained name (default: it is left out, nothing it names "
                        "is allowed, and a plan that fails then is refused as unknown_name)")
    p.add_argument("--speed-scale", type=float, default=defaults.speed_scale,
                   help=f"share of the joint velocity and acceleration limits, (0, 1] (default {defaults.speed_scale})")
    p.add_argument("--rate", type=float, default=defaults.rate, help=f"samples per second (default {defaults.rate:g})")
    p.add_argument("--seed", type=int, default=defaults.seed, help="seeds IK's random seeds and OMPL (default 0)")
    p.add_argument("--threads", type=int, default=defaults.torch_threads, help="torch threads for LACO (default 1)")
    p.add_argument("--out", type=Path, help="output directory (plan.json, trajectory.csv, plan.rrd,"
                                                                   " plan.mcap)")
    p.add_argument("--no-rerun", action="store_true", help="do not write plan.rrd")
    p.add_argument("--no-mcap", action="store_true", help="do not write plan.mcap (Foxglove)")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress; tracebacks with errors")
    return p


def settings_from_args(args) -> PlanSettings:
    return PlanSettings(planner=args.planner, laco_threshold=args.threshold,
                        support_plane_margin=args.support_plane_margin, speed_scale=args.speed_scale,
                        rate=args.rate, seed=args.seed, torch_threads=args.threads, allow_unknown=args.allow_unknown,
                        accept_threshold=args.accept_threshold)


def source_from_args(args) -> FrameSource:
    """The frame source the arguments name; a combination that cannot work is one line."""
    if args.episode is not None:
        for flag, value in (("--rig", args.rig), ("--joint-topic", args.joint_topic),
                            ("--color-topic", args.color_topic)):
            if value is not None:
                raise FrameSourceError(f"{flag}: goes with --recording or --realsense, not --episode")
        return EpisodeFrame(args.episode, 0 if args.frame is None else args.frame)
    flag = "--recording" if args.recording is not None else "--realsense"
    if args.rig is None:
        raise FrameSourceError(f"{flag}: needs --rig RIG.yaml, the rig file whose calibrated camera pose (camera-to-"
                               f"base) places the frame (configs/rigs/xarm7_d435_table.yaml is the default rig's)")
    if args.recording is not None:
        return RecordingFrame(args.recording, 0 if args.frame is None else args.frame, args.rig,
                              joints=args.start_joints, joint_topic=args.joint_topic, color_topic=args.color_topic)
    for other, value in (("--joint-topic", args.joint_topic), ("--color-topic", args.color_topic)):
        if value is not None:
            raise FrameSourceError(f"{other}: goes with --recording, not --realsense")
    if args.start_joints is None:
        raise FrameSourceError("--realsense: needs --start-joints, the arm's joints now (7 values, rad): a camera "
                               "gives none")
    return LibrealsenseFrame.camera(args.realsense or None, args.rig, list(args.start_joints),
                                    CAMERA_WARMUP_FRAMES if args.frame is None else args.frame)


def goal_from_args(args, p: argparse.ArgumentParser):
    if args.goal_joints is not None:
        if args.goal_axis is not None:
            p.error("--goal-axis goes with --goal-position, not --goal-joints")
        return JointGoal(tuple(args.goal_joints))
    return PositionGoal(tuple(args.goal_position), tuple(args.goal_axis) if args.goal_axis is not None
                        else tuple(float(v) for v in DOWN))


def trajectory_csv(result: Plan) -> str:
    traj = result.trajectory
    header = "t," + ",".join(f"q{j + 1}" for j in range(N_JOINTS))
    rows = [f"{t:.6f}," + ",".join(f"{v:.9f}" for v in q) for t, q in zip(traj.t, traj.q)]
    return "\n".join([header, *rows]) + "\n"


def write_outputs(out: Path, result: Plan, sourced, argv, record: bool, mcap: bool = True,
                  beliefs=None) -> None:
    """``plan.json``, ``trajectory.csv`` (removed when there is no trajectory), ``plan.rrd`` (``record``) and
    ``plan.mcap`` (``mcap``), the recordings with ``beliefs`` (``planning.beliefs.frame_beliefs``); a file
    not asked for is removed, so ``--out`` never holds an older plan's."""
    out.mkdir(parents=True, exist_ok=True)
    doc = result.to_json()
    doc.update(frame=sourced.description, argv=list(argv), versions=versions())
    csv = out / "trajectory.csv"
    if result.trajectory is not None:
        write_text_atomic(csv, trajectory_csv(result))
    else:
        csv.unlink(missing_ok=True)
    rrd = out / "plan.rrd"
    if record:
        robot = RobotModel(sourced.scene) if sourced.scene is not None else RobotModel.in_base_frame()
        write_plan_recording(rrd, result, image=sourced.frame.colour, scene=sourced.scene, robot=robot,
                             laco_prob=result.sample_prob, beliefs=beliefs)
        doc["recording"] = str(rrd)
    else:
        rrd.unlink(missing_ok=True)
    foxglove = out / "plan.mcap"
    if mcap:
        write_plan_mcap(foxglove, result, sourced.frame, beliefs)
        doc["foxglove"] = str(foxglove)
    else:
        foxglove.unlink(missing_ok=True)
    if beliefs is not None:
        doc["beliefs"] = dict(points=None if beliefs.points is None else len(beliefs.points),
                              allowed_points=None if beliefs.points is None else int(beliefs.allowed.sum()),
                              note=beliefs.note)
    write_json_strict(out / "plan.json", doc)


def run(source: FrameSource, prompt: str, goal, model_dir: Path, settings: PlanSettings, out: Path, argv,
        start=None, record: bool = True, mcap: bool = True) -> Plan:
    """Read the frame, plan, write the outputs: the plan."""
    from lapp_model import load  # heavy: torch, only once the arguments are checked

    sourced = source.read()
    model = load(model_dir)
    result = plan(sourced.frame, prompt, goal, model, start=start, settings=settings)
    result.model = model_record(model_dir, model)
    beliefs = frame_beliefs(model, sourced.frame, result.conditioned_prompt) if record or mcap else None
    write_outputs(out, result, sourced, argv, record, mcap, beliefs)
    return result


@user_errors
def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    setup_logging(args.verbose, level=logging.WARNING, verbose_level=logging.INFO, timestamps=False)
    example = example_source(args, p)  # --example fills the frame, model, prompt, start, goal; else they are required
    settings = settings_from_args(args)
    goal = goal_from_args(args, p)
    result = run(example or source_from_args(args), args.prompt, goal, args.model, settings, args.out,
                 sys.argv[1:] if argv is None else argv, start=args.start_joints, record=not args.no_rerun,
                 mcap=not args.no_mcap)
    if result.grounding is not None:
        print("\n".join(result.grounding.lines()))
    if result.names is not None and result.names.note():
        print(f"unknown names: {result.names.note()}")
    if not result.ok:
        print(f"no path: {result.status}: {result.reason}", file=sys.stderr)
        return NO_PATH_EXIT
    traj = result.trajectory
    print(f"ok: {len(traj.t)} samples at {settings.rate:g} Hz, {traj.duration:.2f} s "
          f"({len(result.waypoints)} waypoints, {settings.planner}) -> {args.out / 'plan.json'}")
    return 0


class _CommandAndFunction(types.ModuleType):
    """``planning.plan`` is this command's module (``python -m planning.plan``) and, called, the API's
    ``plan(frame, prompt, goal, model, start=None, settings=None)``: one name for both, as the README shows."""

    def __call__(self, *args, **kwargs) -> Plan:
        return plan(*args, **kwargs)


sys.modules[__name__].__class__ = _CommandAndFunction


if __name__ == "__main__":
    raise SystemExit(main())
