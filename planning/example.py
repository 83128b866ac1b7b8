"""The example that ships with the package: a small released RGB-D model, one held-out frame, a prompt, a goal.

    python -m planning.example --model models/laco_rgbd_quick --episodes datasets/sim_unseen_instance \
        --out planning/example_data

So that ``lapp-plan --example`` (``python -m planning.plan --example [--out DIR]``) plans and writes its
outputs within seconds of installing, before any ``make run``. The pipeline makes it (the DVC stage
``example``; the folder is a DVC output, never committed, and package data, so a wheel built after
``make run`` carries it): the pipeline's default RGB-D model (``models/laco_rgbd_quick``, about 0.5 MB)
is copied to ``OUT/model/``, and one frame of a held-out scene (an episode of ``--episodes``, held-out
instances by default) is cut to ``OUT/frame.mcap`` by the project's episode writer: its colour, aligned
depth, camera and capture joints, with the scene's labelled joint states (their collision flags per
object and for the table), which is what the model is scored against. ``OUT/example.json`` says which
prompt, start and goal to plan with, what the model scored and where it all came from.

The episode is the first of ``--episodes`` (by name, at most ``--max-candidates`` tried) on which:

1. a ``reach_1lang`` problem can be posed in its scene (``planning.problems``: a start and a tool-tip goal
   on either side of one object, the prompt naming it), the prompt then worded as a user says it
   (``"you may touch the <name>"``);
2. the model still scores on the frame: its decision (P(forbidden collision) > 0.5, the evaluation's) agrees
   with the labelled states' ``y_l`` for the prompt on at least ``--min-agreement`` of them, with a balanced
   accuracy of at least ``--min-balanced-accuracy``;
3. ``planning.plan`` plans it to the tool-tip goal (status ``ok``) and the scene's ground truth
   (``planning.judge``, on the timed trajectory) finds the plan touching nothing the prompt forbids.

No episode passing all three is one line (exit 1) and nothing is written: the example never ships a model
that does not score. The folder appears whole, in one rename. Every candidate tried before the one kept is
listed in ``example.json`` with why it was passed over.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.cli import UserInputError, command_parser, one_line, setup_logging, user_errors
from lapp_data.episode import ContactTable, EpisodeWriter, read_episode
from lapp_data.files import partial_path, tmp_path
from lapp_data.language import collision_labels
from lapp_data.specs import read_document_text
from lapp_sim.world import World
from planning.collision import LacoCollision
from planning.frame_problems import TASK, judge_plan, position_goal, user_prompt
from planning.frame_sources import EpisodeFrame
from planning.problems import ProblemConfig, ProblemGenerator
from planning.results import write_json_strict
from planning.scene_plan import PlanSettings, PositionGoal, model_record, plan
from planning.scenes import ProblemScenes

log = logging.getLogger(__name__)

EXAMPLE_DIR = Path(__file__).resolve().parent / "example_data"
"""Where the example lives in the package (``pyproject.toml``'s package data)."""
EXAMPLE_FILE, FRAME_FILE, MODEL_FOLDER = "example.json", "frame.mcap", "model"
EXAMPLE_SCHEMA = "lapp.example/1"
DECISION = 0.5
"""The decision threshold of the score, the evaluation's (``lapp_model.evaluation.scores``: ``probs > 0.5``)."""
HOW_TO_MAKE = "the pipeline makes it: `dvc repro example` (or `make run`)"


class ExampleError(UserInputError, ValueError):
    """No example to plan (the folder is missing or unreadable), or none the model scores on to make."""


@dataclass(frozen=True)
class ExampleConfig:
    min_agreement: float = 0.85
    """Share of the frame's labelled states on which the model's decision is the label."""
    min_balanced_accuracy: float = 0.75
    """The mean of its true-positive and true-negative rates (a model calling everything free scores 0.5)."""
    max_candidates: int = 10
    max_bytes: int = 4_000_000
    """The whole folder: a few MB at most, as it ships in the wheel."""
    seed: int = 0
    """The problem's seed (``planning.problems``)."""
    laco_threshold: float = PlanSettings().laco_threshold
    """The plan's (``plan_eval``'s 0.03); ``--example`` plans with it unless ``--threshold`` is given."""
    tip_tolerance: float = 0.005
    problem: ProblemConfig = field(default_factory=lambda: ProblemConfig(max_scenes_per_problem=2))

    def __post_init__(self) -> None:
        for name in ("min_agreement", "min_balanced_accuracy"):
            if not 0 <= getattr(self, name) <= 1:
                raise ExampleError(f"--{name.replace('_', '-')}: must lie in [0, 1], got {getattr(self, name)}")
        if not 1 <= self.max_candidates <= 10_000:
            raise ExampleError(f"--max-candidates: must lie in [1, 10000], got {self.max_candidates}")
        if not 0 < self.max_bytes <= 64_000_000:
            raise ExampleError(f"--max-bytes: must lie in (0, 64000000], got {self.max_bytes}")
        if not 0 < self.laco_threshold < 1:
            raise ExampleError(f"--threshold: must lie in (0, 1), got {self.laco_threshold}")


@dataclass(frozen=True)
class Example:
    """A made example folder, read: what ``--example`` plans."""

    folder: Path
    record: dict
    """``example.json`` as written."""

    @property
    def model_dir(self) -> Path:
        return self.folder / MODEL_FOLDER

    @property
    def frame_path(self) -> Path:
        return self.folder / FRAME_FILE

    @property
    def prompt(self) -> str:
        return self.record["prompt"]

    @property
    def goal(self) -> PositionGoal:
        goal = self.record["goal"]
        return PositionGoal(tuple(goal["position"]), tuple(goal["axis"]))

    @property
    def start(self) -> list[float]:
        return list(self.record["start"])

    @property
    def laco_threshold(self) -> float:
        return float(self.record["settings"]["laco_threshold"])

    def frame_source(self) -> EpisodeFrame:
        return EpisodeFrame(self.frame_path, int(self.record["frame"]["index"]))


def load_example(folder: Path | str | None = None) -> Example:
    """The example in ``folder`` (default: the package's, ``EXAMPLE_DIR``); missing or of another schema is one
    line saying how to make it."""
    folder = Path(EXAMPLE_DIR if folder is None else folder)
    path = folder / EXAMPLE_FILE
    if not path.is_file():
        raise ExampleError(f"--example: no example in {folder} ({EXAMPLE_FILE} is missing): {HOW_TO_MAKE}")
    try:
        record = json.loads(read_document_text(path, "the example", str(path)))
    except json.JSONDecodeError as exc:
        raise ExampleError(f"{path}: not JSON ({exc}): {HOW_TO_MAKE}") from None
    if not isinstance(record, dict) or record.get("schema") != EXAMPLE_SCHEMA:
        got = record.get("schema") if isinstance(record, dict) else type(record).__name__
        raise ExampleError(f"{path}: schema {got!r}, this code reads {EXAMPLE_SCHEMA!r}: {HOW_TO_MAKE}")
    for name in (FRAME_FILE, MODEL_FOLDER):
        if not (folder / name).exists():
            raise ExampleError(f"--example: {folder / name} is missing: {HOW_TO_MAKE}")
    return Example(folder, record)


EXAMPLE_OUT = Path("example_plan")
"""``--example``'s ``--out`` when none is given (relative to the working directory)."""
EXAMPLE_FILLS = ("--prompt", "--model", "--out")
"""What ``--example`` gives (with the start, the goal and the threshold) and a plan without it needs."""


def example_source(args, parser) -> EpisodeFrame | None:
    """``python -m planning.plan``'s arguments completed: with ``--example`` the example's frame (returned),
    model, prompt, start, position goal and threshold, each unless given on the command line; without it,
    the flags the example would have given are required (a ``parser.error``, exit 2, as argparse's own)."""
    if not args.example:
        missing = [flag for flag in EXAMPLE_FILLS if getattr(args, flag[2:]) is None]
        if args.goal_joints is None and args.goal_position is None:
            missing.append("one of --goal-joints --goal-position")
        if missing:
            parser.error(f"the following arguments are required: {', '.join(missing)}")
        if args.threshold is None:
            args.threshold = PlanSettings().laco_threshold
        return None
    for flag in ("--frame", "--rig", "--joint-topic", "--color-topic"):
        if getattr(args, flag[2:].replace("-", "_")) is not None:
            raise ExampleError(f"{flag}: goes with --episode, --recording or --realsense, not --example")
    example = load_example()
    args.prompt = example.prompt if args.prompt is None else args.prompt
    args.model = example.model_dir if args.model is None else args.model
    args.out = EXAMPLE_OUT if args.out is None else args.out
    args.threshold = example.laco_threshold if args.threshold is None else args.threshold
    if args.start_joints is None:
        args.start_joints = example.start
    if args.goal_joints is None and args.goal_position is None:
        args.goal_position = list(example.goal.position)
        args.goal_axis = list(example.goal.axis) if args.goal_axis is None else args.goal_axis
    return example.frame_source()


def frame_scores(model, frame, episode, prompt: str, allowed) -> dict:
    """How well ``model``, conditioned on ``frame`` and ``prompt``, decides the episode's labelled states:
    the share it gets right (``agreement``), the balanced accuracy, the share of states that collide."""
    laco = LacoCollision.from_model(model, frame, prompt)
    predicted = laco.prob(np.asarray(episode.joints, dtype=np.float64)) > DECISION
    _, y_l = collision_labels(episode.object_collision, episode.table_collision, allowed)
    rates = [float((predicted[y_l == label] == label).mean()) for label in (True, False) if (y_l == label).any()]
    return dict(states=len(y_l), agreement=round(float((predicted == y_l).mean()), 6),
                balanced_accuracy=round(float(np.mean(rates)), 6), collision_rate=round(float(y_l.mean()), 6),
                decision_threshold=DECISION)


def score_example(example: Example, model=None) -> dict:
    """``frame_scores`` of the example's model (or ``model``) on its frame and prompt, from the folder alone."""
    from lapp_model import load  # heavy: torch, only when the example is scored

    model = load(example.model_dir) if model is None else model
    episode = read_episode(example.frame_path)
    frame = example.frame_source().read().frame
    return frame_scores(model, frame, episode, example.record["conditioned_prompt"], example.record["allowed"])


def _known(values) -> list[float | None]:
    """Distances as the writer takes them: None where the reader gave NaN (unknown)."""
    return [None if np.isnan(v) else float(v) for v in values]


def cut_to_one_frame(episode, index: int, path: Path, producer: dict[str, str]) -> None:
    """``path``: frame ``index`` of ``episode`` (colour, depth, segmentation, camera, capture joints) and all its
    labelled states, written by ``EpisodeWriter``. Joints are the reader's float32 values: within 1e-7 rad of
    those labelled."""
    image = episode.images[index]
    labels = ContactTable(object_collision=episode.object_collision.tolist(),
                          object_distance=[_known(row) for row in episode.object_distance],
                          table_collision=episode.table_collision.tolist(),
                          table_distance=_known(episode.table_distance))
    with EpisodeWriter(path, episode.scene, producer) as writer:
        writer.write_image(image.data, image.format, camera=image.camera, timestamp_ns=image.timestamp_ns,
                           depth_mm=image.depth_mm, segmentation=image.segmentation,
                           capture_joints=image.capture_joints,
                           capture_time_offset_ns=image.capture_time_offset_ns or 0)
        writer.write_states(np.asarray(episode.joints, dtype=np.float64), labels,
                            [int(t) for t in episode.state_timestamps_ns])


def _package_version() -> str:
    try:
        return version("lapp")
    except PackageNotFoundError:
        return "0.0.0+local"


def try_episode(path: Path, model, config: ExampleConfig) -> tuple[dict | None, str]:
    """(the example's record, "") when the episode at ``path`` makes one (the module docstring), else (None, why)."""
    episode = read_episode(path)
    spec = episode.scene
    if not episode.images or episode.images[0].depth_mm is None:
        return None, "frame 0 has no depth"
    generator = ProblemGenerator(TASK, config.seed, ProblemScenes([(path.stem, spec)]), config.problem)
    try:
        problem = generator.problem(0)
    except Exception as exc:  # noqa: BLE001 - a scene that poses no problem is passed over
        return None, f"no {TASK} problem: {one_line(exc)}"
    frame = EpisodeFrame(path, 0).read().frame
    scores = frame_scores(model, frame, episode, problem.prompt, problem.allowed)
    if scores["agreement"] < config.min_agreement or scores["balanced_accuracy"] < config.min_balanced_accuracy:
        return None, (f"the model scores {scores['agreement']:.3f} agreement, {scores['balanced_accuracy']:.3f} "
                      f"balanced accuracy (needs {config.min_agreement}, {config.min_balanced_accuracy})")
    goal, prompt = position_goal(problem), user_prompt(problem.prompt)
    result = plan(frame, prompt, goal, model, start=problem.start, settings=PlanSettings(
        laco_threshold=config.laco_threshold, torch_threads=1))
    with World(spec) as world:
        verdict = judge_plan(problem, result, world, goal, config.tip_tolerance)
    if not verdict["success"]:
        return None, f"the plan fails: {verdict['reason']}"
    record = dict(schema=EXAMPLE_SCHEMA, prompt=prompt, conditioned_prompt=result.conditioned_prompt,
                  allowed=[int(i) for i in problem.allowed], start=problem.start.tolist(),
                  goal=dict(kind="position", position=list(goal.position), axis=list(goal.axis)),
                  settings=dict(laco_threshold=config.laco_threshold),
                  frame=dict(file=FRAME_FILE, index=0, episode=path.name, episode_sha256=episode.sha256,
                             scene_id=path.stem, render_split=spec.render_split),
                  problem=dict(task=TASK, seed=config.seed, problem_id=problem.problem_id, target=problem.target,
                               target_category=spec.objects[problem.target].category),
                  score=dict(scores, min_agreement=config.min_agreement,
                             min_balanced_accuracy=config.min_balanced_accuracy),
                  check=dict(status=result.status, judged=verdict["reason"], success=verdict["success"],
                             tip_error_mm=round(verdict["tip_error_m"] * 1000, 2), waypoints=len(result.waypoints),
                             samples=len(result.trajectory.t), duration_s=round(result.trajectory.duration, 3)))
    return record, ""


def _folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def build_example(model_dir: Path, episodes: Path, out: Path, config: ExampleConfig | None = None) -> dict:
    """Make the example in ``out`` from the model at ``model_dir`` and the first episode of ``episodes`` that
    passes (the module docstring); its record. None passing is an ``ExampleError`` and ``out`` is untouched."""
    from lapp_model import load  # heavy: torch, only once the arguments are checked

    config = config or ExampleConfig()
    model_dir, episodes, out = Path(model_dir), Path(episodes), Path(out)
    if not episodes.is_dir():
        raise ExampleError(f"--episodes {episodes}: not a folder")
    candidates = sorted(episodes.glob("*.mcap"))[: config.max_candidates]
    if not candidates:
        raise ExampleError(f"--episodes {episodes}: no episode (*.mcap)")
    model = load(model_dir)
    passed_over = []
    for path in candidates:
        record, why = try_episode(path, model, config)
        if record is not None:
            break
        log.info("%s: passed over: %s", path.name, why)
        passed_over.append(dict(episode=path.name, reason=why))
    else:
        first = passed_over[0]
        raise ExampleError(f"--episodes {episodes}: none of the {len(candidates)} episode(s) tried makes an example "
                           f"with {model_dir} (first, {first['episode']}: {first['reason']}); nothing written")
    record.update(passed_over=passed_over, model=dict(model_record(model_dir, model), directory=MODEL_FOLDER,
                                                      source=str(model_dir)),
                  producer=dict(package="lapp", version=_package_version(), stage="example"))
    staging = partial_path(out)
    shutil.rmtree(staging, ignore_errors=True)
    try:
        (staging / MODEL_FOLDER).mkdir(parents=True)
        for f in sorted(p for p in model_dir.iterdir() if p.is_file()):
            shutil.copyfile(f, staging / MODEL_FOLDER / f.name)
        producer = dict(version=_package_version(), stage="example", config_hash=record["frame"]["episode_sha256"],
                        source_episode=record["frame"]["episode"])
        cut_to_one_frame(read_episode(candidates[len(passed_over)]), 0, staging / FRAME_FILE, producer)
        write_json_strict(staging / EXAMPLE_FILE, record)
        again = score_example(load_example(staging), model)  # what a user's copy will score, from the files alone
        if again["agreement"] != record["score"]["agreement"]:
            raise ExampleError(f"{staging}: the written example scores {again['agreement']}, not "
                               f"{record['score']['agreement']}: the frame did not survive the cut")
        size = _folder_bytes(staging)
        if size > config.max_bytes:
            raise ExampleError(f"{out}: the example is {size} bytes, over --max-bytes {config.max_bytes}")
        old = tmp_path(out)
        if out.exists():
            out.rename(old)
        staging.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return record


def parser():
    p = command_parser("planning.example", __doc__)
    d = ExampleConfig()
    p.add_argument("--model", type=Path, required=True, help="the RGB-D model to ship (an export folder)")
    p.add_argument("--episodes", type=Path, required=True, help="a folder of held-out scenes' episodes")
    p.add_argument("--out", type=Path, default=EXAMPLE_DIR, help=f"the example folder (default {EXAMPLE_DIR})")
    p.add_argument("--min-agreement", type=float, default=d.min_agreement,
                   help=f"share of the frame's labelled states decided right (default {d.min_agreement})")
    p.add_argument("--min-balanced-accuracy", type=float, default=d.min_balanced_accuracy,
                   help=f"(default {d.min_balanced_accuracy})")
    p.add_argument("--max-candidates", type=int, default=d.max_candidates,
                   help=f"episodes tried, by name (default {d.max_candidates})")
    p.add_argument("--max-bytes", type=int, default=d.max_bytes, help=f"the folder's size limit (default {d.max_bytes})")
    p.add_argument("--threshold", type=float, default=d.laco_threshold,
                   help=f"the plan's LACO threshold (default {d.laco_threshold}, plan_eval's)")
    p.add_argument("--seed", type=int, default=d.seed, help="the problem's seed (default 0)")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress; tracebacks with errors")
    return p


@user_errors
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.verbose, level=logging.WARNING, verbose_level=logging.INFO, timestamps=False)
    config = ExampleConfig(min_agreement=args.min_agreement, min_balanced_accuracy=args.min_balanced_accuracy,
                           max_candidates=args.max_candidates, max_bytes=args.max_bytes, seed=args.seed,
                           laco_threshold=args.threshold)
    record = build_example(args.model, args.episodes, args.out, config)
    score = record["score"]
    print(f"example: {record['frame']['episode']} frame 0, {record['prompt']!r}, agreement {score['agreement']:.3f} "
          f"(balanced {score['balanced_accuracy']:.3f}) on {score['states']} states -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
