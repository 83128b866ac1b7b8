"""A planning run's settings (``RunConfig``), their checks, and the key a result row is filed under.

Its own module because three others read it and none should need the rest: the command lines
build and check a ``RunConfig`` from flags and files, ``planning.solve`` plans by it, and the
journal keeps a row only while ``config_key`` of the rerun's settings is the one the row was
written under, so the key must depend on exactly what can change a row and nothing else.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lapp_data.bounds import MAX_COLLISION_ROWS, MAX_PROBLEM_ATTEMPTS, MAX_PROBLEMS, MAX_WAYPOINTS, MAX_WORKERS
from lapp_data.files import sha256_file
from lapp_data.specs import SpecError
from lapp_sim.depth_noise import DEPTH_NOISE_PRESETS
from lapp_sim.ompl_space import OMPL_PLANNERS
from lapp_sim.proxy_real import TRUTH_SUFFIX
from planning.collision import LACO_CONSTRAINTS, GroundTruthConfig
from planning.judge import JudgeConfig
from planning.ompl_planner import OmplPlannerConfig
from planning.problems import ProblemConfig
from planning.trajopt import TrajOptConfig
from planning.types import check_field

PLANNERS = ("trajopt", *OMPL_PLANNERS)
COLLISIONS = ("ground_truth", "laco")

ROW_FORMAT = 4
"""The result row's columns, in the key: rows of an older format (2 added ``violation`` and
``through_target``, 3 ``render_split``, 4 ``refused`` and ``unknown_names``) are planned again, never
mixed with new ones in a summary."""
RESUME_NEUTRAL_FIELDS = ("problems", "workers")
"""``RunConfig`` fields that cannot change any problem's row: a rerun that changes only these
keeps the finished rows (more problems plan only the new ones, fewer keep the first ones)."""


@dataclass(frozen=True)
class RunConfig:
    seed: int = 0
    problems: int = 10
    scenes: str | None = None
    """Shard directory whose test-split scenes are used; None = fresh held-out-class scenes."""
    truth: str | None = None
    """A folder of true scenes for the recordings of ``scenes`` (``make_proxy_real``'s
    ``NAME.truth.json``): the problems are then its held-out recordings (``real_test``), posed in and
    judged by each one's true scene while LACO reads the recording's frame. None: simulated test scenes."""
    model: str | None = None
    """Exported LACO model directory (``lapp_model.load``): needed for ``laco``; with the ground
    truth it only adds LACO's per-waypoint probability to the recordings."""
    record: bool = True
    workers: int = 1
    torch_threads: int | None = 1
    """Threads for LACO's forward/backward (None = torch's default). One by default: LACO's calls
    are many and small, and with two OpenMP threads on a busy 2-core machine each op waits for a
    descheduled thread (measured 150x slower under a concurrent training job)."""
    trajopt: TrajOptConfig = field(default_factory=TrajOptConfig)
    laco_trajopt: TrajOptConfig | None = None
    """TrajOpt settings with LACO (None = ``trajopt``)."""
    laco_constraint: str = "prob"
    laco_threshold: float = 0.03
    """A state is free for the planner when LACO's P(forbidden collision) is below this. A
    classifier thresholded at 0.5 is right most often, but a planner must not trust a
    boundary that is only right on average: TrajOpt stops at the first path LACO calls free
    and checks discrete waypoints. On the default dataset's test scenes the RGB-D model at 0.5
    (30 problems per task) passed reach_nolang 50 %, push_1lang 67 % and the wrong-prompt
    control 30 %; at 0.1 / 0.03 (12 problems) 100 / 100 %, 83 / 92 % and 50 / 92 %;
    reach_1lang 100 % at each. The ground truth's 3 cm ``d_safe`` plays the same part."""
    allow_unknown: bool = False
    """LACO: plan a prompt's phrase that matches no trained name (``planning.unknown_names``) as given.
    False: a push naming one is refused (status ``unknown_name``), any other task plans without it."""
    support_plane_margin: float | None = 0.01
    """LACO with an RGB-D model: TrajOpt and the sampling planners also keep the arm this far (m)
    above the table plane the model's front end measured (``planning.support_plane``, which says
    why); None = LACO alone. An RGB model measures no plane and always plans with LACO alone."""
    depth_noise: str = "d435"
    """An RGB-D model on sampled scenes: the depth noise of the rendered frame
    (``lapp_sim.depth_noise`` preset, as ``sim_render --depth-noise``). Dataset scenes carry theirs."""
    sampling: OmplPlannerConfig = field(default_factory=OmplPlannerConfig)
    """The sampling planners' settings (``rrtconnect``, ``rrtstar``; the planner is the run's)."""
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    sampling_margin: float = 0.01
    """Ground-truth ``margin`` (m) for sampling planners: clear between their motion checks."""
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    judge: JudgeConfig = field(default_factory=JudgeConfig)

    def __post_init__(self) -> None:
        """The run's own ranges (the nested configs check theirs): one rule for code, files and flags."""
        check_field(self.seed >= 0, "seed", "must be >= 0", self.seed)
        check_field(self.problems >= 1, "problems", "must be >= 1 (problems per task)", self.problems)
        MAX_PROBLEMS.check(self.problems, "problems", SpecError)  # the job list is built up front
        check_field(self.workers >= 1, "workers", "must be >= 1", self.workers)
        MAX_WORKERS.check(self.workers, "workers", SpecError)  # each a process with its own scene and model
        check_field(self.torch_threads is None or self.torch_threads >= 1, "torch_threads",
                    "must be >= 1, or null for torch's default", self.torch_threads)
        if self.torch_threads is not None:
            MAX_WORKERS.check(self.torch_threads, "torch_threads", SpecError)
        # the nested configs' counts whose classes (planning.collision, planning.problems) do not bound them
        for name, value, bound in nested_counts(self):
            bound.check(value, name, SpecError)
        check_field(self.laco_constraint in LACO_CONSTRAINTS, "laco_constraint",
                    f"must be one of {', '.join(LACO_CONSTRAINTS)}", self.laco_constraint)
        check_field(0 < self.laco_threshold < 1, "laco_threshold", "must lie in (0, 1)", self.laco_threshold)
        check_field(self.depth_noise in DEPTH_NOISE_PRESETS, "depth_noise",
                    f"must be one of {', '.join(DEPTH_NOISE_PRESETS)}", self.depth_noise)
        check_field(self.sampling_margin >= 0, "sampling_margin", "must be >= 0 (m)", self.sampling_margin)
        check_field(self.support_plane_margin is None or self.support_plane_margin >= 0, "support_plane_margin",
                    "must be >= 0 (m), or null for LACO alone", self.support_plane_margin)
        check_field(self.truth is None or self.scenes is not None, "truth",
                    "needs scenes (the shards holding the recordings' frames)", self.truth)


def nested_counts(cfg: RunConfig) -> tuple:
    """(field path, value, bound) of the nested counts ``RunConfig`` bounds itself."""
    return (("ground_truth.max_pairs", cfg.ground_truth.max_pairs, MAX_COLLISION_ROWS),
            ("problem.n_waypoints", cfg.problem.n_waypoints, MAX_WAYPOINTS),
            ("problem.attempts_per_scene", cfg.problem.attempts_per_scene, MAX_PROBLEM_ATTEMPTS),
            ("problem.max_scenes_per_problem", cfg.problem.max_scenes_per_problem, MAX_PROBLEM_ATTEMPTS))


def config_dict(cfg: RunConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg), default=str))


def config_key(cfg: RunConfig, task: str, planner: str, collision: str) -> str:
    """What a result row depends on, hashed: the row format, every setting but ``RESUME_NEUTRAL_FIELDS``,
    the combo, and the contents (not just the paths) of the model and the scene shards."""
    settings = {k: v for k, v in config_dict(cfg).items() if k not in RESUME_NEUTRAL_FIELDS}
    data = dict(row_format=ROW_FORMAT, settings=settings, task=task, planner=planner,
                collision=collision, model=_file_digest(Path(cfg.model) / "config.json") if cfg.model else None,
                # the card lists every shard's sha256
                scenes=_file_digest(Path(cfg.scenes) / "manifest.json") if cfg.scenes else None,
                truth=_folder_digest(Path(cfg.truth)) if cfg.truth else None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:KEY_HEX_DIGITS]


KEY_HEX_DIGITS = 16


def _file_digest(path: Path) -> str | None:
    return sha256_file(path) if path.is_file() else None


def _folder_digest(folder: Path) -> str:
    """The names and contents of a folder's true scenes (``--truth``)."""
    files = sorted(folder.glob(f"*{TRUTH_SUFFIX}"))
    return hashlib.sha256(json.dumps([(f.name, sha256_file(f)) for f in files]).encode()).hexdigest()
