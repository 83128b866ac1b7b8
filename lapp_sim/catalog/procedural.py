"""Procedural, toy-scale stand-ins for the paper's ShapeNet classes.

The paper samples ShapeNet meshes; we cannot ship those, so each class is a small
parametric model assembled from exact primitives. Every proportion is drawn from the
instance's generator, so each instance id is a different shape of the same recognisable
kind (an airplane is always a fuselage, swept wings and a tail; a chair always a seat, four
legs and a back), which is what the "unseen instance" split needs.

Builders work in arbitrary units (a nominal size of about 1) and hand their parts to
``shapes.finish``, which rests the object on the table and scales its largest extent to a
size drawn from the category's ``size_range``.

Splits follow the paper: train = airplane, chair, pot, boat, laptop, bus, cap, bottle;
held out = basket, mug, train, bag, can.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Callable

import numpy as np

from lapp_data.colours import COLOUR_NAMES
from lapp_data.splits import CategorySplit
from lapp_sim.catalog.base import Category
from lapp_sim.catalog.shapes import (
    ALONG_X,
    ALONG_Y,
    arc_points,
    box,
    capsule_between,
    capsule_chain,
    convex,
    cylinder,
    finish,
    sphere,
)
from lapp_sim.geometry import ObjectGeometry, Primitive

PartsFn = Callable[[np.random.Generator], list[Primitive]]

CIRCLE_POINTS = 24
"""Points per ring when a round solid (frustum, dome, shoulder) is built as a convex hull."""

ARC_SEGMENTS = 6
"""Capsules per bent handle: enough to read as a smooth loop, few enough to stay cheap."""


def _ring(radius_x: float, radius_y: float, z: float, count: int = CIRCLE_POINTS,
          centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
    return np.column_stack([centre[0] + radius_x * np.cos(t), centre[1] + radius_y * np.sin(t), np.full(count, z)])


def _frustum(r_bottom: float, r_top: float, z_bottom: float, z_top: float) -> Primitive:
    """A round frustum (a tapered cylinder) as one convex part."""
    return convex(np.vstack([_ring(r_bottom, r_bottom, z_bottom), _ring(r_top, r_top, z_top)]))


def _slab(points_xy: np.ndarray, z_bottom: float, z_top: float) -> Primitive:
    """A convex prism: the hull of a planar outline extruded between two heights."""
    pts = np.asarray(points_xy, dtype=np.float64)
    return convex(np.vstack([np.column_stack([pts, np.full(len(pts), z_bottom)]),
                             np.column_stack([pts, np.full(len(pts), z_top)])]))


def _thicken(points: np.ndarray, axis: int, thickness: float) -> np.ndarray:
    """Two copies of a planar point set offset by +-thickness/2 along ``axis``."""
    offset = np.zeros(3)
    offset[axis] = thickness / 2.0
    return np.vstack([points - offset, points + offset])


def _wheels(xs: list[float], half_track: float, radius: float, width: float) -> list[Primitive]:
    """Wheels with horizontal axles (along y) touching the table at z = 0."""
    return [cylinder((x, side * half_track, radius), radius, width, ALONG_Y) for x in xs for side in (-1.0, 1.0)]


# -- training classes ------------------------------------------------------------------------

def airplane_parts(rng: np.random.Generator) -> list[Primitive]:
    """Fuselage capsule, two swept wings, a tailplane, a fin and optional engines."""
    length = 1.0
    r = length * rng.uniform(0.045, 0.075)
    parts = [capsule_between((-length / 2 + r, 0, 0), (length / 2 - r, 0, 0), r)]

    root_chord = length * rng.uniform(0.18, 0.28)
    tip_chord = root_chord * rng.uniform(0.3, 0.6)
    half_span = length * rng.uniform(0.4, 0.6)
    sweep = length * rng.uniform(0.0, 0.25)
    thick = r * rng.uniform(0.25, 0.4)
    wing_x = length * rng.uniform(-0.05, 0.1)
    wing_z = r * rng.uniform(-0.6, 0.3)

    def swept_half(x_root: float, chord_root: float, chord_tip: float, span: float, back: float, z: float,
                   side: float, t: float) -> Primitive:
        outline = np.array([[x_root + chord_root / 2, 0.0, z], [x_root - chord_root / 2, 0.0, z],
                            [x_root + chord_root / 2 - back, side * span, z],
                            [x_root + chord_root / 2 - back - chord_tip, side * span, z]])
        return convex(_thicken(outline, 2, t))

    for side in (-1.0, 1.0):
        parts.append(swept_half(wing_x, root_chord, tip_chord, half_span, sweep, wing_z, side, thick))
    tail_chord = root_chord * rng.uniform(0.35, 0.5)
    tail_x = -length / 2 + r + tail_chord / 2
    tail_z = r * rng.uniform(0.0, 0.5)
    for side in (-1.0, 1.0):
        parts.append(swept_half(tail_x, tail_chord, tail_chord * 0.6, half_span * rng.uniform(0.3, 0.4),
                                sweep * 0.5, tail_z, side, thick * 0.8))
    fin_chord = tail_chord * rng.uniform(1.0, 1.4)
    fin_height = length * rng.uniform(0.12, 0.22)
    fin_back = fin_chord * rng.uniform(0.2, 0.6)
    fin_base_x = -length / 2 + 0.5 * r
    fin = np.array([[fin_base_x, 0, 0.5 * r], [fin_base_x + fin_chord, 0, 0.5 * r],
                    [fin_base_x + fin_chord * 0.5 - fin_back, 0, r + fin_height],
                    [fin_base_x - fin_back * 0.3, 0, r + fin_height]])
    parts.append(convex(_thicken(fin, 1, thick * 0.8)))

    if rng.random() < 0.6:
        engine_r = r * rng.uniform(0.35, 0.5)
        engine_len = root_chord * rng.uniform(0.6, 0.9)
        engine_y = half_span * rng.uniform(0.3, 0.45)
        engine_x = wing_x + root_chord * 0.3 - sweep * engine_y / half_span
        engine_z = wing_z - thick / 2 - engine_r * 0.9
        for side in (-1.0, 1.0):
            parts.append(cylinder((engine_x, side * engine_y, engine_z), engine_r, engine_len, ALONG_X))
    return parts


def chair_parts(rng: np.random.Generator) -> list[Primitive]:
    """Seat, four legs (square or round), and a solid or two-post back, optionally tilted."""
    seat_w = rng.uniform(0.8, 1.1)
    seat_d = seat_w * rng.uniform(0.85, 1.1)
    seat_t = rng.uniform(0.05, 0.09)
    seat_h = rng.uniform(0.8, 1.1)
    leg_t = rng.uniform(0.05, 0.09)
    inset = rng.uniform(0.0, 0.05)
    parts = [box((0, 0, seat_h + seat_t / 2), (seat_w, seat_d, seat_t))]
    round_legs = rng.random() < 0.5
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            x = sx * (seat_w / 2 - leg_t / 2 - inset)
            y = sy * (seat_d / 2 - leg_t / 2 - inset)
            if round_legs:
                parts.append(cylinder((x, y, seat_h / 2), leg_t / 2, seat_h))
            else:
                parts.append(box((x, y, seat_h / 2), (leg_t, leg_t, seat_h)))

    back_h = seat_h * rng.uniform(0.7, 1.2)
    back_t = rng.uniform(0.04, 0.08)
    tilt = math.radians(rng.uniform(0.0, 12.0))
    # A rotation about x by +tilt leans the back's top towards -y (behind the seat).
    tilt_q = (math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2))
    up = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    base = np.array([0.0, -seat_d / 2 + back_t / 2, seat_h + seat_t])
    if rng.random() < 0.5:
        parts.append(box(base + up * back_h / 2, (seat_w, back_t, back_h), tilt_q))
    else:
        rail_h = back_h * rng.uniform(0.2, 0.35)
        for sx in (-1.0, 1.0):
            post = base + np.array([sx * (seat_w / 2 - leg_t / 2 - inset), 0.0, 0.0])
            parts.append(box(post + up * back_h / 2, (leg_t, back_t, back_h), tilt_q))
        parts.append(box(base + up * (back_h - rail_h / 2), (seat_w, back_t, rail_h), tilt_q))
    return parts


def pot_parts(rng: np.random.Generator) -> list[Primitive]:
    """A wide tapered body with a rim and two loop handles on opposite sides."""
    r_top = 1.0
    r_bottom = r_top * rng.uniform(0.65, 1.0)
    height = r_top * rng.uniform(0.9, 1.6)
    rim_r = r_top * rng.uniform(1.04, 1.1)
    rim_h = height * rng.uniform(0.06, 0.12)
    parts = [_frustum(r_bottom, r_top, 0.0, height), cylinder((0, 0, height - rim_h / 2), rim_r, rim_h)]
    handle_z = height * rng.uniform(0.6, 0.8)
    r_at = r_bottom + (r_top - r_bottom) * handle_z / height
    reach = r_top * rng.uniform(0.2, 0.35)
    half_w = r_top * rng.uniform(0.2, 0.35)
    grip = r_top * rng.uniform(0.04, 0.06)
    for side in (-1.0, 1.0):
        inner, outer = side * (r_at * 0.9), side * (r_at + reach)
        loop = np.array([[inner, -half_w, handle_z], [outer, -half_w, handle_z],
                         [outer, half_w, handle_z], [inner, half_w, handle_z]])
        parts.extend(capsule_chain(loop, grip))
    return parts


def boat_parts(rng: np.random.Generator) -> list[Primitive]:
    """A tapered hull (one convex hull) carrying either a mast and sail or cabin decks."""
    length = 1.0
    width = length * rng.uniform(0.25, 0.4)
    depth = width * rng.uniform(0.35, 0.6)
    bow = length * rng.uniform(0.2, 0.35)
    shoulder_x = length / 2 - bow
    t = np.linspace(0.0, 1.0, 6)
    bow_curve = np.column_stack([shoulder_x + t * bow, (width / 2) * (1.0 - t**2)])
    deck = np.vstack([[[-length / 2, width / 2]], bow_curve])
    deck = np.vstack([deck, deck[::-1] * [1.0, -1.0]])
    keel_half_w = width / 2 * rng.uniform(0.4, 0.7)
    keel = np.array([[-length / 2 * rng.uniform(0.85, 0.95), keel_half_w],
                     [-length / 2 * rng.uniform(0.85, 0.95), -keel_half_w],
                     [shoulder_x, keel_half_w * 0.8], [shoulder_x, -keel_half_w * 0.8],
                     [length / 2 * rng.uniform(0.6, 0.85), 0.0]])
    hull_pts = np.vstack([np.column_stack([deck, np.full(len(deck), depth)]),
                          np.column_stack([keel, np.zeros(len(keel))])])
    parts = [convex(hull_pts)]
    if rng.random() < 0.5:  # sailboat
        mast_x = length * rng.uniform(-0.05, 0.15)
        mast_h = length * rng.uniform(0.6, 0.9)
        mast_r = width * 0.04
        parts.append(cylinder((mast_x, 0, depth + mast_h / 2), mast_r, mast_h))
        boom = length * rng.uniform(0.3, 0.45)
        sail = np.array([[mast_x - mast_r, 0, depth + 0.1 * mast_h], [mast_x - mast_r, 0, depth + 0.95 * mast_h],
                         [mast_x - boom, 0, depth + 0.1 * mast_h]])
        parts.append(convex(_thicken(np.vstack([sail, sail.mean(axis=0, keepdims=True)]), 1, mast_r)))
        if rng.random() < 0.5:
            jib = np.array([[mast_x + mast_r, 0, depth + 0.85 * mast_h], [mast_x + mast_r, 0, depth + 0.1 * mast_h],
                            [mast_x + (shoulder_x - mast_x) * 0.9, 0, depth + 0.1 * mast_h]])
            parts.append(convex(_thicken(np.vstack([jib, jib.mean(axis=0, keepdims=True)]), 1, mast_r)))
    else:  # cruise ship
        z = depth
        deck_len, deck_w = length * rng.uniform(0.45, 0.6), width * 0.8
        deck_x = length * rng.uniform(-0.15, 0.0)
        for _ in range(int(rng.integers(1, 4))):
            deck_h = depth * rng.uniform(0.4, 0.6)
            parts.append(box((deck_x, 0, z + deck_h / 2), (deck_len, deck_w, deck_h)))
            z += deck_h
            deck_len *= rng.uniform(0.7, 0.85)
            deck_w *= 0.9
        funnel_r = width * rng.uniform(0.08, 0.12)
        funnel_h = depth * rng.uniform(0.5, 0.9)
        parts.append(cylinder((deck_x - deck_len * 0.2, 0, z + funnel_h / 2), funnel_r, funnel_h))
    return parts


def laptop_parts(rng: np.random.Generator) -> list[Primitive]:
    """A base slab and a screen slab hinged at its rear edge, opened 95-130 degrees."""
    width = 1.0
    depth = width * rng.uniform(0.6, 0.8)
    thick = width * rng.uniform(0.02, 0.05)
    screen_d = depth * rng.uniform(0.85, 1.0)
    screen_t = thick * rng.uniform(0.5, 0.8)
    lean = math.radians(rng.uniform(95.0, 130.0) - 90.0)  # backwards from vertical
    rot_q = (math.sin(lean / 2), 0.0, 0.0, math.cos(lean / 2))
    along = np.array([0.0, -math.sin(lean), math.cos(lean)])  # screen's local +z
    facing = np.array([0.0, math.cos(lean), math.sin(lean)])  # screen's local +y (towards the user)
    hinge = np.array([0.0, -depth / 2, thick])
    centre = hinge + along * screen_d / 2 + facing * screen_t / 2
    return [box((0, 0, thick / 2), (width, depth, thick)),
            box(centre, (width * rng.uniform(0.97, 1.0), screen_t, screen_d), rot_q)]


def bus_parts(rng: np.random.Generator) -> list[Primitive]:
    """A long box body on two or three axles of horizontal-axis wheels."""
    length = 1.0
    width = length * rng.uniform(0.24, 0.32)
    height = width * rng.uniform(1.0, 1.4)
    wheel_r = height * rng.uniform(0.16, 0.22)
    wheel_w = wheel_r * rng.uniform(0.5, 0.8)
    body_z = wheel_r * rng.uniform(0.5, 0.9)
    parts = [box((0, 0, body_z + height / 2), (length, width, height))]
    front = length / 2 - wheel_r * rng.uniform(1.6, 2.2)
    rear = -(length / 2 - wheel_r * rng.uniform(1.6, 2.6))
    axles = [front, rear] + ([rear + 2.3 * wheel_r] if rng.random() < 0.25 else [])
    parts.extend(_wheels(axles, width / 2 - wheel_w * 0.4, wheel_r, wheel_w))
    if rng.random() < 0.5:  # roof unit
        roof_h = height * 0.08
        parts.append(box((length * rng.uniform(-0.2, 0.2), 0, body_z + height + roof_h / 2),
                         (length * rng.uniform(0.2, 0.4), width * 0.6, roof_h)))
    return parts


def cap_parts(rng: np.random.Generator) -> list[Primitive]:
    """A dome (hull of a half ellipsoid), a flat brim out front, and an optional button."""
    radius = 1.0
    dome_h = radius * rng.uniform(0.6, 0.95)
    elevations = np.linspace(0.0, math.pi / 2, 7)
    dome = np.vstack([_ring(radius * math.cos(e), radius * math.cos(e), dome_h * math.sin(e))
                      for e in elevations[:-1]] + [np.array([[0.0, 0.0, dome_h]])])
    parts = [convex(dome)]
    brim_len = radius * rng.uniform(0.5, 0.9)
    brim_half_w = radius * rng.uniform(0.85, 1.0)
    brim_t = radius * rng.uniform(0.03, 0.06)
    t = np.linspace(-math.pi / 2, math.pi / 2, 13)
    outline = np.column_stack([(radius + brim_len) * np.cos(t), brim_half_w * np.sin(t)])
    parts.append(_slab(outline, 0.0, brim_t))
    if rng.random() < 0.6:
        parts.append(sphere((0, 0, dome_h), radius * 0.08))
    return parts


def bottle_parts(rng: np.random.Generator) -> list[Primitive]:
    """Body cylinder, a tapered shoulder, a neck cylinder and a screw cap."""
    r = 1.0
    body_h = r * rng.uniform(2.5, 4.5)
    shoulder_h = r * rng.uniform(0.5, 1.2)
    neck_r = r * rng.uniform(0.3, 0.45)
    neck_h = r * rng.uniform(0.4, 1.0)
    cap_r = neck_r * rng.uniform(1.1, 1.3)
    cap_h = r * rng.uniform(0.3, 0.6)
    neck_z = body_h + shoulder_h
    return [cylinder((0, 0, body_h / 2), r, body_h),
            _frustum(r, neck_r, body_h, neck_z),
            cylinder((0, 0, neck_z + neck_h / 2), neck_r, neck_h),
            cylinder((0, 0, neck_z + neck_h + cap_h / 2 - 0.05 * cap_h), cap_r, cap_h)]


# -- held-out classes ------------------------------------------------------------------------

def basket_parts(rng: np.random.Generator) -> list[Primitive]:
    """An open box of five thin slabs with a handle arching over the top."""
    width = 1.0
    depth = width * rng.uniform(0.55, 0.85)
    height = width * rng.uniform(0.35, 0.6)
    t = width * rng.uniform(0.02, 0.04)
    parts = [box((0, 0, t / 2), (width, depth, t))]
    for side in (-1.0, 1.0):
        parts.append(box((0, side * (depth / 2 - t / 2), height / 2), (width, t, height)))
        parts.append(box((side * (width / 2 - t / 2), 0, height / 2), (t, depth - 2 * t, height)))
    arc = arc_points((0, 0, height), depth / 2 - t / 2, height * rng.uniform(0.6, 1.1), (0, 1, 0), (0, 0, 1),
                     0.0, math.pi, ARC_SEGMENTS + 1)
    parts.extend(capsule_chain(arc, t * rng.uniform(0.6, 1.0)))
    return parts


def mug_parts(rng: np.random.Generator) -> list[Primitive]:
    """A cylinder with a C-shaped handle of capsules on its +x side."""
    r = 1.0
    height = 2 * r * rng.uniform(0.9, 1.4)
    handle_zc = height * rng.uniform(0.45, 0.55)
    handle_reach = r * rng.uniform(0.45, 0.7)
    handle_half_h = height * rng.uniform(0.22, 0.33)  # keeps the handle clear of table and rim
    grip = r * rng.uniform(0.08, 0.13)
    arc = arc_points((r * 0.85, 0, handle_zc), handle_reach, handle_half_h, (1, 0, 0), (0, 0, 1),
                     -math.pi / 2, math.pi / 2, ARC_SEGMENTS + 1)
    return [cylinder((0, 0, height / 2), r, height), *capsule_chain(arc, grip)]


def train_parts(rng: np.random.Generator) -> list[Primitive]:
    """A locomotive (boiler, cab, chimney) pulling one or two box cars, all on wheels."""
    n_cars = int(rng.integers(2, 4))
    car_w = rng.uniform(0.4, 0.55)
    car_h = rng.uniform(0.45, 0.7)
    wheel_r = car_h * rng.uniform(0.18, 0.26)
    wheel_w = wheel_r * 0.5
    body_z = wheel_r * rng.uniform(1.0, 1.3)
    gap = rng.uniform(0.08, 0.15)
    parts: list[Primitive] = []
    x = 0.0  # front of the current car; cars run towards -x
    for index in range(n_cars):
        car_len = rng.uniform(1.0, 1.2) if index == 0 else rng.uniform(0.8, 1.0)
        cx = x - car_len / 2
        inset = wheel_r * 1.3
        parts.extend(_wheels([cx + car_len / 2 - inset, cx - car_len / 2 + inset], car_w / 2 - wheel_w * 0.4,
                             wheel_r, wheel_w))
        chassis_h = car_h * 0.25
        parts.append(box((cx, 0, body_z + chassis_h / 2), (car_len, car_w, chassis_h)))
        top = body_z + chassis_h
        if index == 0:
            boiler_r = car_w * rng.uniform(0.35, 0.45)
            boiler_len = car_len * 0.6
            parts.append(cylinder((x - boiler_len / 2, 0, top + boiler_r), boiler_r, boiler_len, ALONG_X))
            cab_h = car_h * rng.uniform(1.1, 1.5)
            cab_len = car_len - boiler_len
            parts.append(box((x - boiler_len - cab_len / 2, 0, top + cab_h / 2), (cab_len, car_w, cab_h)))
            chimney_r = boiler_r * rng.uniform(0.25, 0.4)
            chimney_h = boiler_r * rng.uniform(0.8, 1.3)
            parts.append(cylinder((x - boiler_len * 0.25, 0, top + 2 * boiler_r + chimney_h / 2 - 0.1 * boiler_r),
                                  chimney_r, chimney_h))
        else:
            wagon_h = car_h * rng.uniform(0.6, 1.0)
            parts.append(box((cx, 0, top + wagon_h / 2), (car_len, car_w, wagon_h)))
        x -= car_len
        if index < n_cars - 1:
            coupler = gap * 0.8
            parts.append(box((x - gap / 2, 0, body_z + chassis_h / 2), (gap + coupler, car_w * 0.15, chassis_h * 0.5)))
            x -= gap
    return parts


def bag_parts(rng: np.random.Generator) -> list[Primitive]:
    """A slightly tapered body with one handle arc or two tote straps on top."""
    width = 1.0
    depth = width * rng.uniform(0.25, 0.45)
    height = width * rng.uniform(0.6, 0.95)
    top_w = width * rng.uniform(0.75, 1.0)
    top_d = depth * rng.uniform(0.6, 1.0)
    bottom = np.array([[sx * width / 2, sy * depth / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    top = np.array([[sx * top_w / 2, sy * top_d / 2, height] for sx in (-1, 1) for sy in (-1, 1)])
    parts = [convex(np.vstack([bottom, top]))]
    strap = width * rng.uniform(0.02, 0.035)
    reach = top_w * rng.uniform(0.2, 0.35)
    rise = height * rng.uniform(0.3, 0.55)
    handle_ys = [0.0] if rng.random() < 0.5 else [-top_d * 0.3, top_d * 0.3]
    for y in handle_ys:
        arc = arc_points((0, y, height), reach, rise, (1, 0, 0), (0, 0, 1), 0.0, math.pi, ARC_SEGMENTS + 1)
        parts.extend(capsule_chain(arc, strap))
    return parts


def can_parts(rng: np.random.Generator) -> list[Primitive]:
    """A cylinder with a narrower base and a rolled rim at the top."""
    r = 1.0
    height = r * rng.uniform(1.6, 3.2)
    rim_h = height * rng.uniform(0.03, 0.06)
    base_r = r * rng.uniform(0.8, 0.92)
    rim_r = r * rng.uniform(0.85, 0.93)
    return [cylinder((0, 0, rim_h / 2), base_r, rim_h),
            cylinder((0, 0, height / 2), r, height - 2 * rim_h),
            cylinder((0, 0, height - rim_h / 2), rim_r, rim_h)]


# -- categories ----------------------------------------------------------------------------

def build_procedural(parts_fn: PartsFn, size_range: tuple[float, float], rng: np.random.Generator) -> ObjectGeometry:
    """Module-level (picklable) build function: parts, then rest on the table and size."""
    return finish(parts_fn(rng), size_range, rng)


def _category(name: str, synonyms: tuple[str, ...], descriptions: tuple[str, ...], parts_fn: PartsFn,
              size_range: tuple[float, float], split: CategorySplit) -> Category:
    return Category(name=name, synonyms=synonyms, descriptions=descriptions, palette=COLOUR_NAMES,
                    size_range=size_range, split=split, build_fn=partial(build_procedural, parts_fn, size_range),
                    source="procedural")


TRAIN_CLASSES: tuple[str, ...] = ("airplane", "chair", "pot", "boat", "laptop", "bus", "cap", "bottle")
HELD_OUT_CLASSES: tuple[str, ...] = ("basket", "mug", "train", "bag", "can")

MUG_SIZE_RANGE = (0.08, 0.13)
"""Shared with the pybullet_data mug instance of the mug category (see ``meshes``)."""


def procedural_categories() -> list[Category]:
    """The 13 procedural categories, training classes first, in the paper's order."""
    return [
        _category("airplane", ("aircraft", "airliner", "jet plane"),
                  ("aerial vehicle", "object that takes flight"), airplane_parts, (0.14, 0.25), "train"),
        _category("chair", ("dining chair", "desk chair", "seat with a backrest"),
                  ("furniture for sitting", "piece of furniture with four legs and a back"),
                  chair_parts, (0.10, 0.18), "train"),
        _category("pot", ("planter", "plant stand", "flower pot"),
                  ("bin for plants", "container for growing flowers"), pot_parts, (0.09, 0.16), "train"),
        _category("boat", ("sailboat", "cruise ship", "ship"),
                  ("oceanic vehicle", "vessel that floats on water"), boat_parts, (0.14, 0.25), "train"),
        _category("laptop", ("laptop computer", "electronic device", "notebook computer"),
                  ("device for accessing internet", "typing device for work"), laptop_parts, (0.12, 0.20), "train"),
        _category("bus", ("omnibus", "coach bus", "school bus"),
                  ("long vehicle for travel", "road vehicle that carries many passengers"),
                  bus_parts, (0.14, 0.24), "train"),
        _category("cap", ("hat", "snapback", "baseball cap"),
                  ("head-covering accessory", "head-covering article of clothing"), cap_parts, (0.10, 0.16), "train"),
        _category("bottle", ("water bottle", "bottle container", "drinks bottle"),
                  ("container for fluids", "travel-sized water container"), bottle_parts, (0.12, 0.22), "train"),
        _category("basket", ("wicker basket", "picnic basket", "shopping basket"),
                  ("open container with a carrying handle", "woven carrier for goods"),
                  basket_parts, (0.10, 0.18), "held_out"),
        _category("mug", ("coffee mug", "teacup", "cup"),
                  ("cup with a handle for hot drinks", "drinking vessel for coffee"),
                  mug_parts, MUG_SIZE_RANGE, "held_out"),
        _category("train", ("locomotive", "toy train", "steam train"),
                  ("vehicle that runs on rails", "engine pulling railway carriages"),
                  train_parts, (0.16, 0.25), "held_out"),
        _category("bag", ("handbag", "tote bag", "purse"),
                  ("carrier for personal belongings", "accessory with handles for carrying things"),
                  bag_parts, (0.10, 0.18), "held_out"),
        _category("can", ("tin can", "soda can", "drink can"),
                  ("cylindrical metal container", "sealed metal drink container"), can_parts, (0.08, 0.14), "held_out"),
    ]
