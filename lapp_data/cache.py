"""Where derived, reproducible artefacts (mesh decompositions, convex OBJ files) are cached.

Everything here can be rebuilt from the code and the pip-installed assets, so it lives in
a user cache directory rather than in the project tree; ``LAPP_CACHE_DIR`` moves it (tests
point it at a temporary directory).
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(kind: str) -> Path:
    root = Path(os.environ.get("LAPP_CACHE_DIR", Path.home() / ".cache" / "lapp"))
    path = root / kind if kind else root
    path.mkdir(parents=True, exist_ok=True)
    return path
