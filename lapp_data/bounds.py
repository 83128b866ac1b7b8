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


def depth_of(document: object) -> int:
    """How deeply ``document`` (parsed JSON / YAML: dicts, lists, scalars) nests; a scalar is 0.

    Walks with an explicit stack, not by recursion, so it measures the documents it exists to refuse."""
    deepest, stack = 0, [(document, 0)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(node, (list, tuple)) else None
        if children is None:
            continue
        deepest = max(deepest, depth + 1)
        if deepest > MAX_NESTING_DEPTH.limit:
            return deepest  # deep enough to refuse; no need to walk the rest
        stack.extend((child, depth + 1) for child in children)
    return deepest


__all__ = ["MAX_ATTENTION_HEADS", "MAX_DOCUMENT_BYTES", "MAX_FRAMES_PER_SCENE", "MAX_IMAGE_SIDE",
           "MAX_MODEL_PARAMETERS", "MAX_NESTING_DEPTH", "MAX_NETWORK_DEPTH", "MAX_NETWORK_WIDTH", "MAX_POINTS",
           "MAX_PREVIEW_SCENES", "MAX_PROBLEMS", "MAX_SCENES", "MAX_STATES_PER_SCENE", "MAX_STATE_DIM", "MAX_STRING_LENGTH", "MAX_TOKENS",
           "Bound", "depth_of"]
