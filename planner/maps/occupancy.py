"""Occupancy grids given as data (``nav_msgs/OccupancyGrid`` layout) inside the own JSON format.

``{"format": "omniplan-map", "occupancy_grid": {...}, "markers": [...], ...}`` where the grid is::

    {"resolution_m": 0.05, "origin": [x, y, yaw], "width": W, "height": H,
     "data": [v, ...],                 # W·H values, row-major, FIRST ROW AT THE ORIGIN (bottom),
     "free_thresh": 0.196, "occupied_thresh": 0.65}

exactly as a ROS ``nav_msgs/OccupancyGrid`` message stores it (unlike images, whose row 0 is the
top). Values: −1 unknown; 0..100 occupancy percent, free below ``free_thresh``·100, occupied above
``occupied_thresh``·100, unknown in between. Unknown is not free unless ``unknown_is_free`` is true.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from planner.maps.errors import MapFormatError
from planner.maps.grid import OccupancyGrid, check_grid_size
from planner.maps.model import MapLimits


def _pos_int(obj: Mapping[str, Any], key: str) -> int:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise MapFormatError(f"occupancy_grid.{key} must be an integer >= 1")
    return value


def _fraction(obj: Mapping[str, Any], key: str, default: float) -> float:
    value = obj.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise MapFormatError(f"occupancy_grid.{key} must be a number in [0, 1]")
    return float(value)


def grid_from_occupancy_dict(
    obj: Any, limits: MapLimits | None = None
) -> tuple[OccupancyGrid, float]:
    """The classified grid and origin yaw (rad) of an ``occupancy_grid`` object.

    Raises:
        MapFormatError: missing or inconsistent fields, values outside −1..100.
    """
    limits = limits or MapLimits()
    if not isinstance(obj, Mapping):
        raise MapFormatError("occupancy_grid must be an object")
    width, height = _pos_int(obj, "width"), _pos_int(obj, "height")
    check_grid_size((height, width), limits)
    res = obj.get("resolution_m")
    if isinstance(res, bool) or not isinstance(res, int | float) or not (0 < res < math.inf):
        raise MapFormatError("occupancy_grid.resolution_m must be a positive number of metres")
    origin = obj.get("origin", [0.0, 0.0, 0.0])
    if (
        not isinstance(origin, list)
        or len(origin) not in (2, 3)
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
        or not all(math.isfinite(v) for v in origin)
    ):
        raise MapFormatError("occupancy_grid.origin must be [x, y] or [x, y, yaw], finite numbers")
    free_t = _fraction(obj, "free_thresh", 0.196)
    occ_t = _fraction(obj, "occupied_thresh", 0.65)
    if free_t > occ_t:
        raise MapFormatError("occupancy_grid: free_thresh must not exceed occupied_thresh")
    data = obj.get("data")
    if not isinstance(data, list) or len(data) != width * height:
        raise MapFormatError(
            f"occupancy_grid.data must be a list of width × height = {width * height} values"
        )
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in data):
        raise MapFormatError("occupancy_grid.data values must be integers (−1, 0..100)")
    values = np.asarray(data, dtype=np.int64).reshape(height, width)
    if ((values < -1) | (values > 100)).any():
        raise MapFormatError("occupancy_grid.data values must be −1 (unknown) or 0..100")
    # nav_msgs order has the origin row first; flip to image order (row 0 at the top).
    values = np.flipud(values)
    known = values >= 0
    free = known & (values < free_t * 100.0)
    occupied = known & (values > occ_t * 100.0)
    if bool(obj.get("unknown_is_free", False)):
        free = ~occupied
    grid = OccupancyGrid(
        free=free,
        resolution_m=float(res),
        origin_xy_m=(float(origin[0]), float(origin[1])),
        occupied=occupied,
    )
    return grid, float(origin[2]) if len(origin) == 3 else 0.0


def occupancy_dict_from_grid(grid: OccupancyGrid, yaw_rad: float = 0.0) -> dict[str, Any]:
    """The ``occupancy_grid`` object of a grid (0 free, 100 occupied, −1 unknown)."""
    occupied = grid.occupied if grid.occupied is not None else ~grid.free
    values = np.where(grid.free, 0, np.where(occupied, 100, -1))
    return {
        "resolution_m": grid.resolution_m,
        "origin": [grid.origin_xy_m[0], grid.origin_xy_m[1], yaw_rad],
        "width": int(grid.shape[1]),
        "height": int(grid.shape[0]),
        "data": np.flipud(values).ravel().tolist(),
    }
