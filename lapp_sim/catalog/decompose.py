"""Convex decomposition of a closed triangle mesh into parts whose union covers it exactly.

Collision parts must be convex, and a collision label is only trustworthy if the parts
contain the whole solid (a gap is a missed collision). So rather than clustering vertices
and hoping the hulls overlap, we split *space*: k-means on points sampled inside the solid
gives centroids, their Voronoi cells tile space, and each part is the convex hull of
(solid ∩ cell). The cells cover the solid, so the hulls do too, by construction; the price
is some over-approximation where a cell's share of the solid is not itself convex, which
the refinement (split the worst-fitting cell, repeat) spends the part budget on reducing.

The hull of (solid ∩ cell) is computed exactly, without Boolean operations: its vertices can
only be (a) mesh vertices inside the cell, (b) mesh edges crossing a cell face, (c) mesh
faces crossing a cell edge, or (d) cell vertices inside the solid. Clipping every mesh
triangle against the cell (Sutherland-Hodgman) yields (a)-(c); (d) comes from the cell
polytope's vertices tested for containment.
"""

from __future__ import annotations

import numpy as np

DEFAULT_PARTS = 16
"""Enough cells for a bunny's ears and feet to get their own parts, few enough for speed."""

INTERIOR_SAMPLES = 6000
"""Points drawn in the bounding box; those inside the solid drive the k-means."""

INITIAL_PARTS = 4
"""Cells of the first, coarse k-means tiling; refinement splits cells from there."""

KMEANS_ITERATIONS = 50

_PLANE_EPS = 1e-12
"""Signed distances within this of a plane count as on it when clipping."""

_BOX_PAD = 0.05
"""Relative padding of the bounding box that closes the outer Voronoi cells."""

_WINDING_CHUNK = 256
"""Points per vectorised winding-number batch (bounds memory to chunk x faces x 3 floats)."""

_MIN_HULL_VOLUME_FRACTION = 1e-6
"""A part smaller than this fraction of the solid is a numerical sliver and is dropped."""


def _mesh(vertices: np.ndarray, faces: np.ndarray):
    import trimesh  # heavy: trimesh, only when a mesh is decomposed (the catalog stays light)

    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, dtype=np.float64), faces=np.asarray(faces), process=True)
    if not mesh.is_watertight:
        raise ValueError("convex_decomposition: the mesh must be closed (watertight) to define a solid")
    return mesh


def _winding_numbers(mesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point (1 inside a closed mesh, 0 outside).

    Summed solid angles (Van Oosterom & Strackee) are exact for a closed surface and, unlike
    ray casting, have no special cases for rays grazing an edge; vectorised, they are also
    several times faster than ``trimesh.contains`` for a few thousand points.
    """
    tris = mesh.triangles
    out = np.empty(len(points))
    for start in range(0, len(points), _WINDING_CHUNK):
        p = points[start:start + _WINDING_CHUNK]
        a, b, c = (tris[None, :, k, :] - p[:, None, :] for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", a, c) * lb
               + np.einsum("pfi,pfi->pf", b, c) * la)
        out[start:start + _WINDING_CHUNK] = np.abs(2.0 * np.arctan2(num, den).sum(axis=1)) / (4.0 * np.pi)
    return out


def points_inside(mesh, points: np.ndarray) -> np.ndarray:
    """Which points lie inside the closed ``mesh`` (a ``trimesh.Trimesh``)."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    return _winding_numbers(mesh, np.asarray(points, dtype=np.float64)) > 0.5


def _interior_samples(mesh, count: int, n_parts: int, rng: np.random.Generator) -> np.ndarray:
    lo, hi = mesh.bounds
    pts = rng.uniform(lo, hi, size=(count, 3))
    inside = pts[points_inside(mesh, pts)]
    if len(inside) < n_parts:
        raise ValueError(f"convex_decomposition: only {len(inside)} of {count} samples fell inside the solid")
    return inside


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; empty clusters are dropped."""
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min(((points[:, None, :] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    centres_arr = np.asarray(centres)
    for _ in range(KMEANS_ITERATIONS):
        labels = np.argmin(((points[:, None, :] - centres_arr[None]) ** 2).sum(-1), axis=1)
        updated = np.array([points[labels == j].mean(axis=0) for j in range(len(centres_arr)) if np.any(labels == j)])
        if updated.shape == centres_arr.shape and np.allclose(updated, centres_arr):
            break
        centres_arr = updated
    return centres_arr


def _cell_halfspaces(centres: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Planes n . x <= d bounding the Voronoi cell of ``centres[i]``."""
    others = np.delete(centres, i, axis=0)
    normals = others - centres[i]
    offsets = np.einsum("ij,ij->i", normals, (others + centres[i]) / 2.0)
    return normals, offsets


def _clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex planar polygon with normal . x <= offset."""
    if len(poly) == 0:
        return poly
    dist = poly @ normal - offset
    out = []
    for j in range(len(poly)):
        a, b = poly[j], poly[(j + 1) % len(poly)]
        da, db = dist[j], dist[(j + 1) % len(poly)]
        if da <= _PLANE_EPS:
            out.append(a)
        if (da < -_PLANE_EPS and db > _PLANE_EPS) or (da > _PLANE_EPS and db < -_PLANE_EPS):
            out.append(a + (b - a) * (da / (da - db)))
    return np.asarray(out).reshape(-1, 3)


def _surface_in_cell(mesh, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Every vertex of the mesh surface clipped to the cell (types a, b, c)."""
    dist = mesh.vertices @ normals.T - offsets  # (n_vertices, n_planes)
    tri_dist = dist[mesh.faces]  # (n_faces, 3, n_planes)
    outside = np.any(np.all(tri_dist > _PLANE_EPS, axis=1), axis=1)
    inside = np.all(tri_dist <= _PLANE_EPS, axis=(1, 2))
    pts = [mesh.vertices[np.unique(mesh.faces[inside])]]
    for f in np.nonzero(~outside & ~inside)[0]:
        poly = mesh.vertices[mesh.faces[f]]
        for p in np.nonzero(np.any(tri_dist[f] > _PLANE_EPS, axis=0))[0]:
            poly = _clip_polygon(poly, normals[p], offsets[p])
            if len(poly) == 0:
                break
        pts.append(poly)
    return np.vstack(pts)


def _cell_vertices_inside(mesh, centre: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Vertices of the (box-closed) Voronoi cell that lie inside the solid (type d)."""
    from scipy.spatial import HalfspaceIntersection  # heavy: scipy.spatial, only when a mesh is decomposed

    lo, hi = mesh.bounds
    pad = _BOX_PAD * float(np.max(hi - lo))
    eye = np.eye(3)
    box_n = np.vstack([eye, -eye])
    box_d = np.concatenate([hi + pad, -(lo - pad)])
    all_n, all_d = np.vstack([normals, box_n]), np.concatenate([offsets, box_d])
    cell = HalfspaceIntersection(np.column_stack([all_n, -all_d]), centre)
    verts = cell.intersections
    return verts[points_inside(mesh, verts)]


def _cell_part(mesh, centres: np.ndarray, i: int, min_volume: float) -> tuple[np.ndarray | None, float]:
    """Hull vertices and volume of (solid ∩ cell i); ``None`` for an empty or flat share."""
    from scipy.spatial import ConvexHull, QhullError  # heavy: scipy.spatial, only when a mesh is decomposed

    normals, offsets = _cell_halfspaces(centres, i)
    pts = np.vstack([_surface_in_cell(mesh, normals, offsets),
                     _cell_vertices_inside(mesh, centres[i], normals, offsets)])
    if len(pts) < 4:
        return None, 0.0
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return None, 0.0  # flat sliver of the solid: nothing with volume to cover
    if hull.volume < min_volume:
        return None, 0.0
    return pts[hull.vertices], float(hull.volume)


def _nearest(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return np.argmin(((points[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)


def convex_decomposition(vertices: np.ndarray, faces: np.ndarray, n_parts: int = DEFAULT_PARTS,
                         seed: int = 0) -> list[np.ndarray]:
    """Convex parts (each an M x 3 array of hull vertices) whose union contains the solid.

    Starts from a coarse k-means tiling and repeatedly splits the cell whose hull most
    over-approximates its share of the solid (hull volume minus the volume its interior
    samples stand for), so parts go where the shape is least convex (ears, feet) rather
    than being spread evenly through the bulk.
    """
    from scipy.spatial import ConvexHull  # heavy: scipy.spatial, only when a mesh is decomposed

    if n_parts < 1:
        raise ValueError(f"convex_decomposition.n_parts: must be >= 1, got {n_parts}")
    mesh = _mesh(vertices, faces)
    if n_parts == 1:
        return [mesh.vertices[ConvexHull(mesh.vertices).vertices]]
    rng = np.random.default_rng(seed)
    samples = _interior_samples(mesh, INTERIOR_SAMPLES, n_parts, rng)
    volume_per_sample = float(np.prod(mesh.extents)) / INTERIOR_SAMPLES
    min_volume = _MIN_HULL_VOLUME_FRACTION * mesh.volume
    centres = _kmeans(samples, min(n_parts, INITIAL_PARTS), rng)
    while True:
        cells = [_cell_part(mesh, centres, i, min_volume) for i in range(len(centres))]
        if len(centres) >= n_parts:
            break
        counts = np.bincount(_nearest(samples, centres), minlength=len(centres))
        excess = np.array([vol for _, vol in cells]) - counts * volume_per_sample
        worst = int(np.argmax(excess))
        members = samples[_nearest(samples, centres) == worst]
        halves = _kmeans(members, 2, rng) if len(members) >= 2 else members[:1]
        if len(halves) < 2:
            break  # nothing left to split
        centres = np.vstack([np.delete(centres, worst, axis=0), halves])
    return [pts for pts, _ in cells if pts is not None]
