"""Small third-party-format maps written by the tests themselves (no ../shared needed).

The tests that read the real files in ``../shared`` check the loaders against published data;
these check behaviour that any small map shows (flags, limits, round trips).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

#: ROS map_server grey levels (negate 0, thresholds 0.65 / 0.196): occupied, unknown, free.
ROS_OCCUPIED, ROS_UNKNOWN, ROS_FREE = 0, 205, 254


def ros_pixels(width: int = 40, height: int = 30) -> np.ndarray:
    """A hall: free inside, an occupied wall round it, an unknown patch and a pillar.
    Shape (height, width) uint8."""
    px = np.full((height, width), ROS_FREE, dtype=np.uint8)
    px[0, :] = px[-1, :] = px[:, 0] = px[:, -1] = ROS_OCCUPIED
    px[5:9, 5:12] = ROS_UNKNOWN
    px[15:18, 20:24] = ROS_OCCUPIED
    return px


def write_ros_map(
    folder: Path,
    pixels: np.ndarray,
    resolution_m: float = 0.1,
    free_thresh: float = 0.196,
    name: str = "hall",
) -> Path:
    """Write ``pixels`` as ``name.pgm`` with its ``name.yaml``; returns the YAML path."""
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels).save(folder / f"{name}.pgm")
    yaml_path = folder / f"{name}.yaml"
    yaml_path.write_text(
        f"image: {name}.pgm\nresolution: {resolution_m}\norigin: [0, 0, 0]\nnegate: 0\n"
        f"occupied_thresh: 0.65\nfree_thresh: {free_thresh}\n"
    )
    return yaml_path


def write_movingai_map(path: Path, width: int = 40, height: int = 30) -> Path:
    """A MovingAI ``.map``: passable '.', a border and a block of trees 'T'."""
    rows = []
    for y in range(height):
        row = ["."] * width
        if y in (0, height - 1):
            row = ["@"] * width
        row[0] = row[-1] = "@"
        if 10 <= y < 14:
            row[12:18] = ["T"] * 6
        rows.append("".join(row))
    path.write_text(f"type octile\nheight {height}\nwidth {width}\nmap\n" + "\n".join(rows) + "\n")
    return path
