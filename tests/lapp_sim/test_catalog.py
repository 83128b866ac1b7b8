"""The object catalog: splits, geometry conventions, engine compatibility, language, caching."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from lapp_data.colours import COLOUR_NAMES
from lapp_sim.catalog import (
    CATALOG,
    HELD_OUT_INSTANCE_START,
    categories_in_split,
    decompose,
    get_category,
    hull_cache,
    meshes,
)
from lapp_sim.catalog.base import Category
from lapp_sim.catalog.registry import check_categories
from lapp_sim.catalog.shapes import exact_bounds
from lapp_sim.catalog.ycb import REAL_DIMENSIONS
from lapp_sim.geometry import ObjectGeometry, Primitive, quat_to_matrix

PAPER_TRAIN = {"airplane", "chair", "pot", "boat", "laptop", "bus", "cap", "bottle"}
PAPER_HELD_OUT = {"basket", "mug", "train", "bag", "can"}
REAL_TWINS = {"spam", "cheez-it", "pringles", "windex", "mustard", "bleach"}

INSTANCES = [*range(10), *(HELD_OUT_INSTANCE_START + k for k in range(10))]
"""20 seeds per category, half of them held-out instance ids (7 and 1_000_007 are mesh mugs)."""

EXACT_TOL = 1e-9
MESH_TOL = 1e-6
"""Triangulated parts are inscribed in the exact ones; their extreme z still lands on 0."""

CENTRE_FRACTION = 0.02
"""|triangulated bounds centre xy| must be below this fraction of the largest extent."""


@pytest.fixture(scope="module", autouse=True)
def _private_cache(tmp_path_factory):
    """Keep the test run's decompositions out of the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LAPP_CACHE_DIR", str(tmp_path_factory.mktemp("lapp_cache")))
        meshes.canonical_mesh.cache_clear()
        yield
    meshes.canonical_mesh.cache_clear()


@pytest.fixture(scope="module")
def builds() -> dict[str, list[ObjectGeometry]]:
    return {name: [cat.build(i) for i in INSTANCES] for name, cat in CATALOG.items()}


# -- registry ------------------------------------------------------------------------------

def test_catalog_has_all_splits_with_paper_classes():
    assert len(CATALOG) >= 24
    by_split = {split: {c.name for c in categories_in_split(split)} for split in ("train", "held_out", "real_twin")}
    procedural = {n for n, c in CATALOG.items() if c.source.startswith("procedural")}
    assert by_split["train"] & procedural == PAPER_TRAIN
    assert by_split["held_out"] & procedural == PAPER_HELD_OUT
    assert by_split["real_twin"] == REAL_TWINS
    assert {"duck", "teddy bear", "soccer ball"} <= by_split["train"]
    assert {"lego brick", "bunny"} <= by_split["held_out"]
    assert sum(len(v) for v in by_split.values()) == len(CATALOG)
    assert list(CATALOG) == [c.name for c in CATALOG.values()]


def test_unknown_names_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown category 'nope'; known: airplane"):
        get_category("nope")
    with pytest.raises(ValueError, match="unknown category split 'test'"):
        categories_in_split("test")
    assert get_category("mug") is CATALOG["mug"]


def test_names_synonyms_and_descriptions_are_unique():
    seen: dict[str, str] = {}
    descriptions: set[str] = set()
    for cat in CATALOG.values():
        assert len(cat.synonyms) >= 2 and len(cat.descriptions) >= 2, cat.name
        for phrase in cat.all_names:
            key = phrase.strip().lower()
            assert key not in seen, f"{phrase!r} of {cat.name!r} also belongs to {seen.get(key)!r}"
            seen[key] = cat.name
        for text in cat.descriptions:
            assert text.strip().lower() not in descriptions, text
            descriptions.add(text.strip().lower())


def test_registry_check_rejects_a_shared_synonym():
    mug = CATALOG["mug"]
    clash = Category(name="cup holder", synonyms=("coffee mug", "holder"), descriptions=("a", "b"),
                     palette=("red",), size_range=(0.1, 0.2), split="train", build_fn=mug.build_fn)
    with pytest.raises(ValueError, match="'coffee mug' already used by 'mug'"):
        check_categories([mug, clash])


def test_paper_prompt_phrases_are_kept():
    assert {"hat", "snapback"} <= set(CATALOG["cap"].synonyms)
    assert {"aircraft", "airliner"} <= set(CATALOG["airplane"].synonyms)
    assert {"sailboat", "cruise ship"} <= set(CATALOG["boat"].synonyms)
    assert {"water bottle", "bottle container"} <= set(CATALOG["bottle"].synonyms)
    assert {"laptop computer", "electronic device"} <= set(CATALOG["laptop"].synonyms)
    assert {"planter", "plant stand"} <= set(CATALOG["pot"].synonyms)
    assert "omnibus" in CATALOG["bus"].synonyms
    assert "object that takes flight" in CATALOG["airplane"].descriptions


def test_palettes():
    for cat in CATALOG.values():
        assert cat.palette and set(cat.palette) <= set(COLOUR_NAMES), cat.name
        if cat.split == "real_twin":
            assert len(cat.palette) == 1, cat.name
        else:
            assert len(cat.palette) >= 4, cat.name
    assert CATALOG["cheez-it"].palette == ("red",) and CATALOG["mustard"].palette == ("yellow",)
    assert CATALOG["spam"].palette == ("blue",) and CATALOG["bleach"].palette == ("white",)


# -- geometry conventions ------------------------------------------------------------------

def _check_part(part: Primitive) -> None:
    # Rebuilding runs Primitive's own validation; a unit quaternion and finite pose are ours.
    Primitive(part.kind, part.position, part.orientation, part.half_extents, part.radius, part.length, part.vertices)
    assert np.all(np.isfinite(part.position))
    assert abs(np.linalg.norm(part.orientation) - 1.0) < 1e-9


@pytest.mark.parametrize("name", list(CATALOG))
def test_instances_follow_the_frame_and_size_conventions(name, builds):
    cat = CATALOG[name]
    lo_size, hi_size = cat.size_range
    for instance, geom in zip(INSTANCES, builds[name]):
        assert geom.parts, (name, instance)
        for part in geom.parts:
            _check_part(part)
        lo, hi = exact_bounds(geom)
        largest = float(np.max(hi - lo))
        assert lo_size - EXACT_TOL <= largest <= hi_size + EXACT_TOL, (name, instance, largest)
        assert abs(lo[2]) < EXACT_TOL, (name, instance, lo[2])
        assert np.all(np.abs((lo[:2] + hi[:2]) / 2) < EXACT_TOL), (name, instance)
        mesh_lo, mesh_hi = geom.bounds()
        assert abs(mesh_lo[2]) < MESH_TOL, (name, instance, mesh_lo[2])
        assert np.all(np.abs((mesh_lo[:2] + mesh_hi[:2]) / 2) < CENTRE_FRACTION * largest), (name, instance)
        assert np.all(mesh_hi - mesh_lo <= hi - lo + EXACT_TOL)


@pytest.mark.parametrize("name", list(CATALOG))
def test_instances_are_deterministic_and_varied(name, builds):
    cat = CATALOG[name]
    prints = [g.fingerprint() for g in builds[name]]
    assert [cat.build(i).fingerprint() for i in INSTANCES[:3]] == prints[:3]
    if cat.split == "real_twin":
        assert len(set(prints)) == 1, name  # a real object does not vary
    else:
        assert len(set(prints)) == len(prints), name


def test_real_twins_have_real_dimensions(builds):
    for name, dims in REAL_DIMENSIONS.items():
        lo, hi = exact_bounds(builds[name][0])
        np.testing.assert_allclose(hi - lo, dims, atol=EXACT_TOL, err_msg=name)


def test_mug_mixes_mesh_and_procedural_instances():
    mesh_ids = [7, 17, HELD_OUT_INSTANCE_START + 7]
    for i in mesh_ids:
        assert len(get_category("mug").build(i).parts) == len(meshes.canonical_mesh("mug").hulls)
        assert all(p.kind == "convex" for p in get_category("mug").build(i).parts)
    assert any(p.kind == "cylinder" for p in get_category("mug").build(3).parts)


# -- engines -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pybullet_client():
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    yield pb, client
    pb.disconnect(client)


def _pybullet_shape(pb, client, part: Primitive) -> int:
    frame = dict(collisionFramePosition=list(part.position), collisionFrameOrientation=list(part.orientation),
                 physicsClientId=client)
    if part.kind == "box":
        return pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(part.half_extents), **frame)
    if part.kind == "sphere":
        return pb.createCollisionShape(pb.GEOM_SPHERE, radius=part.radius, **frame)
    if part.kind == "cylinder":
        return pb.createCollisionShape(pb.GEOM_CYLINDER, radius=part.radius, height=part.length, **frame)
    if part.kind == "capsule":
        return pb.createCollisionShape(pb.GEOM_CAPSULE, radius=part.radius, height=part.length, **frame)
    return pb.createCollisionShape(pb.GEOM_MESH, vertices=part.vertices.tolist(), **frame)


def _fcl_object(part: Primitive):
    import fcl

    if part.kind == "box":
        shape = fcl.Box(*(2.0 * np.asarray(part.half_extents)))
    elif part.kind == "sphere":
        shape = fcl.Sphere(part.radius)
    elif part.kind == "cylinder":
        shape = fcl.Cylinder(part.radius, part.length)
    elif part.kind == "capsule":
        shape = fcl.Capsule(part.radius, part.length)
    else:
        import trimesh

        hull = trimesh.convex.convex_hull(part.vertices)
        faces = np.column_stack([np.full(len(hull.faces), 3), hull.faces]).ravel()
        shape = fcl.Convex(hull.vertices, len(hull.faces), faces)
    return fcl.CollisionObject(shape, fcl.Transform(quat_to_matrix(part.orientation), np.asarray(part.position)))


def _fcl_touches(obj, point: np.ndarray) -> bool:
    import fcl

    probe = fcl.CollisionObject(fcl.Sphere(1e-4), fcl.Transform(np.eye(3), point))
    return fcl.collide(obj, probe, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


@pytest.mark.parametrize("name", list(CATALOG))
def test_parts_load_in_pybullet_and_fcl(name, builds, pybullet_client):
    pb, client = pybullet_client
    geoms = builds[name][:1] + ([get_category("mug").build(7)] if name == "mug" else [])
    for geom in geoms:
        far = exact_bounds(geom)[1] + 1.0
        for part in geom.parts:
            assert part.to_trimesh().volume > 0, (name, part.kind)
            assert _pybullet_shape(pb, client, part) >= 0, (name, part.kind)
            obj = _fcl_object(part)
            # A part contains its own frame origin (a convex part is posed at its centroid).
            assert _fcl_touches(obj, np.asarray(part.position)), (name, part.kind)
            assert not _fcl_touches(obj, far), (name, part.kind)


# -- bunny decomposition and its cache -----------------------------------------------------

def _covered(hulls: list[np.ndarray], points: np.ndarray, tol: float = 1e-7) -> np.ndarray:
    from scipy.spatial import ConvexHull

    inside = np.zeros(len(points), dtype=bool)
    for h in hulls:
        eq = ConvexHull(h).equations
        inside |= np.all(points @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


def test_bunny_decomposition_is_cached_and_read_back(monkeypatch):
    # Uses the module's private cache: the first call computes the entry unless an earlier
    # test's bunny build already did; either way the second call must only read it.
    cache_root = Path(os.environ["LAPP_CACHE_DIR"])
    source = meshes.SOURCES["bunny"]
    first = meshes.source_hulls(source)
    entries = list((cache_root / hull_cache.CACHE_KIND).glob("bunny-*.npz"))
    assert len(entries) == 1 and not list(cache_root.rglob(".*.tmp-*"))

    def fail(*args, **kwargs):
        raise AssertionError("decomposition ran again instead of reading the cache")

    monkeypatch.setattr(decompose, "convex_decomposition", fail)
    second = meshes.source_hulls(source)
    assert len(second) == len(first)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)


def test_bunny_hulls_cover_the_mesh():
    import trimesh

    from lapp_sim.catalog.obj_io import read_obj

    template = meshes.canonical_mesh("bunny")
    assert 8 <= len(template.hulls) <= 16
    original = read_obj(meshes.pybullet_data_path(meshes.SOURCES["bunny"].file))[0]
    vertices = template.to_canonical(original.vertices)
    assert _covered(list(template.hulls), vertices).mean() >= 0.95
    mesh = trimesh.Trimesh(vertices, original.faces)
    rng = np.random.default_rng(0)
    probes = rng.uniform(*mesh.bounds, size=(2000, 3))
    probes = probes[decompose.points_inside(mesh, probes)]
    assert _covered(list(template.hulls), probes).mean() >= 0.99
    # Canonical frame: largest extent 1, resting on z = 0, footprint centred.
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    assert abs(np.max(hi - lo) - 1.0) < 1e-9 and abs(lo[2]) < 1e-9


def test_hull_cache_recovers_from_corruption_and_concurrent_writers(tmp_path, monkeypatch):
    monkeypatch.setenv("LAPP_CACHE_DIR", str(tmp_path / "cache"))
    source = tmp_path / "thing.obj"
    source.write_text("v 0 0 0\n")
    parts = [np.random.default_rng(1).normal(size=(8, 3))]
    calls = []

    def compute():
        calls.append(1)
        return parts

    results: list[list[np.ndarray]] = []
    threads = [threading.Thread(target=lambda: results.append(hull_cache.cached_parts(source, "r1", compute)))
               for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 8 and all(np.array_equal(r[0], parts[0]) for r in results)
    path = hull_cache.cache_path(source, "r1")
    assert path.is_file() and not list(path.parent.glob(".*.tmp-*"))

    calls.clear()
    assert np.array_equal(hull_cache.cached_parts(source, "r1", compute)[0], parts[0]) and not calls
    path.write_bytes(b"not a zip file")
    assert np.array_equal(hull_cache.cached_parts(source, "r1", compute)[0], parts[0]) and calls
    # A different recipe or different source bytes is a different entry.
    assert hull_cache.cache_path(source, "r2") != path
    source.write_text("v 1 0 0\n")
    assert hull_cache.cache_path(source, "r1") != path
    assert isinstance(path, Path)
