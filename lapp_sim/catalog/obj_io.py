"""A minimal Wavefront OBJ reader that keeps the file's objects (``o`` records) apart.

pybullet_data's VHACD files store one convex hull per ``o`` object; trimesh would merge or
re-split them by connectivity, so we read the few records we need ourselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ObjObject:
    name: str
    vertices: np.ndarray
    """(N, 3) vertices referenced by this object's faces (compacted)."""
    faces: np.ndarray
    """(M, 3) triangles indexing ``vertices`` (polygons are fan-triangulated)."""


def _index(token: str, n_vertices: int) -> int:
    """0-based vertex index of an OBJ face token (``v``, ``v/vt``, ``v//vn``, negatives relative)."""
    value = int(token.split("/")[0])
    return value - 1 if value > 0 else n_vertices + value


def read_obj(path: Path) -> list[ObjObject]:
    """The objects of an OBJ file, in file order; faces before any ``o`` form one object."""
    vertices: list[list[float]] = []
    objects: list[tuple[str, list[list[int]]]] = []
    for line_no, line in enumerate(Path(path).read_text().splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "v":
            vertices.append([float(t) for t in tokens[1:4]])
        elif tokens[0] == "o":
            objects.append((" ".join(tokens[1:]), []))
        elif tokens[0] == "f":
            if not objects:
                objects.append(("", []))
            idx = [_index(t, len(vertices)) for t in tokens[1:]]
            if len(idx) < 3:
                raise ValueError(f"{path}:{line_no}: face with fewer than 3 vertices")
            objects[-1][1].extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    all_vertices = np.asarray(vertices, dtype=np.float64)
    result = []
    for name, faces in objects:
        if not faces:
            continue
        face_arr = np.asarray(faces, dtype=np.int64)
        used, compact = np.unique(face_arr, return_inverse=True)
        result.append(ObjObject(name, all_vertices[used], compact.reshape(face_arr.shape)))
    if not result:
        raise ValueError(f"{path}: no faces found")
    return result
