"""On-disk cache of derived convex parts, keyed by the source file's content.

A decomposition takes a second or two and is a pure function of (source bytes, recipe), so
it is computed once and stored under ``lapp_data.cache.cache_dir`` (``$LAPP_CACHE_DIR`` or
``~/.cache/lapp``). The key is the source's SHA-256, so a different pybullet_data version
gets its own entry instead of a stale one. Several processes (data-generation workers) may
miss at once; each writes through ``lapp_data.files.write_bytes_atomic`` (a temporary file
named by its process, renamed into place), so a reader sees either no file or a complete
one, never a torn one. That temporary name is per process, so threads of one process take
turns to write (``_WRITE_LOCK``).
"""

from __future__ import annotations

import hashlib
import io
import logging
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from lapp_data.cache import cache_dir
from lapp_data.files import sha256_file, write_bytes_atomic

log = logging.getLogger(__name__)

CACHE_KIND = "convex_parts"
"""Sub-directory of the LAPP cache holding these entries."""

def cache_path(source: Path, recipe: str) -> Path:
    """Where the parts derived from ``source`` by ``recipe`` are stored."""
    source_key = sha256_file(source)[:32]
    recipe_key = hashlib.sha256(recipe.encode("utf-8")).hexdigest()[:12]
    return cache_dir(CACHE_KIND) / f"{Path(source).stem}-{source_key}-{recipe_key}.npz"


def _read(path: Path, recipe: str) -> list[np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["recipe"]) != recipe:
                return None
            parts = [np.asarray(data[f"part_{i}"], dtype=np.float64) for i in range(int(data["count"]))]
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        log.warning("ignoring unreadable convex-part cache %s (%s); recomputing", path, exc)
        return None
    if not parts or any(p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 for p in parts):
        log.warning("ignoring malformed convex-part cache %s; recomputing", path)
        return None
    return parts


def _write(path: Path, recipe: str, parts: list[np.ndarray]) -> None:
    arrays = {f"part_{i}": np.asarray(p, dtype=np.float64) for i, p in enumerate(parts)}
    buffer = io.BytesIO()
    np.savez(buffer, recipe=np.array(recipe), count=np.array(len(parts)), **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def cached_parts(source: Path, recipe: str, compute: Callable[[], list[np.ndarray]]) -> list[np.ndarray]:
    """The parts for (``source``, ``recipe``): read from the cache, or computed and stored.

    ``recipe`` must name everything besides the source bytes that the result depends on
    (algorithm version, part count, seed); it is both hashed into the file name and stored
    inside the file, so two recipes can never be confused.
    """
    path = cache_path(Path(source), recipe)
    parts = _read(path, recipe)
    if parts is not None:
        return parts
    parts = [np.asarray(p, dtype=np.float64) for p in compute()]
    if not parts:
        raise ValueError(f"cached_parts: computing {recipe!r} for {source} produced no parts")
    try:
        _write(path, recipe, parts)
    except OSError as exc:  # a read-only cache must not stop the build
        log.warning("could not write convex-part cache %s (%s)", path, exc)
    return parts
