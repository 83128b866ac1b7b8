"""Your own objects in the twin: a rig file's mesh entries made into categories of the catalog's kind.

A twin is only a twin of *your* table if its objects are the ones on it. The catalog's YCB twins
cover the paper's objects; anything else is a mesh you have (a scan, a CAD export, a model from the
web) given in the rig file's ``objects`` beside catalog names (``lapp_sim.rig``)::

    objects:
      - mustard                       # a catalog category
      - name: blue widget box         # your own object
        mesh: meshes/widget.obj       # OBJ, STL, PLY or GLB, relative to the rig file (trimesh reads it)
        scale: 0.001                  # metres per mesh unit (default 1.0: the mesh is in metres)
        colour: blue                  # a colour name of lapp_data.colours, or RGB [r, g, b] in 0..1
        synonyms: [widget, gadget]    # other words for it (default none)
        up: z                         # the mesh's up axis: z (default) or y (glTF / GLB's convention)

Each becomes a ``Category`` (split ``real_twin``: a real object twinned, as the YCB ones) whose one
geometry is the mesh, upright, scaled, its footprint centred on the origin and resting at z = 0:
collision parts by the catalog's own convex decomposition (``catalog.decompose``, cached on disk by
the file's content as the bunny's is, ``catalog.hull_cache``), one hull when the mesh is convex
already, and the convex hull (a covering, so no collision is missed) when the mesh is not closed and
so has no inside to decompose; the mesh itself is what is rendered (``Category.visual_mesh``). Its
name and synonyms are phrases of the vocabulary of every scene it appears in (``catalog.vocabulary``
once the rig is read), so twin scenes' prompts name it by your words and a model fine-tuned on them
learns those words.

What is refused, in one line naming the rig file and ``objects[i]``'s field: a mesh file that is
missing, empty, not a mesh or over ``lapp_data.bounds.MAX_MESH_FACES``; a bounding box over
``MAX_EXTENT`` or under ``MIN_EXTENT`` at the given scale (a mesh in millimetres is the usual mistake,
and the message says so with the scale to set); a name or synonym the catalog already uses (a
held-out class's, ``mug``, is refused as a held-out catalog name is: twin scenes are training data).
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np

# the module itself: a test may replace its function to prove that the cache is read (as catalog.meshes does)
import lapp_sim.catalog.decompose as decompose  # noqa: PLR0402
from lapp_data.bounds import MAX_MESH_FACES
from lapp_data.cache import cache_dir
from lapp_data.cli import one_line
from lapp_data.colours import COLOUR_NAMES, PALETTE
from lapp_data.files import sha256_file, write_text_atomic
from lapp_data.language import normalise_phrase
from lapp_data.specs import SpecError
from lapp_sim.catalog import CATALOG, Category
from lapp_sim.catalog.hull_cache import cached_parts
from lapp_sim.catalog.meshes import Y_UP_TO_Z_UP
from lapp_sim.catalog.shapes import convex
from lapp_sim.geometry import ObjectGeometry

log = logging.getLogger(__name__)

MESH_FORMATS = {".obj": "OBJ", ".stl": "STL", ".ply": "PLY", ".glb": "GLB"}
"""What trimesh reads for us, by file suffix."""
MAX_EXTENT = 1.0
"""m: a tabletop object's bounding box is well under a metre; over it, the units are wrong."""
MIN_EXTENT = 0.01
"""m: under a centimetre the D435 (and the RGB-D model's 1.5 cm cells) cannot see it."""
SIZE_TOLERANCE = 0.02
"""``Category.size_range`` is the object's largest extent +-2%, as for the YCB twins: it does not vary."""
RECIPE_VERSION = 1
"""Bump when the canonical placement or the collision recipe changes, so old cache entries are not reused."""


class UserObjectError(SpecError):
    """A rig's own object that cannot be used; the message names the field (the rig adds its file)."""


@dataclass(frozen=True)
class UserObject:
    """One mesh entry of a rig file's ``objects`` (module docstring)."""

    name: str
    """What prompts call it; a phrase of the vocabulary, so no catalog name and no comma."""
    mesh: str
    """OBJ / STL / PLY / GLB file, relative to the rig file's folder (or absolute)."""
    scale: float = 1.0
    """Metres per mesh unit: 0.001 for a mesh in millimetres."""
    colour: str | tuple[float, float, float] = "gray"
    """A colour name (``lapp_data.colours``) or RGB in 0..1; prompts say the nearest colour name."""
    synonyms: tuple[str, ...] = ()
    up: Literal["z", "y"] = "z"
    """The mesh's up axis (glTF, and so GLB, is y-up)."""
    mesh_sha256: str = field(default="", init=False)
    """The mesh file's checksum, set when the rig is read: part of the rig's record, so a changed mesh
    changes the config hash of everything rendered from it (reruns redo it)."""

    def __post_init__(self) -> None:
        name = normalise_phrase(self.name)
        if not name:
            raise UserObjectError("name: must not be empty")
        object.__setattr__(self, "name", name)
        for what, phrase in (("name", name), *((f"synonyms[{i}]", s) for i, s in enumerate(self.synonyms))):
            if "," in phrase:
                raise UserObjectError(f"{what}: {phrase!r} holds a comma, which separates a prompt's phrases")
            if not normalise_phrase(phrase):
                raise UserObjectError(f"{what}: must not be empty")
        object.__setattr__(self, "synonyms", tuple(normalise_phrase(s) for s in self.synonyms))
        if len(set(self.synonyms) | {name}) != len(self.synonyms) + 1:
            raise UserObjectError(f"synonyms: {list(self.synonyms)} repeat a phrase or the name {name!r}")
        if not self.mesh.strip():
            raise UserObjectError("mesh: must name a mesh file (OBJ, STL, PLY or GLB)")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise UserObjectError(f"scale: must be a positive number (metres per mesh unit), got {self.scale}")
        if isinstance(self.colour, str):
            if self.colour not in COLOUR_NAMES:
                raise UserObjectError(f"colour: {self.colour!r} is not one of {', '.join(COLOUR_NAMES)} "
                                      f"(or give RGB [r, g, b] in 0..1)")
        elif not all(0.0 <= c <= 1.0 for c in self.colour):
            hint = ": divide 0..255 values by 255" if all(0.0 <= c <= 255.0 for c in self.colour) else ""
            raise UserObjectError(f"colour: RGB values must lie in 0..1, got {list(self.colour)}{hint}")

    @property
    def colour_name(self) -> str:
        """The colour prompts say: the given name, or the palette's nearest to the given RGB."""
        if isinstance(self.colour, str):
            return self.colour
        rgb = np.asarray(self.colour)
        return min(COLOUR_NAMES, key=lambda n: float(np.sum((np.asarray(PALETTE[n]) - rgb) ** 2)))

    @property
    def rgb(self) -> tuple[float, float, float] | None:
        return None if isinstance(self.colour, str) else tuple(float(c) for c in self.colour)


def catalog_name_conflict(phrase: str) -> str | None:
    """Why ``phrase`` cannot name a rig's own object (a catalog phrase), or None."""
    key = normalise_phrase(phrase)
    for cat in CATALOG.values():
        if key in {normalise_phrase(p) for p in (*cat.all_names, *cat.descriptions)}:
            if cat.split == "held_out":
                return (f"{phrase!r} names the held-out class {cat.name!r} (lapp_sim.catalog, split held_out): twin "
                        f"scenes are training data, and the class is kept out of training for the unseen-class "
                        f"test; choose another name")
            return (f"{phrase!r} already names the catalog category {cat.name!r}: list {cat.name!r} as a catalog "
                    f"name instead, or choose another name")
    return None


def check_names(entry: UserObject) -> None:
    """The entry's name and synonyms are not catalog phrases (``UserObjectError`` naming the field)."""
    for what, phrase in (("name", entry.name), *((f"synonyms[{i}]", s) for i, s in enumerate(entry.synonyms))):
        conflict = catalog_name_conflict(phrase)
        if conflict is not None:
            raise UserObjectError(f"{what}: {conflict}")


def _size_problem(extents: np.ndarray, scale: float) -> str | None:
    """Why a bounding box of ``extents`` (m, at ``scale``) is no tabletop object, with the likely fix."""
    largest = float(np.max(extents))
    if MIN_EXTENT <= largest <= MAX_EXTENT:
        return None
    box = " x ".join(f"{e:.4g}" for e in extents)
    what = "over" if largest > MAX_EXTENT else "under"
    bound = MAX_EXTENT if largest > MAX_EXTENT else MIN_EXTENT
    hint = ""
    for factor, unit in ((0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches")):
        if largest > MAX_EXTENT and MIN_EXTENT <= largest * factor <= MAX_EXTENT:
            hint = f"; looks like {unit}: set scale: {scale * factor:.6g}"
            break
    if not hint and scale != 1.0 and MIN_EXTENT <= largest / scale <= MAX_EXTENT:
        hint = "; at scale 1 it is a plausible size: the mesh looks like metres already, set scale: 1"
    return (f"the bounding box at scale {scale:g} is {box} m, {what} {bound:g} m (a tabletop object lies "
            f"between {MIN_EXTENT:g} and {MAX_EXTENT:g} m){hint}")


def read_mesh(path: Path):
    """One triangle mesh from ``path`` (every part of a scene file concatenated), or ``UserObjectError``."""
    import trimesh  # heavy: trimesh, only when a rig names its own meshes

    kind = MESH_FORMATS.get(path.suffix.lower())
    if kind is None:
        raise UserObjectError(f"mesh: {path}: not a mesh file trimesh reads here (.obj, .stl, .ply, .glb)")
    if not path.is_file():
        raise UserObjectError(f"mesh: {path}: {'is a folder, not a file' if path.is_dir() else 'no such file'}")
    if path.stat().st_size == 0:
        raise UserObjectError(f"mesh: {path}: the file is empty")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises whatever its format's parser raises  # noqa: BLE001
        raise UserObjectError(f"mesh: {path}: not a readable {kind} mesh ({one_line(exc)})") from None
    faces = len(getattr(mesh, "faces", ()))
    if not isinstance(mesh, trimesh.Trimesh) or faces == 0:
        raise UserObjectError(f"mesh: {path}: holds no triangles (not a {kind} mesh, or an empty one)")
    MAX_MESH_FACES.check(faces, f"mesh: {path}", UserObjectError)
    if not np.all(np.isfinite(mesh.vertices)):
        raise UserObjectError(f"mesh: {path}: has non-finite vertex coordinates")
    return mesh


def canonical_mesh(mesh, entry: UserObject):
    """The mesh upright, in metres, its footprint centred on the origin and its lowest point at z = 0."""
    out = mesh.copy()
    if entry.up == "y":
        transform = np.eye(4)
        transform[:3, :3] = Y_UP_TO_Z_UP
        out.apply_transform(transform)
    out.apply_scale(entry.scale)
    lo, hi = out.bounds
    out.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return out


def collision_hulls(mesh, source: Path, recipe: str) -> list[np.ndarray]:
    """Convex parts covering ``mesh`` (canonical): one hull for a convex mesh, the catalog's decomposition
    (cached) for a closed one, the hull for an open one (no inside to decompose: a covering)."""
    if mesh.is_convex:
        return [np.asarray(mesh.convex_hull.vertices)]
    if not mesh.is_watertight:
        log.warning("%s is not a closed mesh: its collision geometry is its convex hull (a covering)", source)
        return [np.asarray(mesh.convex_hull.vertices)]
    return cached_parts(source, recipe, lambda: decompose.convex_decomposition(
        mesh.vertices, mesh.faces, decompose.DEFAULT_PARTS, 0))


def _visual_obj(mesh, source_sha: str, recipe: str) -> str:
    """The canonical mesh as an OBJ with normals in the cache (pybullet draws a mesh from a file)."""
    key = hashlib.sha256(f"{source_sha}|{recipe}".encode()).hexdigest()[:24]
    path = cache_dir("user_meshes") / f"{key}.obj"
    if not path.exists():
        normals = mesh.vertex_normals
        lines = ["o user_object"] + [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
        lines += [f"vn {x:.6g} {y:.6g} {z:.6g}" for x, y, z in normals]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (mesh.faces + 1)]
        write_text_atomic(path, "\n".join(lines) + "\n")
    return str(path)


def _fixed_geometry(geometry: ObjectGeometry, rng: np.random.Generator) -> ObjectGeometry:
    """A real object does not vary: every instance is the one geometry (``rng`` unused)."""
    del rng
    return geometry


def user_category(entry: UserObject, path: Path) -> Category:
    """The entry's ``Category`` from its mesh at ``path`` (checked); sets ``entry.mesh_sha256``."""
    mesh = read_mesh(path)
    canonical = canonical_mesh(mesh, entry)
    problem = _size_problem(np.asarray(canonical.extents), entry.scale)
    if problem is not None:
        raise UserObjectError(f"mesh: {path}: {problem}")
    sha = sha256_file(path)
    object.__setattr__(entry, "mesh_sha256", sha)
    recipe = (f"user_object v{RECIPE_VERSION} up={entry.up} scale={entry.scale!r} "
              f"convex_decomposition parts={decompose.DEFAULT_PARTS} seed=0")
    geometry = ObjectGeometry(tuple(convex(h) for h in collision_hulls(canonical, path, recipe)))
    largest = float(np.max(canonical.extents))
    return Category(name=entry.name, synonyms=entry.synonyms, descriptions=(), palette=(entry.colour_name,),
                    size_range=(largest * (1.0 - SIZE_TOLERANCE), largest * (1.0 + SIZE_TOLERANCE)),
                    split="real_twin", build_fn=partial(_fixed_geometry, geometry),
                    source=f"user mesh {entry.mesh} (sha256 {sha[:12]}, scale {entry.scale:g})",
                    rgb=entry.rgb, visual_mesh=_visual_obj(canonical, sha, recipe))


__all__ = ["MAX_EXTENT", "MESH_FORMATS", "MIN_EXTENT", "UserObject", "UserObjectError",
           "catalog_name_conflict", "check_names", "read_mesh", "user_category"]
