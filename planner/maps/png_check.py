"""Whether a PNG carries all the pixels its header declares.

Pillow decodes a PNG whose image data stops early (a complete zlib stream holding 10 of 1000
declared rows, say) without complaint and pads the missing rows with zeros, which a map loader
would read as obstacle. ``missing_png_rows`` counts the bytes the data really inflates to,
streamed in bounded chunks, against what the header's size, colour type, bit depth and
interlacing need.
"""

from __future__ import annotations

import math
import struct
import zlib

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_SAMPLES = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type → samples per pixel
# Adam7 passes: (x0, y0, dx, dy).
_ADAM7 = (
    (0, 0, 8, 8),
    (4, 0, 8, 8),
    (0, 4, 4, 8),
    (2, 0, 4, 4),
    (0, 2, 2, 4),
    (1, 0, 2, 2),
    (0, 1, 1, 2),
)
_CHUNK = 1 << 20


def _expected_bytes(width: int, height: int, bits_per_pixel: int, interlaced: bool) -> int:
    """Filtered scanline bytes (one filter byte per row) the image data must inflate to."""
    passes = _ADAM7 if interlaced else ((0, 0, 1, 1),)
    total = 0
    for x0, y0, dx, dy in passes:
        w, h = math.ceil((width - x0) / dx), math.ceil((height - y0) / dy)
        if w > 0 and h > 0:
            total += h * (1 + math.ceil(w * bits_per_pixel / 8))
    return total


def _idat(data: bytes) -> bytes:
    parts, pos = [], 8
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"IDAT":
            parts.append(data[pos + 8 : pos + 8 + length])
        if kind == b"IEND":
            break
        pos += 12 + length
    return b"".join(parts)


def missing_png_rows(data: bytes) -> tuple[int, int] | None:
    """(rows present, rows declared) when the PNG's image data stops short; None when it is
    whole, or not a PNG this check understands (Pillow then judges it)."""
    if data[:8] != _SIGNATURE or data[12:16] != b"IHDR" or len(data) < 29:
        return None
    width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    if colour not in _SAMPLES or width == 0 or height == 0:
        return None
    expected = _expected_bytes(width, height, _SAMPLES[colour] * depth, interlace == 1)
    inflater = zlib.decompressobj()
    got, stream = 0, _idat(data)
    try:
        for start in range(0, len(stream), _CHUNK):
            piece = stream[start : start + _CHUNK]
            while piece and got <= expected:
                got += len(inflater.decompress(piece, _CHUNK))
                piece = inflater.unconsumed_tail
            if got > expected:
                break
        got += len(inflater.flush())
    except zlib.error:
        return None  # corrupt data: Pillow's own error says so
    if got >= expected:
        return None
    row_bytes = expected / height
    return int(got // row_bytes), height
