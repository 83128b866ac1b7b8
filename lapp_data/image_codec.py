"""16-bit greyscale PNG: how the shards store a depth or segmentation image.

An episode carries depth and segmentation as raw ``16UC1`` pixels (``lapp_data.episode``);
the shards store each as a PNG, a format every image tool reads back exactly (a 16-bit
greyscale PNG is lossless, so 0 = no reading and 65535 = robot survive unchanged), and one
that Parquet, DuckDB and a browser can hand around as plain bytes.

The encoder is written here rather than taken from PIL because the choice of filter and
zlib strategy decides both size and speed, and PIL exposes neither for 16-bit images.
Measured on the default dataset's noisy D435-like 224 x 224 depth (40 frames): PIL at
``compress_level`` 1 / 3 / 6 / 9 gives 55.7 / 54.7 / 52.2 / 52.0 KB in 2.9 / 3.7 / 15 / 28 ms;
the PNG ``Sub`` filter with zlib's run-length strategy (``Z_RLE``) gives 52.9 KB (at most
56.4 KB) in 0.85 ms. The sensor noise (about 35 mm between neighbouring pixels at 1.5-3 m)
is what the bytes hold, so no deflate effort buys much; run-length coding of the filtered
bytes is as small and the fastest. Segmentation masks compress to about 1.3 KB either way.

Decoding goes through PIL, which reads any valid PNG (every filter, interlaced or not),
after the header is checked to be 16-bit greyscale: an 8-bit or colour PNG would otherwise
decode to the wrong numbers without complaint.
"""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np

from lapp_data.cli import UserInputError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
BIT_DEPTH = 16
GREYSCALE = 0
"""PNG colour type 0: one grey sample per pixel."""
COLOUR_TYPES = {0: "greyscale", 2: "RGB", 3: "palette", 4: "greyscale + alpha", 6: "RGBA"}
SUB_FILTER = 1
"""PNG filter type 1: each byte minus the byte one pixel (2 bytes) to its left."""
ZLIB_LEVEL = 1
ZLIB_STRATEGY = zlib.Z_RLE
"""Run-length matches only: with ``Z_RLE`` zlib's level changes nothing above 0 (see the module docstring)."""
_IHDR = struct.Struct(">I4sIIBBBBB")
"""Length, type, width, height, bit depth, colour type, compression, filter, interlace."""


class ImageCodecError(UserInputError, ValueError):
    """Bytes that are not a 16-bit greyscale PNG, or pixels that cannot be one; the message names where."""


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def encode_depth_png(pixels: np.ndarray) -> bytes:
    """An H x W uint16 image (depth in mm, or segmentation labels) as a 16-bit greyscale PNG."""
    if not isinstance(pixels, np.ndarray) or pixels.dtype != np.uint16 or pixels.ndim != 2 or 0 in pixels.shape:
        described = (f"dtype {pixels.dtype}, shape {pixels.shape}" if isinstance(pixels, np.ndarray)
                     else type(pixels).__name__)
        raise ImageCodecError(f"a 16-bit PNG needs a non-empty H x W uint16 array, got {described}")
    height, width = pixels.shape
    raw = pixels.astype(">u2").view(np.uint8).reshape(height, 2 * width)  # PNG samples are big-endian
    rows = np.empty((height, 2 * width + 1), dtype=np.uint8)
    rows[:, 0] = SUB_FILTER
    rows[:, 1:3] = raw[:, :2]
    np.subtract(raw[:, 2:], raw[:, :-2], out=rows[:, 3:])  # uint8 arithmetic wraps modulo 256, as PNG asks
    compressor = zlib.compressobj(ZLIB_LEVEL, zlib.DEFLATED, zlib.MAX_WBITS, 9, ZLIB_STRATEGY)
    idat = compressor.compress(rows.tobytes()) + compressor.flush()
    header = struct.pack(">IIBBBBB", width, height, BIT_DEPTH, GREYSCALE, 0, 0, 0)
    return PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def png_header(data: bytes, where: str = "PNG") -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's header, without decoding it."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or bytes(data[:8]) != PNG_SIGNATURE:
        raise ImageCodecError(f"{where}: not a PNG (first bytes {bytes(data[:8])!r})")
    try:
        length, kind, width, height, depth, colour, *_ = _IHDR.unpack_from(data, 8)
    except struct.error:
        raise ImageCodecError(f"{where}: truncated PNG header ({len(data)} bytes)") from None
    if kind != b"IHDR" or length != 13:
        raise ImageCodecError(f"{where}: PNG does not start with its IHDR header chunk")
    return width, height, depth, colour


def decode_depth_png(data: bytes, where: str = "PNG") -> np.ndarray:
    """A 16-bit greyscale PNG back to its H x W uint16 pixels, exactly as encoded.

    ``where`` starts the error message (e.g. ``images-00000.parquet row 3: depth``).
    """
    from PIL import Image, UnidentifiedImageError  # heavy: PIL, only when an image is decoded

    width, height, depth, colour = png_header(data, where)
    if depth != BIT_DEPTH or colour != GREYSCALE:
        raise ImageCodecError(f"{where}: a {depth}-bit {COLOUR_TYPES.get(colour, f'colour type {colour}')} PNG, "
                              f"expected 16-bit greyscale")
    try:
        with Image.open(io.BytesIO(data)) as image:
            pixels = np.asarray(image)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, zlib.error) as exc:
        raise ImageCodecError(f"{where}: PNG does not decode ({exc})") from exc
    if pixels.shape != (height, width):  # PIL gives "I;16" (uint16) or, in older versions, "I" (int32)
        raise ImageCodecError(f"{where}: PNG decodes to shape {pixels.shape}, its header says {height} x {width}")
    return pixels.astype(np.uint16, copy=False)


def decode_colour(data: bytes, where: str = "colour image") -> np.ndarray:
    """A colour frame (PNG or JPEG, as episodes and shards store it) as ``H x W x 3`` uint8 RGB.

    The one colour decoder of the project: the shards' readers, the planners' scene sources
    and the benchmarks all decode through it, so a grey or RGBA image becomes RGB the same
    way everywhere and a broken one is an ``ImageCodecError`` naming ``where``.
    """
    from PIL import Image, UnidentifiedImageError  # heavy: PIL, only when an image is decoded

    try:
        with Image.open(io.BytesIO(data)) as image:
            return np.array(image.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, zlib.error) as exc:
        raise ImageCodecError(f"{where}: image does not decode ({exc})") from exc


__all__ = ["ImageCodecError", "decode_colour", "decode_depth_png", "encode_depth_png", "png_header"]
