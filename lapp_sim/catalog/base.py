"""What a catalog category is: names for language, a palette, a split, and a generator.

A category turns an integer instance id into an exact geometry (``ObjectGeometry``); the
same id always gives the same object, so a ``SceneSpec`` needs only (category, instance)
to rebuild it. Instance ids below ``HELD_OUT_INSTANCE_START`` are "seen" instances (used
for training scenes), ids at or above it are held out for the unseen-instance test split.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from lapp_data.colours import COLOUR_NAMES
from lapp_data.splits import CategorySplit
from lapp_sim.geometry import ObjectGeometry

HELD_OUT_INSTANCE_START = 1_000_000
"""Instance ids >= this are held-out instances; ids in [0, this) are seen instances."""

BuildFn = Callable[[np.random.Generator], ObjectGeometry]
"""Turns a seeded generator into one instance's geometry."""


@dataclass(frozen=True)
class Category:
    name: str
    """Default prompt name (the paper's class name where the class is shared)."""
    synonyms: tuple[str, ...]
    descriptions: tuple[str, ...]
    palette: tuple[str, ...]
    """Colour names (from ``lapp_data.colours``) this category's objects may be painted."""
    size_range: tuple[float, float]
    """Bounds (m) on the largest extent of any instance."""
    split: CategorySplit
    build_fn: Callable[[np.random.Generator], ObjectGeometry] = field(repr=False, compare=False)
    source: str = "procedural"
    """``procedural`` or the pybullet_data file the geometry comes from."""
    variant_for: Optional[Callable[[int], BuildFn]] = field(default=None, repr=False, compare=False)
    """Optional: picks the builder for an instance id, for categories that mix sources
    (e.g. a mesh instance among procedural ones). ``None``: every instance uses ``build_fn``."""
    rgb: Optional[tuple[float, float, float]] = None
    """The object's true colour, when it has one a palette name only approximates (a rig's own object
    given as RGB, ``lapp_sim.user_objects``): scenes paint it this, the palette name is what prompts say.
    ``None``: the palette colour's RGB."""
    visual_mesh: Optional[str] = field(default=None, compare=False)
    """An OBJ file of what the object looks like, in the object frame at scale 1 (a rig's own mesh,
    ``lapp_sim.user_objects``), rendered instead of the collision parts. ``None``: the parts are drawn."""

    def __post_init__(self) -> None:
        unknown = [c for c in self.palette if c not in COLOUR_NAMES]
        if unknown:
            raise ValueError(f"Category {self.name!r}.palette: unknown colours {unknown}")
        lo, hi = self.size_range
        if not 0 < lo <= hi:
            raise ValueError(f"Category {self.name!r}.size_range: need 0 < min <= max, got {self.size_range}")

    def build(self, instance: int) -> ObjectGeometry:
        """The exact geometry of one instance (deterministic in ``instance``)."""
        if instance < 0:
            raise ValueError(f"instance: must be >= 0, got {instance} for category {self.name!r}")
        rng = np.random.default_rng([_stable_hash(self.name), int(instance)])
        build_fn = self.build_fn if self.variant_for is None else self.variant_for(int(instance))
        return build_fn(rng)

    @staticmethod
    def is_held_out_instance(instance: int) -> bool:
        return instance >= HELD_OUT_INSTANCE_START

    def sample_instance(self, rng: np.random.Generator, held_out: bool = False) -> int:
        start = HELD_OUT_INSTANCE_START if held_out else 0
        return int(start + rng.integers(0, HELD_OUT_INSTANCE_START))

    @property
    def all_names(self) -> tuple[str, ...]:
        return (self.name, *self.synonyms)


def _stable_hash(text: str) -> int:
    """A process-independent integer for seeding (Python's ``hash`` is salted per process)."""
    return zlib.crc32(text.encode("utf-8"))
