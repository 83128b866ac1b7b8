"""Where the repository and its shipped files are, for tests in any folder."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository root (``tests/support/paths.py`` -> ``.``)."""
NOTEBOOKS = ROOT / "notebooks"
DEFAULT_RIG = ROOT / "configs" / "rigs" / "xarm7_d435_table.yaml"
"""The rig of the twin and proxy-real data (``sim_render --split twin --rig``, ``make_proxy_real``)."""
