"""Simulation twins of the YCB objects used in the paper's real-robot experiments.

The real-world test puts actual YCB objects on the table, so their twins must have the
real objects' sizes (the YCB object set's published dimensions, in metres) and the one
colour each really has; a twin that were resized or recoloured would not be a twin. Every
instance id therefore gives the same shape (the ``instance`` only matters for the simulated
categories). Names are the ones the paper's prompts use.

Each twin is built directly in metres and only translated onto the table, so
``REAL_DIMENSIONS`` is exactly what its bounds measure (x = width, y = depth, z = height).
"""

from __future__ import annotations

import math
from functools import lru_cache, partial

import numpy as np

from lapp_sim.catalog.base import Category
from lapp_sim.catalog.shapes import box, convex, cylinder, rest_on_table
from lapp_sim.geometry import ObjectGeometry, Primitive

REAL_DIMENSIONS: dict[str, tuple[float, float, float]] = {
    "spam": (0.097, 0.050, 0.082),  # 010 potted meat can
    "cheez-it": (0.158, 0.060, 0.210),  # 003 cracker box
    "pringles": (0.075, 0.075, 0.250),  # 001 chips can
    "windex": (0.080, 0.105, 0.270),  # 022 windex bottle (depth includes the trigger nozzle)
    "mustard": (0.085, 0.050, 0.175),  # 006 mustard bottle, cap included
    "bleach": (0.098, 0.065, 0.250),  # 021 bleach cleanser, cap included
}

SIZE_TOLERANCE = 0.02
"""``size_range`` is the real largest extent +-2%: twins do not vary, the range is just honest."""

CORNER_POINTS = 6
"""Points per rounded corner of a bottle or can cross-section."""


def _rounded_rect(width: float, depth: float, corner: float, z: float,
                  centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Points on a rectangle with rounded corners (a YCB bottle's or can's cross-section)."""
    pts = []
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        cx, cy = centre[0] + sx * (width / 2 - corner), centre[1] + sy * (depth / 2 - corner)
        for t in np.linspace(k * math.pi / 2, (k + 1) * math.pi / 2, CORNER_POINTS):
            pts.append((cx + corner * math.cos(t), cy + corner * math.sin(t), z))
    return np.asarray(pts)


def _circle(radius: float, z: float, centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    return _rounded_rect(2 * radius, 2 * radius, radius, z, centre)


def spam_parts() -> list[Primitive]:
    w, d, h = REAL_DIMENSIONS["spam"]
    lid_h, lid_inset = 0.004, 0.002
    return [convex(np.vstack([_rounded_rect(w, d, 0.012, 0.0), _rounded_rect(w, d, 0.012, h - lid_h)])),
            convex(np.vstack([_rounded_rect(w - 2 * lid_inset, d - 2 * lid_inset, 0.010, h - lid_h - 0.001),
                              _rounded_rect(w - 2 * lid_inset, d - 2 * lid_inset, 0.010, h)]))]


def cheez_it_parts() -> list[Primitive]:
    w, d, h = REAL_DIMENSIONS["cheez-it"]
    return [box((0.0, 0.0, h / 2), (w, d, h))]


def pringles_parts() -> list[Primitive]:
    w, _, h = REAL_DIMENSIONS["pringles"]
    return [cylinder((0.0, 0.0, h / 2), w / 2, h)]


def windex_parts() -> list[Primitive]:
    """Rounded body, shoulder and neck, then the trigger head with its forward nozzle (+y)."""
    w, d, h = REAL_DIMENSIONS["windex"]
    body_d, body_h, shoulder_top, neck_r, neck_top = 0.055, 0.190, 0.205, 0.014, 0.218
    head_front, head_w = 0.070, 0.035  # the nozzle reaches 70 mm in front of the body axis
    head_back = head_front - d
    body = convex(np.vstack([_rounded_rect(w, body_d, 0.018, 0.0), _rounded_rect(w, body_d, 0.018, body_h),
                             _circle(neck_r, shoulder_top)]))
    neck = cylinder((0.0, 0.0, (shoulder_top + neck_top) / 2), neck_r, neck_top - shoulder_top + 0.002)
    head = box((0.0, (head_front + head_back) / 2, (neck_top + h) / 2), (head_w, d, h - neck_top))
    trigger = box((0.0, head_front - 0.025, neck_top - 0.018), (0.014, 0.012, 0.036))
    return [body, neck, head, trigger]


def mustard_parts() -> list[Primitive]:
    """Oval squeeze body tapering to a shoulder, a cap and its pointed nozzle."""
    w, d, h = REAL_DIMENSIONS["mustard"]
    body_h, shoulder_top, cap_r, cap_top, tip_r = 0.120, 0.140, 0.016, 0.158, 0.005
    body = convex(np.vstack([_rounded_rect(w * 0.92, d * 0.92, 0.020, 0.0), _rounded_rect(w, d, 0.022, 0.015),
                             _rounded_rect(w, d, 0.022, body_h), _rounded_rect(0.050, 0.036, 0.016, shoulder_top)]))
    cap = cylinder((0.0, 0.0, (shoulder_top + cap_top) / 2), cap_r, cap_top - shoulder_top + 0.002)
    nozzle = convex(np.vstack([_circle(cap_r * 0.8, cap_top - 0.001), _circle(tip_r, h)]))
    return [body, cap, nozzle]


def bleach_parts() -> list[Primitive]:
    """Rounded body with a shoulder rising to an off-centre neck and screw cap."""
    w, d, h = REAL_DIMENSIONS["bleach"]
    body_h, shoulder_top, cap_r, neck_x = 0.185, 0.215, 0.019, 0.018
    body = convex(np.vstack([_rounded_rect(w, d, 0.020, 0.0), _rounded_rect(w, d, 0.020, body_h),
                             _circle(cap_r * 0.9, shoulder_top, (neck_x, 0.0))]))
    cap = cylinder((neck_x, 0.0, (shoulder_top + h) / 2 - 0.001), cap_r, h - shoulder_top + 0.002)
    return [body, cap]


@lru_cache(maxsize=None)
def _twin(name: str) -> ObjectGeometry:
    builders = {"spam": spam_parts, "cheez-it": cheez_it_parts, "pringles": pringles_parts,
                "windex": windex_parts, "mustard": mustard_parts, "bleach": bleach_parts}
    return ObjectGeometry(rest_on_table(builders[name]()))


def build_twin(name: str, rng: np.random.Generator) -> ObjectGeometry:
    """The twin's fixed geometry (``rng`` is unused: a real object does not vary)."""
    del rng
    return _twin(name)


def _size_range(name: str) -> tuple[float, float]:
    largest = max(REAL_DIMENSIONS[name])
    return (round(largest * (1.0 - SIZE_TOLERANCE), 6), round(largest * (1.0 + SIZE_TOLERANCE), 6))


def _twin_category(name: str, synonyms: tuple[str, ...], descriptions: tuple[str, ...], colour: str,
                   ycb_id: str) -> Category:
    return Category(name=name, synonyms=synonyms, descriptions=descriptions, palette=(colour,),
                    size_range=_size_range(name), split="real_twin", build_fn=partial(build_twin, name),
                    source=f"ycb:{ycb_id} (real dimensions)")


def ycb_categories() -> list[Category]:
    return [
        _twin_category("spam", ("potted meat", "potted meat can", "spam can"),
                       ("small tin of canned meat", "rectangular can of luncheon meat"), "blue", "010_potted_meat_can"),
        _twin_category("cheez-it", ("cheezit", "cracker box", "cheez-it box"),
                       ("box of cheese crackers", "cardboard box of snack crackers"), "red", "003_cracker_box"),
        _twin_category("pringles", ("pringles can", "chips can", "potato chip tube"),
                       ("tube of stacked potato chips", "tall cylindrical snack container"), "red", "001_chips_can"),
        _twin_category("windex", ("spray bottle", "glass cleaner", "windex bottle"),
                       ("bottle with a trigger sprayer", "cleaning spray for windows"), "blue", "022_windex_bottle"),
        _twin_category("mustard", ("mustard bottle", "french's mustard", "condiment bottle"),
                       ("squeeze bottle of condiment", "yellow bottle of mustard sauce"), "yellow",
                       "006_mustard_bottle"),
        _twin_category("bleach", ("bleach bottle", "bleach cleanser", "cleanser bottle"),
                       ("bottle of household disinfectant", "bottle of cleaning chemicals"), "white",
                       "021_bleach_cleanser"),
    ]
