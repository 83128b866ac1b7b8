"""The colour vocabulary shared by scenes, prompts and labels.

Prompts may name a colour ("red mug"), so the colour names an object can carry and the
names a prompt may use must be one vocabulary. The eight names are the paper's palette
(appendix, language prompts table); the RGB values are what the renderer paints before
domain randomisation perturbs them.
"""

from __future__ import annotations

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.10, 0.10),
    "yellow": (0.95, 0.85, 0.10),
    "blue": (0.10, 0.25, 0.85),
    "purple": (0.50, 0.15, 0.65),
    "pink": (0.95, 0.50, 0.70),
    "gray": (0.50, 0.50, 0.50),
    "black": (0.08, 0.08, 0.08),
    "white": (0.95, 0.95, 0.95),
}

COLOUR_NAMES: tuple[str, ...] = tuple(PALETTE)


def colour_rgb(name: str) -> tuple[float, float, float]:
    try:
        return PALETTE[name]
    except KeyError:
        raise ValueError(f"colour: unknown colour {name!r}; expected one of {', '.join(COLOUR_NAMES)}") from None
