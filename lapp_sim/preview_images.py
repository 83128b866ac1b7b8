"""The contact sheet of ``pipelines.preview``: captioned tiles of renderings, laid out in a grid.

Nothing here renders: a tile is drawn from a ``lapp_sim.render.Rendering`` and, beside it, the
episode's depth and mask images in false colour (``lapp_sim.render.depth_preview`` and
``segmentation_preview``).
"""

from __future__ import annotations

import numpy as np

from lapp_sim.render import DEPTH_PREVIEW_RANGE_MM, Rendering, depth_preview, segmentation_preview


def object_labels(spec) -> list[str]:
    """``"<index> <colour> <category>"`` per object, in scene order (e.g. ``"0 red mug"``)."""
    return [f"{i} {o.colour} {o.category}" for i, o in enumerate(spec.objects)]


def labelled_tile(rgb: np.ndarray, lines: list[str], line_height: int = 12, pad: int = 3):
    """The image with a white caption strip below it holding ``lines`` (PIL default font)."""
    from PIL import Image, ImageDraw, ImageFont  # heavy: imported when a sheet is drawn

    h, w = rgb.shape[:2]
    strip = pad * 2 + line_height * len(lines)
    tile = Image.new("RGB", (w, h + strip), "white")
    tile.paste(Image.fromarray(np.asarray(rgb, dtype=np.uint8)), (0, 0))
    draw = ImageDraw.Draw(tile)
    font = ImageFont.load_default()
    for k, line in enumerate(lines):
        draw.text((pad, h + pad + k * line_height), line, fill=(0, 0, 0), font=font)
    return tile


def contact_sheet(tiles: list, columns: int = 3, gap: int = 4):
    """Tiles (PIL images, possibly of different heights) in a grid, row-major."""
    from PIL import Image  # heavy: imported when a sheet is drawn

    if not tiles:
        raise ValueError("contact_sheet: no tiles")
    columns = max(1, min(columns, len(tiles)))
    rows = [tiles[i:i + columns] for i in range(0, len(tiles), columns)]
    cell_w = max(t.width for t in tiles)
    row_h = [max(t.height for t in row) for row in rows]
    sheet = Image.new("RGB", (columns * cell_w + (columns + 1) * gap, sum(row_h) + (len(rows) + 1) * gap),
                      (128, 128, 128))
    y = gap
    for row, height in zip(rows, row_h):
        for col, tile in enumerate(row):
            sheet.paste(tile, (gap + col * (cell_w + gap), y))
        y += height + gap
    return sheet


def preview_tile(spec, rendering: Rendering, max_objects: int | None = None, depth_mm: np.ndarray | None = None,
                 mask: np.ndarray | None = None):
    """A rendering captioned with the scene seed and its objects (with visible pixel counts);
    the stored depth and mask, when given, stand beside the colour image."""
    counts = rendering.object_pixel_counts()
    lines = [f"seed {spec.seed}"] + [f"{label} ({n} px)" for label, n in zip(object_labels(spec), counts)]
    if max_objects is not None:
        # Pad so every tile in a sheet has the same caption height.
        lines += [""] * max(0, max_objects + 1 - len(lines))
    panels = [rendering.rgb]
    if depth_mm is not None:
        panels.append(depth_preview(depth_mm))
        lines[0] += f"   depth: yellow {DEPTH_PREVIEW_RANGE_MM[0]} mm .. purple {DEPTH_PREVIEW_RANGE_MM[1]} mm, black none"
    if mask is not None:
        panels.append(segmentation_preview(mask))
    return labelled_tile(np.hstack(panels), lines)


__all__ = ["contact_sheet", "labelled_tile", "object_labels", "preview_tile"]
