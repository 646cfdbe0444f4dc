"""Occupancy grids ↔ polygons, cell-exact.

A grid is a boolean array ``free`` of shape (H, W) with **row 0 at the top** (image order), square
cells of ``resolution_m`` and ``origin_xy_m`` = the map-frame position of the lower-left corner of
the lower-left cell (ROS map_server's convention). Cell (row i, column j) covers
``x ∈ [ox + j·res, ox + (j+1)·res]``, ``y ∈ [oy + (H−1−i)·res, oy + (H−i)·res]``.

``mask_to_polygons`` returns exactly the union of the free cells: rows are run-length encoded, runs
repeated on consecutive rows are merged into rectangles, and the rectangles are unioned in integer
cell coordinates before scaling to metres, so no free space is lost or invented and no erosion
happens; the only simplification is the removal of collinear vertices (lossless).
``polygons_to_mask`` is its inverse: a cell is free iff its centre is inside the geometry, which for
cell-aligned polygons reproduces the grid exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.affinity

from planner.maps.errors import MapGeometryError, MapSizeError
from planner.maps.model import Map, MapLimits


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A classified occupancy grid.

    Attributes:
        free: True where the cell is free. Shape (H, W), row 0 at the top.
        resolution_m: cell side (m).
        origin_xy_m: lower-left corner of the lower-left cell in the map frame (m).
        occupied: True where the cell is known occupied (the rest of ~free is unknown).
            Shape (H, W).
    """

    free: np.ndarray
    resolution_m: float
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    occupied: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in cells."""
        return self.free.shape

    @property
    def unknown(self) -> np.ndarray:
        """True where the cell is neither free nor occupied. Shape (H, W)."""
        occupied = self.occupied if self.occupied is not None else ~self.free
        return ~self.free & ~occupied

    def cell_centres_xy(self) -> np.ndarray:
        """Map-frame centres of all cells, row-major from the top row. Shape (H·W, 2)."""
        return cell_centres_xy(self.shape, self.resolution_m, self.origin_xy_m)


def check_grid_size(shape: tuple[int, int], limits: MapLimits) -> None:
    """Raise ``MapSizeError`` when the grid has more cells than ``limits.max_cells``."""
    cells = int(shape[0]) * int(shape[1])
    if cells > limits.max_cells:
        raise MapSizeError(
            f"grid of {shape[1]} × {shape[0]} = {cells} cells exceeds the limit of "
            f"{limits.max_cells}; downsample it or raise MapLimits.max_cells"
        )


def cell_centres_xy(
    shape: tuple[int, int], resolution_m: float, origin_xy_m: tuple[float, float]
) -> np.ndarray:
    """Map-frame centres of the cells of an (H, W) grid, row-major from the top. Shape (H·W, 2)."""
    h, w = shape
    x = origin_xy_m[0] + (np.arange(w) + 0.5) * resolution_m
    y = origin_xy_m[1] + (h - 1 - np.arange(h) + 0.5) * resolution_m
    xx, yy = np.meshgrid(x, y)
    return np.column_stack([xx.ravel(), yy.ravel()])


def _row_rectangles(free: np.ndarray) -> np.ndarray:
    """Rectangles (x0, y0, x1, y1) in integer cell units (y up, from the bottom) covering ``free``.

    Shape (K, 4). Runs of free cells per row are found with a diff; identical runs on consecutive
    rows are merged so a rack aisle becomes one rectangle instead of hundreds.
    """
    h, w = free.shape
    padded = np.zeros((h, w + 2), dtype=np.int8)
    padded[:, 1:-1] = free
    edges = np.diff(padded, axis=1)
    rows_s, cols_s = np.nonzero(edges == 1)
    rows_e, cols_e = np.nonzero(edges == -1)
    if rows_s.size == 0:
        return np.zeros((0, 4))
    # Sort runs by (start, end, row) so repeats on consecutive rows are adjacent.
    order = np.lexsort((rows_s, cols_e, cols_s))
    r, s, e = rows_s[order], cols_s[order], cols_e[order]
    new_group = np.ones(r.size, dtype=bool)
    new_group[1:] = (s[1:] != s[:-1]) | (e[1:] != e[:-1]) | (r[1:] != r[:-1] + 1)
    first = np.flatnonzero(new_group)
    last = np.append(first[1:] - 1, r.size - 1)
    top_row, bottom_row = r[first], r[last]
    x0, x1 = s[first], e[first]
    y0 = h - 1 - bottom_row
    y1 = h - top_row
    return np.column_stack([x0, y0, x1, y1]).astype(float)


def mask_to_polygons(
    free: np.ndarray, resolution_m: float, origin_xy_m: tuple[float, float] = (0.0, 0.0)
) -> shapely.Polygon | shapely.MultiPolygon:
    """The exact union of the True cells of ``free`` (shape (H, W), row 0 at top), in metres."""
    rects = _row_rectangles(np.asarray(free, dtype=bool))
    if rects.shape[0] == 0:
        return shapely.Polygon()
    boxes = shapely.box(rects[:, 0], rects[:, 1], rects[:, 2], rects[:, 3])
    merged = shapely.union_all(boxes)
    # Integer coordinates made the union exact; collinear vertices left over are removed losslessly.
    merged = shapely.simplify(merged, 0.0)
    ox, oy = origin_xy_m
    return shapely.transform(merged, lambda c: c * resolution_m + np.array([ox, oy]))


def polygons_to_mask(
    geometry: shapely.Geometry,
    shape: tuple[int, int],
    resolution_m: float,
    origin_xy_m: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """True where a cell's centre lies inside ``geometry``. Shape (H, W), row 0 at the top."""
    centres = cell_centres_xy(shape, resolution_m, origin_xy_m)
    shapely.prepare(geometry)
    inside = shapely.contains_xy(geometry, centres[:, 0], centres[:, 1])
    return inside.reshape(shape)


def polygon_parts(geometry: shapely.Geometry) -> list[shapely.Polygon]:
    """The polygons of a Polygon / MultiPolygon / collection (empty parts dropped)."""
    parts = shapely.get_parts(geometry)
    return [p for p in parts if isinstance(p, shapely.Polygon) and not p.is_empty]


def map_from_grid(
    grid: OccupancyGrid,
    name: str = "grid",
    yaw_rad: float = 0.0,
    limits: MapLimits | None = None,
    metadata: dict | None = None,
) -> Map:
    """A ``Map`` whose free space is exactly the free cells of ``grid``.

    The boundary is the grid's extent; the obstacles are the connected pieces of everything that
    is not free (occupied and unknown cells alike), so ``map.free_space`` equals the union of the
    free cells. ``yaw_rad`` rotates the grid about its origin (ROS ``origin[2]``).
    """
    limits = limits or MapLimits()
    check_grid_size(grid.shape, limits)
    h, w = grid.shape
    res = grid.resolution_m
    ox, oy = grid.origin_xy_m
    extent = shapely.box(ox, oy, ox + w * res, oy + h * res)
    free = mask_to_polygons(grid.free, res, grid.origin_xy_m)
    if free.is_empty:
        raise MapGeometryError(f"{name}: the grid has no free cell; nothing to plan in")
    blocked = shapely.difference(extent, free)
    obstacles = polygon_parts(blocked)
    if yaw_rad != 0.0:
        extent = shapely.affinity.rotate(extent, yaw_rad, origin=(ox, oy), use_radians=True)
        obstacles = [
            shapely.affinity.rotate(o, yaw_rad, origin=(ox, oy), use_radians=True)
            for o in obstacles
        ]
    info = {
        "grid": {
            "width_cells": int(w),
            "height_cells": int(h),
            "resolution_m": float(res),
            "origin_xy_m": [float(ox), float(oy)],
            "yaw_rad": float(yaw_rad),
            "free_cells": int(grid.free.sum()),
            "unknown_cells": int(grid.unknown.sum()),
        }
    }
    info.update(metadata or {})
    return Map(
        boundary=extent,
        obstacles=tuple(obstacles),
        name=name,
        metadata=info,
        limits=limits,
    )
