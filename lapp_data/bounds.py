"""The upper bounds of every size a file or a flag can set, declared once.

A size read from a file or a flag is untrusted until checked: a rig's ``render_size: [64000,
48000]`` crashed the renderer without a word, an export's ``d_model: 200000`` tried to allocate
480 GB before its weights were looked at, ``--problems 1000000000`` built a job list that did not
fit in memory, and a manifest nested 100,000 levels deep broke the reader with ``RecursionError``.
Each bound below is checked where the value enters (the strict spec reader ``lapp_data.specs``,
the rig, the export's ``load``, the stages' flags), before anything is allocated from it, and an
error names the file, the field and the bound::

    configs/rigs/x.yaml: camera.render_size: 64000 px is over the bound of 4096 (lapp_data.bounds.MAX_IMAGE_SIDE)

The values are generous for real use (the paper-scale preset ``params_paper.yaml`` is far inside
every one) and far below anything that allocates tens of GB. Raise one here, with its reason,
when real data needs it; never add a second, local limit for the same size.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    """An upper bound: its constant's name (for the message), the largest value allowed, a unit."""

    name: str
    limit: int
    unit: str = ""

    def check(self, value: float, field: str, error: type[Exception]) -> None:
        """Raise ``error`` (the caller's error type) naming ``field`` when ``value`` is over the bound.

        ``field`` is what the message starts with: a field path (``render_size``), a flag
        (``--scenes``) or a file and field (``models/x/config.json: network.d_model``)."""
        if value > self.limit:
            raise error(f"{field}: {self.describe(value)}")

    def describe(self, value: float) -> str:
        """``64000 px is over the bound of 4096 (lapp_data.bounds.MAX_IMAGE_SIDE)``."""
        return f"{value}{self._unit} is over the bound of {self.limit} ({__name__}.{self.name})"

    def exceeded(self, what: str) -> str:
        """The message for a value known only to be too large: ``too deep to parse, over the bound of
        64 levels (lapp_data.bounds.MAX_NESTING_DEPTH)``."""
        return f"{what}, over the bound of {self.limit}{self._unit} ({__name__}.{self.name})"

    @property
    def _unit(self) -> str:
        return f" {self.unit}" if self.unit else ""


# -- images ------------------------------------------------------------------------------------
MAX_IMAGE_SIDE = Bound("MAX_IMAGE_SIDE", 4096, "px")
"""Width or height of any image rendered, recorded or fed to an encoder. RealSense streams go up
to 1920 x 1080 (colour) and 1280 x 720 (depth); 4096 covers them with room to spare, and a
4096 x 4096 RGB-D frame is about 100 MB, where the rig's [64000, 48000] crashed the renderer."""

# -- networks (an export's config.json, a training config) -------------------------------------
MAX_NETWORK_WIDTH = Bound("MAX_NETWORK_WIDTH", 8192)
"""Any width of a network or an encoder (``d_model``, token dims, MLP hidden sizes, scratch
encoder widths). The paper's largest is its 4096-wide state MLP; CLIP ViT-bigG's tokens are
1664 wide. One 8192 x 8192 layer is 256 MB in float32; the 200,000 of the issue was 480 GB."""
MAX_NETWORK_DEPTH = Bound("MAX_NETWORK_DEPTH", 64)
"""Layers of any stack (transformer layers, point layers, the entries of an MLP's hidden sizes).
The paper uses 4; a 64-layer stack of the widest layers is still a model one can hold."""
MAX_ATTENTION_HEADS = Bound("MAX_ATTENTION_HEADS", 256)
"""Attention heads of any layer (the paper: 16)."""
MAX_TOKENS = Bound("MAX_TOKENS", 4096, "tokens")
"""Tokens per prompt (``context_length``: CLIP's 77, the scratch tower's 32) and anchor phrases of
an RGB-D model (the training vocabulary: some hundreds of category and colour phrases)."""
MAX_STATE_DIM = Bound("MAX_STATE_DIM", 64)
"""Joints of a robot's configuration (the xArm7: 7)."""
MAX_POINTS = Bound("MAX_POINTS", 65536, "points")
"""Scene points a network keeps or compares (``near_points``, ``neighbours``): a padded training
frame has 384; 65536 is a 256 x 256 image's every pixel."""
MAX_MODEL_PARAMETERS = Bound("MAX_MODEL_PARAMETERS", 1_000_000_000, "parameters")
"""Elements of all the tensors of one weights file (4 GB in float32: twice the whole of CLIP ViT-L/14,
over ten times the paper's LACO), checked on the file's header before a tensor is read; and what a
scratch encoder's layers may hold, checked on its config before it is built."""

# -- counts of data (flags, configs) ----------------------------------------------------------
MAX_SCENES = Bound("MAX_SCENES", 1_000_000, "scenes")
"""Scenes of one rendering, recording or preview run (and the index of its first scene). The
paper's training set is 5,000 scenes; a million is two hundred times that."""
MAX_PREVIEW_SCENES = Bound("MAX_PREVIEW_SCENES", 256, "scenes")
"""Scenes (and columns) of one preview grid: every tile is in one PNG held in memory, and 256 tiles
of colour, depth and mask make a grid of about 100 MB, more than one can look at (``params.yaml``: 6)."""
MAX_STATES_PER_SCENE = Bound("MAX_STATES_PER_SCENE", 100_000, "states")
"""Labelled joint configurations per scene (the paper: about 40; ``params.yaml``: 160)."""
MAX_FRAMES_PER_SCENE = Bound("MAX_FRAMES_PER_SCENE", 1000, "frames")
"""Camera frames per scene (the paper's real scenes: 20 to 30 images). Each is an image, up to
``MAX_IMAGE_SIDE`` square, so this bound times that one is what a scene can hold."""
MAX_PROBLEMS = Bound("MAX_PROBLEMS", 100_000, "problems")
"""Planning problems per task (the paper-scale preset plans 100); each is a job with a scene, and
the job list of a run is built up front."""

# -- counts of a config's loops and buffers (sim_render, planning and training configs) ---------
MAX_OBJECTS_PER_SCENE = Bound("MAX_OBJECTS_PER_SCENE", 64, "objects")
"""Objects of one sampled scene (``sampler.max_objects``; the paper: 2 to 5). Each is a pybullet body
and a column of every label table, and placing them is quadratic in their number."""
MAX_PLACEMENT_ATTEMPTS = Bound("MAX_PLACEMENT_ATTEMPTS", 2000, "attempts")
"""Placement attempts of a scene's objects (``sampler.max_placement_attempts``: 200). The attempts
nest (each of a scene's, which builds a pybullet world, tries as many spots per object), so 2000
is some seconds per object and a minute per scene where 10**6 was hours."""
MAX_GOAL_POOL = Bound("MAX_GOAL_POOL", 100_000, "configurations")
"""Uniform configurations of one goal pool (``configurations.goal_pool_size``: 4096), whose forward
kinematics are one numpy batch: about 100 MB at this bound."""
MAX_GOAL_POOLS = Bound("MAX_GOAL_POOLS", 1000, "pools")
"""Goal pools drawn per scene at most (``configurations.max_goal_pools``: 16; about 3 are used)."""
MAX_PLANS_PER_SCENE = Bound("MAX_PLANS_PER_SCENE", 1000, "plans")
"""Plans attempted per scene for its joint states (``configurations.max_plans``: 24)."""
MAX_PLAN_ITERATIONS = Bound("MAX_PLAN_ITERATIONS", 100_000, "iterations")
"""Iterations (or motion checks) of one sampling-planner plan: ``configurations.plan_iterations`` (60)
and ``plan_motion_checks`` (100), the planning run's ``sampling.max_iterations`` (4000),
``rrtstar_iterations`` (6000) and ``rrtstar_improve_iterations`` (300). An RRT* tree keeps a state per
iteration; 100,000 is minutes of one plan, where a few million are hours and a GB of tree."""
MAX_MESH_FACES = Bound("MAX_MESH_FACES", 50_000, "triangles")
"""Triangles of one of a rig's own object meshes (``lapp_sim.user_objects``): the convex decomposition's
winding numbers cost samples x triangles (about a GB of scratch memory at this bound); a finer scan is
decimated first (Blender's Decimate, MeshLab's quadric edge collapse)."""
MAX_DEPTH_PATCHES = Bound("MAX_DEPTH_PATCHES", 1000, "patches")
"""Depth dropout patches per frame (``depth_noise.patch_count``: 0 to 3), drawn and cleared one by one."""
MAX_WAYPOINTS = Bound("MAX_WAYPOINTS", 1000, "waypoints")
"""Waypoints of a TrajOpt trajectory (``trajopt.n_waypoints``, ``problem.n_waypoints``; the paper: 10):
each is 7 variables of every convex subproblem."""
MAX_SUBSTEPS = Bound("MAX_SUBSTEPS", 100, "substeps")
"""Constrained pieces of each TrajOpt segment (``trajopt.substeps``: 4): states constrained per
segment, each with its collision rows, in every convex subproblem."""
MAX_COLLISION_ROWS = Bound("MAX_COLLISION_ROWS", 1024, "rows")
"""Collision constraint rows per constrained state (``ground_truth.max_pairs``: 24)."""
MAX_SQP_ITERATIONS = Bound("MAX_SQP_ITERATIONS", 100, "iterations")
"""Each of TrajOpt's three nested loops (``trajopt.penalty_iterations``, ``convexify_iterations``,
``trust_iterations``; the paper: 5, 5, 2): at this bound a plan solves at most 10**6 subproblems."""
MAX_SOLVER_ITERATIONS = Bound("MAX_SOLVER_ITERATIONS", 10_000, "iterations")
"""Iterations of the convex solver per subproblem (``trajopt.solver_max_iters``: 100)."""
MAX_PROBLEM_ATTEMPTS = Bound("MAX_PROBLEM_ATTEMPTS", 1000, "attempts")
"""Tries to pose one planning problem: ``problem.attempts_per_scene`` (12) in each of at most
``problem.max_scenes_per_problem`` (40) scenes, each scene a fresh pybullet world."""
MAX_PHYSICS_STEPS = Bound("MAX_PHYSICS_STEPS", 100_000, "steps")
"""Simulation steps of a push's settling or holding (``judge.physics``: ``settle_time`` and
``hold_time`` times ``hz``: 72 and 120). 100,000 steps are about 7 minutes simulated at 240 Hz."""
MAX_WORKERS = Bound("MAX_WORKERS", 256, "workers")
"""Processes or threads one run starts (a planning run's ``workers`` and ``torch_threads``, a data
loader's ``num_workers``; the paper-scale preset: 16). Each process holds its own copy of the scene,
model or shard index: 256 is the cores of the largest single machines."""
MAX_BATCH_SIZE = Bound("MAX_BATCH_SIZE", 8192, "items")
"""Items of one batch: samples (``data.batch_size``: 32 to 64), or (image, prompt) contexts
(``data.contexts_per_batch``: 32 to 128, and ``contexts_per_image`` of each image). A batch of
8192 224 x 224 colour images is 1.2 GB."""
MAX_EVAL_SAMPLES = Bound("MAX_EVAL_SAMPLES", 10_000_000, "samples")
"""Samples a validation pass draws (``data.max_val_samples``: 5,000 to 50,000; the paper's whole val
split is about 200,000): their row indices are drawn up front (80 MB at the bound)."""

# -- documents (YAML and JSON files read: rigs, label files, configs, manifests) ----------------
MAX_DOCUMENT_BYTES = Bound("MAX_DOCUMENT_BYTES", 64 * 1024 * 1024, "bytes")
"""Size of one YAML or JSON document, checked before it is parsed. The largest the project
writes is a paper-scale manifest (a line per shard and per episode without a camera pose: a few
MB); a YAML parser holds many times a file's size in Python objects."""
MAX_NESTING_DEPTH = Bound("MAX_NESTING_DEPTH", 64, "levels")
"""Nesting of mappings and lists in a document. The deepest the project writes is under ten (a
manifest's ``counts.samples_by_n_conditioned.SPLIT.N``); parsers and readers recurse per level,
and 100,000 levels broke them with ``RecursionError``."""
MAX_STRING_LENGTH = Bound("MAX_STRING_LENGTH", 4096, "characters")
"""Length of any text field (a path, a prompt, a category, a note): 4096 is Linux's PATH_MAX, the
longest text a spec field names, and far past any prompt."""
MAX_DOCUMENT_NODES = Bound("MAX_DOCUMENT_NODES", 10_000_000, "nodes")
"""Mappings, lists and scalars of one document, counted as if its YAML aliases were expanded
(``measure``). The project's manifests hold about 600 and a paper-scale one some thousands; one
listing every episode of a ``MAX_SCENES`` run as skipped or without a camera pose (a few values
each) still fits. A YAML "billion laughs" of 300 bytes holds 9**9 = 387 million once expanded,
which every reader that walks, copies or prints it (a message quoting a wrong value) visits one by
one, for hours; 10 million is a few seconds of such a walk."""


def _children(node: object):
    """A container's (key, child) pairs; None for a scalar."""
    if isinstance(node, dict):
        return iter(node.items())
    if isinstance(node, (list, tuple)):
        return enumerate(node)
    return None


def measure(document: object) -> tuple[int, int, tuple]:
    """``(depth, nodes, crowded)`` of ``document`` (parsed JSON / YAML: dicts, lists, scalars).

    ``depth`` is how deeply it nests (a scalar is 0); past ``MAX_NESTING_DEPTH`` the walk stops and
    says ``MAX_NESTING_DEPTH.limit + 1``, and so does a container that holds itself (a YAML alias
    inside its own anchor: nested without end). ``nodes`` counts every container and scalar as if
    YAML's aliases were expanded, which is what a reader walking, copying or printing the document
    visits: a 300-byte "billion laughs" (an anchored list referenced 9 times, 9 levels deep) is 9**9
    of them. It is capped at ``MAX_DOCUMENT_NODES.limit + 1``, and when it is over the bound
    ``crowded`` is the path (keys and indices) of the smallest part of the document over it.

    One visit per distinct container (shared ones are counted from their first visit, by ``id``),
    with an explicit stack, not by recursion, so it measures the documents it exists to refuse."""
    top = _children(document)
    if top is None:
        return 0, 1, ()
    cap, too_deep = MAX_DOCUMENT_NODES.limit + 1, MAX_NESTING_DEPTH.limit + 1
    measured: dict[int, tuple[int, int]] = {}  # id -> (depth, nodes) of a container walked to its end
    stack = [(document, top, [0, 1])]  # (container, its pairs not yet seen, [deepest child, nodes])
    open_ids = {id(document)}
    while stack:
        node, pairs, totals = stack[-1]
        for _, child in pairs:
            below = _children(child)
            if below is None:
                totals[1] += 1
                continue
            if id(child) in measured:
                depth, nodes = measured[id(child)]
                if len(stack) + depth > MAX_NESTING_DEPTH.limit:
                    return too_deep, 0, ()
                totals[0], totals[1] = max(totals[0], depth), min(cap, totals[1] + nodes)
                continue
            if id(child) in open_ids or len(stack) + 1 > MAX_NESTING_DEPTH.limit:
                return too_deep, 0, ()  # a container inside itself, or deeper than any document may be
            open_ids.add(id(child))
            stack.append((child, below, [0, 1]))
            break
        else:
            stack.pop()
            open_ids.discard(id(node))
            measured[id(node)] = depth, nodes = totals[0] + 1, totals[1]
            if stack:
                parent = stack[-1][2]
                parent[0], parent[1] = max(parent[0], depth), min(cap, parent[1] + nodes)
    depth, nodes = measured[id(document)]
    return depth, nodes, (_crowded(document, measured) if nodes > MAX_DOCUMENT_NODES.limit else ())


def _crowded(document: object, measured: dict[int, tuple[int, int]]) -> tuple:
    """The path to the smallest part of ``document`` over ``MAX_DOCUMENT_NODES``: from the top, into
    the largest child for as long as that child alone is over the bound."""
    path, node = [], document
    while True:
        over = [(measured[id(child)][1], key, child) for key, child in _children(node)
                if id(child) in measured and measured[id(child)][1] > MAX_DOCUMENT_NODES.limit]
        if not over:
            return tuple(path)
        _, key, node = max(over, key=lambda entry: entry[0])
        path.append(key)


def depth_of(document: object) -> int:
    """How deeply ``document`` nests (``measure``'s depth): a scalar is 0, ``[{}]`` is 2."""
    return measure(document)[0]


__all__ = [
    "MAX_ATTENTION_HEADS",
    "MAX_BATCH_SIZE",
    "MAX_COLLISION_ROWS",
    "MAX_DEPTH_PATCHES",
    "MAX_DOCUMENT_BYTES",
    "MAX_DOCUMENT_NODES",
    "MAX_EVAL_SAMPLES",
    "MAX_FRAMES_PER_SCENE",
    "MAX_GOAL_POOL",
    "MAX_GOAL_POOLS",
    "MAX_IMAGE_SIDE",
    "MAX_MODEL_PARAMETERS",
    "MAX_NESTING_DEPTH",
    "MAX_NETWORK_DEPTH",
    "MAX_NETWORK_WIDTH",
    "MAX_OBJECTS_PER_SCENE",
    "MAX_PHYSICS_STEPS",
    "MAX_PLACEMENT_ATTEMPTS",
    "MAX_PLANS_PER_SCENE",
    "MAX_PLAN_ITERATIONS",
    "MAX_POINTS",
    "MAX_PREVIEW_SCENES",
    "MAX_PROBLEMS",
    "MAX_PROBLEM_ATTEMPTS",
    "MAX_SCENES",
    "MAX_SOLVER_ITERATIONS",
    "MAX_SQP_ITERATIONS",
    "MAX_STATES_PER_SCENE",
    "MAX_STATE_DIM",
    "MAX_STRING_LENGTH",
    "MAX_SUBSTEPS",
    "MAX_TOKENS",
    "MAX_WAYPOINTS",
    "MAX_WORKERS",
    "Bound",
    "depth_of",
    "measure",
]
