"""Categories whose geometry comes from meshes shipped in ``pybullet_data``.

pybullet_data is pip-installed with pybullet, so these shapes cost nothing to ship and are
real scanned or modelled objects rather than our own primitives. Collision parts are the
file's convex hulls (VHACD output) where it has them; the bunny is a single closed mesh, so
it is decomposed once (``decompose``) and cached on disk (``hull_cache``).

Each mesh is brought into the catalog frame once, as a *canonical* template: rotated
upright (pybullet_data's duck, teddy, lego brick and bunny are modelled y-up; the mug is
already z-up), rested on the table (footprint centre at the origin, lowest point z = 0), and
scaled to a largest extent of 1. An instance is that template with a small random per-axis
aspect jitter, scaled to a largest extent drawn uniformly from the category's size range.

Splits: duck, teddy bear and soccer ball are training categories; lego brick and bunny are
held out. The held-out pair are the two shapes least like anything in training (a studded
block and a long-eared animal), which is what a novel-category test should probe; the
training trio adds organic shapes (duck, teddy) and a sphere the procedural classes lack.

pybullet_data's mug (objects/mug_col.obj) is not a category of its own: it is one more
instance of the held-out procedural ``mug`` category, used for every instance id with
``instance % MESH_MUG_MODULUS == MESH_MUG_RESIDUE`` (see ``mug_variant``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial
from pathlib import Path

import numpy as np
import pybullet_data

# the module itself: `from lapp_sim.catalog import decompose` runs catalog/__init__, which imports this module
import lapp_sim.catalog.decompose as decompose  # noqa: PLR0402
from lapp_data.colours import COLOUR_NAMES
from lapp_data.splits import CategorySplit
from lapp_sim.catalog.base import BuildFn, Category
from lapp_sim.catalog.hull_cache import cached_parts
from lapp_sim.catalog.obj_io import read_obj
from lapp_sim.catalog.shapes import convex, fit_to_size, sphere
from lapp_sim.geometry import ObjectGeometry

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""A quarter turn about +x: takes a y-up model's +y onto +z (pybullet's lego.urdf uses the same)."""

Z_UP = np.eye(3)

ASPECT_JITTER = 0.05
"""Each axis of a mesh instance is stretched by a factor in [1 - this, 1 + this]."""

BUNNY_PARTS = decompose.DEFAULT_PARTS
BUNNY_SEED = 0
DECOMPOSITION_VERSION = 1
"""Bump when ``decompose.convex_decomposition`` changes, so old cache entries are not reused."""

MESH_MUG_MODULUS = 10
MESH_MUG_RESIDUE = 7
"""Mug instance ids with ``id % 10 == 7`` are pybullet_data's mug; the rest are procedural."""


def pybullet_data_path(relative: str) -> Path:
    path = Path(pybullet_data.getDataPath()) / relative
    if not path.is_file():
        raise ValueError(f"pybullet_data file {relative!r} not found at {path}; is pybullet installed?")
    return path


@dataclass(frozen=True)
class MeshSource:
    """How to turn one pybullet_data file into canonical convex parts."""

    file: str
    """Path relative to ``pybullet_data.getDataPath()``."""
    up: str
    """``"y"`` or ``"z"``: the model's up axis."""
    decompose: bool = False
    """True for a single closed mesh that must be split into convex parts first."""

    @property
    def rotation(self) -> np.ndarray:
        if self.up == "y":
            return Y_UP_TO_Z_UP
        if self.up == "z":
            return Z_UP
        raise ValueError(f"MeshSource({self.file!r}).up: expected 'y' or 'z', got {self.up!r}")


SOURCES: dict[str, MeshSource] = {
    "duck": MeshSource("duck_vhacd.obj", up="y"),
    "teddy bear": MeshSource("teddy2_VHACD_CHs.obj", up="y"),
    "lego brick": MeshSource("lego/lego_vhacd.obj", up="y"),
    "bunny": MeshSource("bunny.obj", up="y", decompose=True),
    "mug": MeshSource("objects/mug_col.obj", up="z"),
}


def bunny_recipe() -> str:
    return f"convex_decomposition v{DECOMPOSITION_VERSION} parts={BUNNY_PARTS} seed={BUNNY_SEED}"


def source_hulls(source: MeshSource) -> list[np.ndarray]:
    """Convex parts of a source in the file's own frame: its hulls, or a cached decomposition."""
    path = pybullet_data_path(source.file)
    objects = read_obj(path)
    if not source.decompose:
        return [obj.vertices for obj in objects]
    if len(objects) != 1:
        raise ValueError(f"{source.file}: expected one closed mesh to decompose, found {len(objects)} objects")
    mesh = objects[0]
    # Looked up through the module so a test can replace it and prove the cache is read.
    return cached_parts(path, bunny_recipe(),
                        lambda: decompose.convex_decomposition(mesh.vertices, mesh.faces, BUNNY_PARTS, BUNNY_SEED))


@dataclass(frozen=True)
class CanonicalMesh:
    """A source's convex parts upright, resting on the table, with largest extent 1."""

    hulls: tuple[np.ndarray, ...]
    rotation: np.ndarray
    offset: np.ndarray
    scale: float

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """Map points of the source file's frame into the canonical frame (as the hulls were)."""
        return (np.asarray(points, dtype=np.float64) @ self.rotation.T + self.offset) * self.scale


def make_canonical(hulls: list[np.ndarray], rotation: np.ndarray) -> CanonicalMesh:
    rotated = [np.asarray(h, dtype=np.float64) @ rotation.T for h in hulls]
    stacked = np.vstack(rotated)
    lo, hi = stacked.min(axis=0), stacked.max(axis=0)
    offset = np.array([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    scale = 1.0 / float(np.max(hi - lo))
    return CanonicalMesh(tuple((h + offset) * scale for h in rotated), rotation, offset, scale)


@lru_cache(maxsize=None)
def canonical_mesh(key: str) -> CanonicalMesh:
    """The canonical template of ``SOURCES[key]`` (computed once per process)."""
    try:
        source = SOURCES[key]
    except KeyError:
        raise ValueError(f"unknown mesh source {key!r}; known: {', '.join(SOURCES)}") from None
    return make_canonical(source_hulls(source), source.rotation)


def build_mesh_instance(key: str, size_range: tuple[float, float], rng: np.random.Generator) -> ObjectGeometry:
    """One instance: the canonical parts, aspect-jittered, scaled into ``size_range``."""
    template = canonical_mesh(key)
    stretch = 1.0 + rng.uniform(-ASPECT_JITTER, ASPECT_JITTER, size=3)
    target = float(rng.uniform(*size_range))
    return fit_to_size([convex(h * stretch) for h in template.hulls], target)


def build_soccer_ball(size_range: tuple[float, float], rng: np.random.Generator) -> ObjectGeometry:
    """soccerball.urdf collides as a sphere, so the twin is an exact sphere primitive."""
    return fit_to_size([sphere((0.0, 0.0, 0.0), 1.0)], float(rng.uniform(*size_range)))


def mug_variant(procedural_build: BuildFn, size_range: tuple[float, float], instance: int) -> BuildFn:
    """The builder for one mug instance: pybullet_data's mug or the procedural one."""
    if instance % MESH_MUG_MODULUS == MESH_MUG_RESIDUE:
        return partial(build_mesh_instance, "mug", size_range)
    return procedural_build


def _mesh_category(name: str, synonyms: tuple[str, ...], descriptions: tuple[str, ...],
                   size_range: tuple[float, float], split: CategorySplit) -> Category:
    return Category(name=name, synonyms=synonyms, descriptions=descriptions, palette=COLOUR_NAMES,
                    size_range=size_range, split=split, build_fn=partial(build_mesh_instance, name, size_range),
                    source=f"pybullet_data/{SOURCES[name].file}")


def mesh_categories() -> list[Category]:
    """The five pybullet_data categories: three for training, two held out."""
    return [
        _mesh_category("duck", ("rubber duck", "duckling", "toy duck"),
                       ("bath toy shaped like a bird", "small toy waterfowl"), (0.08, 0.14), "train"),
        _mesh_category("teddy bear", ("teddy", "stuffed bear", "plush bear"),
                       ("cuddly stuffed animal", "soft toy for children"), (0.10, 0.20), "train"),
        Category(name="soccer ball", synonyms=("football", "ball", "futbol"),
                 descriptions=("round ball for kicking", "sports ball used on the pitch"), palette=COLOUR_NAMES,
                 size_range=(0.08, 0.14), split="train", build_fn=partial(build_soccer_ball, (0.08, 0.14)),
                 source="pybullet_data/soccerball.urdf (sphere collision)"),
        _mesh_category("lego brick", ("lego", "building block", "toy brick"),
                       ("interlocking plastic construction piece", "studded toy building piece"),
                       (0.06, 0.12), "held_out"),
        _mesh_category("bunny", ("rabbit", "stanford bunny", "bunny rabbit"),
                       ("long-eared animal figurine", "small hopping animal"), (0.10, 0.18), "held_out"),
    ]
