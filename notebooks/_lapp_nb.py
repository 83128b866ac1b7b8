"""What the notebooks of this folder share: where they run, a plot check, and the figures they draw.

Notebook-only code. The numbers come from the project's own readers and definitions
(``lapp_model.evaluation.cli`` for the tables' rows and the paper's numbers, ``planning.journal`` and
``planning.problems`` for the plans, ``lapp_sim`` for geometry and ground truth); this module
only lays them out. The notebooks import it as ``_lapp_nb``: Jupyter starts a notebook's kernel
in this folder, and ``pipelines.notebooks`` puts the folder on the kernel's ``PYTHONPATH``.

Every figure goes through ``show``, which refuses a plot a person could not read: each panel
with data needs a title (or the figure a suptitle), axis labels unless it is an image, and a
colour bar needs a label. So the test suite, which runs every notebook, fails on an unlabelled
plot as it fails on a cell that raises.

Importing this module imports pybullet without its start-up banner (``import_pybullet_quietly``): the
notebooks import it first, before the ``lapp_sim`` and ``planning`` code that imports pybullet.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np

PERCENT = 100.0
PYBULLET_BANNER = "pybullet build time:"
"""How the line pybullet prints on import begins (``pybullet build time: Jan 29 2025 23:17:20``)."""


def without_banner(text: str) -> str:
    """``text`` less pybullet's start-up banner line; anything else in it is kept."""
    return "".join(line for line in text.splitlines(keepends=True) if not line.startswith(PYBULLET_BANNER))


def import_pybullet_quietly() -> None:
    """Import pybullet (if installed and not yet imported) with its banner held back.

    pybullet prints its build time from C, to file descriptor 2, when it is imported; the kernel
    forwards that descriptor into the notebook, so every page that touched the simulator showed a
    red stderr box. Descriptor 2 goes to a temporary file during the import, and whatever else the
    import wrote there (a real warning or error) is written to stderr afterwards, so only the
    banner is dropped.
    """
    if "pybullet" in sys.modules or importlib.util.find_spec("pybullet") is None:
        return
    with tempfile.TemporaryFile() as caught:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(caught.fileno(), 2)
        try:
            import pybullet  # noqa: F401  (here, not at the top: with descriptor 2 redirected)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            rest = without_banner(caught.read().decode(errors="replace"))
            if rest:
                sys.stderr.write(rest)
                sys.stderr.flush()


import_pybullet_quietly()


class UnreadablePlot(ValueError):
    """A figure lacks a title, an axis label or a colour-bar label (the message lists which)."""


def setup() -> Path:
    """Work from the repository root, whatever Jupyter's starting folder, with a legible plot style.

    Jupyter starts a kernel in ``notebooks/``; the parameters are relative to the repository
    root (``pipelines.notebooks`` starts the kernel there), so step up once if started here.
    """
    import matplotlib as mpl

    here = Path.cwd()
    if here.name == "notebooks" and (here / "_lapp_nb.py").exists():
        os.chdir(here.parent)
    mpl.rcParams.update({"figure.dpi": 90, "font.size": 10, "axes.titlesize": 11, "axes.grid": True,
                         "grid.alpha": 0.3, "legend.fontsize": 9, "figure.constrained_layout.use": True})
    return Path.cwd()


def _is_colorbar(ax) -> bool:
    return getattr(ax, "_colorbar", None) is not None


def check_readable(fig) -> None:
    """Raise ``UnreadablePlot`` unless every panel with data says what it shows (see the module docstring)."""
    suptitle = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    problems = []
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible():
            continue
        if _is_colorbar(ax):
            if not (ax.get_ylabel() or ax.get_xlabel()):
                problems.append(f"colour bar {k}: no label (what and which unit)")
            continue
        if not ax.has_data():
            continue
        name = f"panel {k} ({ax.get_title()!r})" if ax.get_title() else f"panel {k}"
        if not (ax.get_title() or suptitle):
            problems.append(f"{name}: no title")
        if ax.axison and not ax.images:
            if not ax.get_xlabel():
                problems.append(f"{name}: no x label")
            if not ax.get_ylabel():
                problems.append(f"{name}: no y label")
    if problems:
        raise UnreadablePlot("; ".join(problems))


def show(fig) -> None:
    """Check the figure (``check_readable``), display it and close it."""
    import matplotlib.pyplot as plt
    from IPython.display import display

    try:
        check_readable(fig)
        display(fig)
    finally:
        plt.close(fig)


def markdown_table(header: list[str], rows: list[list[object]]) -> str:
    """A GitHub-flavoured Markdown table (``IPython.display.Markdown`` renders it)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def legend(ax, where: str = "below", ncol: int = 2) -> None:
    """The panel's legend, ``"below"`` the axes (outside, so it hides no data) or at a matplotlib ``loc``."""
    if where == "below":
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=ncol, fontsize=8, frameon=False)
    else:
        ax.legend(loc=where, fontsize=8, framealpha=0.9)


def _wrap(label: str, width: int = 16) -> str:
    """A tick label on lines of about ``width`` characters, broken at spaces or after underscores."""
    return "\n".join(textwrap.wrap(label.replace("_", "_ "), width, break_long_words=False)).replace("_ ", "_")


def grouped_bars(ax, groups: list[str], series: dict[str, list[float]], ylabel: str, *, label_bars: bool = True,
                 legend_loc: str = "below") -> None:
    """One bar per series within each group (NaN: no bar), values written on the bars, and a legend."""
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    for k, (name, values) in enumerate(series.items()):
        values = np.asarray(values, dtype=np.float64)
        bars = ax.bar(x + (k - (len(series) - 1) / 2) * width, np.nan_to_num(values), width, label=name)
        if label_bars:
            for bar, v in zip(bars, values):
                if np.isfinite(v):
                    ax.annotate(f"{v:.0f}", (bar.get_x() + bar.get_width() / 2, v), ha="center", va="bottom",
                                fontsize=7)
    ax.set_xticks(x, [_wrap(g) for g in groups])
    ax.set_ylabel(ylabel)
    legend(ax, legend_loc)


# -- training curves and evaluation tables --------------------------------------------------

def dvclive_curves(folder: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A DVCLive folder's logged series, ``"val/accuracy" -> (steps, values)``, from ``plots/metrics/**.tsv``."""
    root = Path(folder) / "plots" / "metrics"
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no DVCLive plots (was the run logged with DVCLiveLogger?)")
    curves = {}
    for tsv in sorted(root.rglob("*.tsv")):
        header = tsv.read_text().splitlines()[0].split("\t")
        if header[0] != "step" or len(header) != 2:
            raise ValueError(f"{tsv}: expected the columns step and a value, found {header}")
        data = np.loadtxt(tsv, skiprows=1, delimiter="\t", ndmin=2)
        curves[tsv.relative_to(root).with_suffix("").as_posix()] = (data[:, 0], data[:, 1])
    return curves


def per_n(by_n: dict, key: str = "accuracy") -> np.ndarray:
    """Percent per number of conditioned objects (``lapp_model.evaluation.cli.N_CONDITIONED``), NaN where absent."""
    from lapp_model.evaluation.tables import N_CONDITIONED

    return np.array([PERCENT * by_n[n][key] if n in by_n and by_n[n].get(key) is not None else np.nan
                     for n in N_CONDITIONED])


def metric_leaves(tree, prefix: str = "") -> dict[str, dict]:
    """Every ``binary_metrics`` dict (one with ``accuracy``) in a nested result, by its key path."""
    if not isinstance(tree, dict):
        return {}
    if "accuracy" in tree and not isinstance(tree["accuracy"], dict):
        return {prefix or "overall": tree}
    found = {}
    for key, value in tree.items():
        found.update(metric_leaves(value, f"{prefix} / {key}" if prefix else str(key)))
    return found


def tables_md_sections(text: str) -> dict[str, str]:
    """``tables.md`` by its numbered sections: ``"1" -> "## 1. ...\\n..."``."""
    sections, number = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            number = line[3:].split(".", 1)[0].strip()
            sections[number] = ""
        if number is not None:
            sections[number] += line + "\n"
    return sections


# -- scenes and paths -----------------------------------------------------------------------

def object_vertices(scene, world) -> list[np.ndarray]:
    """Each object's mesh vertices in the world frame (V x 3), as ``planning.recording`` places them."""
    from lapp_data.scene import Pose

    out = []
    for obj, geom in zip(scene.objects, world.geometries):
        t = Pose(obj.pose.position, obj.pose.orientation).matrix()
        out.append(geom.to_trimesh().vertices @ t[:3, :3].T + t[:3, 3])
    return out


def draw_outlines(ax, vertices: list[np.ndarray], axes: tuple[int, int], labels: list[str], colours: list) -> None:
    """Each object's convex outline projected on two world axes (0 = x, 1 = y, 2 = z), labelled."""
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull

    for v, label, colour in zip(vertices, labels, colours):
        p = v[:, list(axes)]
        hull = p[ConvexHull(p).vertices]
        ax.add_patch(Polygon(hull, closed=True, facecolor=colour, edgecolor="black", alpha=0.45, lw=0.8))
        ax.annotate(label, hull.mean(axis=0), ha="center", va="center", fontsize=7)


def path_progress(dense: np.ndarray) -> np.ndarray:
    """Joint-space length (rad) from the start to each state of a dense path."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
