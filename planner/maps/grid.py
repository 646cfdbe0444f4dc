"""Occupancy grids ↔ polygons, cell-exact.

A grid is a boolean array ``free`` of shape (H, W) with **row 0 at the top** (image order), square
cells of ``resolution_m`` and ``origin_xy_m`` = the map-frame position of the lower-left corner of
the lower-left cell (ROS map_server's convention). Cell (row i, column j) covers
``x ∈ [ox + j·res, ox + (j+1)·res]``, ``y ∈ [oy + (H−1−i)·res, oy + (H−i)·res]``.

``mask_to_polygons`` returns exactly the union of the free cells: the boundary rings are traced
along the cell edges in integer cell coordinates (a compiled walk, time ∝ cells) and only their
corners are kept, before scaling to metres, so no free space is lost or invented and no erosion
happens.
``polygons_to_mask`` is its inverse: a cell is free iff its centre is inside the geometry, which for
cell-aligned polygons reproduces the grid exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.affinity
from numba import njit
from scipy import ndimage

from dynamics.jit import INNER, KERNEL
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


@njit(**INNER)
def _edge_exists(pad: np.ndarray, x: int, y: int, d: int) -> bool:
    """Is there a boundary edge leaving vertex (x, y) in direction d with a free cell on its left?

    ``pad`` is the mask with y up and one empty cell of border: cell (x, y) is pad[y + 1, x + 1],
    so the cells around vertex (x, y) are pad[y, x] (SW), pad[y, x + 1] (SE), pad[y + 1, x] (NW)
    and pad[y + 1, x + 1] (NE).
    """
    sw, se = pad[y, x], pad[y, x + 1]
    nw, ne = pad[y + 1, x], pad[y + 1, x + 1]
    if d == 0:
        return ne and not se
    if d == 1:
        return nw and not ne
    if d == 2:
        return sw and not nw
    return se and not sw


@njit(**KERNEL)
def _trace_rings(pad: np.ndarray, edges: int):
    """The boundary rings of the free cells, free on their left (shells CCW, holes CW, y up).

    At a vertex where free cells meet only diagonally the walk turns left, around the cell it
    follows, so each ring bounds cells joined by edges (4-connected) and no shell touches itself;
    a hole ring can pass such a vertex twice (two holes meeting at a point), which the caller
    splits. Only corners are kept. ``edges``: the number of boundary edges (``_boundary_edges``),
    which bounds the output: a ring of m edges keeps at most m corners and its first one twice,
    and has at least 4 edges. Returns the corner coordinates (Shape (K, 2), integer cell units),
    the start of each ring in them (Shape (R + 1,)), each ring's first left cell (Shape (R, 2):
    x, y) and whether a ring passes a vertex twice (Shape (R,), 0 or 1).

    Arrays sized by that bound, not lists: numba's list code (append, growth, the copy into
    arrays) was most of this kernel's compile time. Kernels do not check bounds, so ``edges``
    must be ``_boundary_edges(pad)`` exactly (``mask_to_polygons`` is the one caller): a smaller
    count writes past the arrays.
    """
    h, w = pad.shape[0] - 2, pad.shape[1] - 2
    # np.empty then a fill: see planner.kernels (allocations); bytes, the grid may be large
    seen = np.empty((h + 1, w + 1), np.uint8)  # bit d: the edge leaving in direction d
    seen[:] = 0
    last_ring = np.empty((h + 1, w + 1), np.int64)
    last_ring[:] = -1
    rings_max = edges // 4
    coords = np.empty((edges + 2 * rings_max, 2))
    starts = np.empty(rings_max + 1, np.int64)
    left_cells = np.empty((rings_max, 2), np.int64)
    twice = np.empty(rings_max, np.int64)
    starts[0] = 0
    dx = (1, 0, -1, 0)
    dy = (0, 1, 0, -1)
    n, ring = 0, 0
    for y0 in range(h + 1):
        for x0 in range(w + 1):
            for d0 in range(4):
                if seen[y0, x0] & (1 << d0) or not _edge_exists(pad, x0, y0, d0):
                    continue
                # the left cell of the first edge names the ring's 4-connected component
                left_cells[ring, 0] = x0 if d0 == 0 or d0 == 3 else x0 - 1
                left_cells[ring, 1] = y0 if d0 <= 1 else y0 - 1
                twice[ring] = 0
                x, y, d = x0, y0, d0
                coords[n, 0], coords[n, 1] = x0, y0
                n += 1
                while True:
                    seen[y, x] |= 1 << d
                    x, y = x + dx[d], y + dy[d]
                    nd = -1
                    for turn in (1, 0, 3):  # left, straight, right
                        c = (d + turn) % 4
                        if _edge_exists(pad, x, y, c):
                            nd = c
                            break
                    if x == x0 and y == y0 and nd == d0:
                        break
                    if nd != d:
                        coords[n, 0], coords[n, 1] = x, y
                        n += 1
                        if last_ring[y, x] == ring:
                            twice[ring] = 1
                        last_ring[y, x] = ring
                    d = nd
                coords[n, 0], coords[n, 1] = x0, y0
                n += 1
                ring += 1
                starts[ring] = n
    return coords[:n], starts[: ring + 1], left_cells[:ring], twice[:ring]


def _boundary_edges(pad: np.ndarray) -> int:
    """The number of unit edges between a free and a blocked cell of ``pad`` (Shape (H, W), bool):
    the boundary rings' total length in cells."""
    return int(
        np.count_nonzero(pad[1:, :] != pad[:-1, :]) + np.count_nonzero(pad[:, 1:] != pad[:, :-1])
    )


def _split_rings(
    coords: np.ndarray, starts: np.ndarray, left: np.ndarray, twice: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``_trace_rings``' output with each ring that passes a vertex twice cut there into simple
    closed rings (holes meeting at a point; all keep the ring's left cell)."""
    rings, lefts = [], []
    for i in range(len(starts) - 1):
        ring = coords[starts[i] : starts[i + 1]]
        parts = _split_at_repeats(ring) if twice[i] else [ring]
        rings += parts
        lefts += [left[i]] * len(parts)
    sizes = np.array([len(r) for r in rings])
    return np.concatenate(rings), np.r_[0, np.cumsum(sizes)], np.array(lefts)


def _split_at_repeats(ring: np.ndarray) -> list[np.ndarray]:
    """A closed ring (Shape (K, 2), first = last) cut into simple closed rings where it passes a
    vertex twice."""
    stack: list[tuple[float, float]] = []
    at: dict[tuple[float, float], int] = {}
    out = []
    for p in map(tuple, ring[:-1].tolist()):
        if p in at:
            i = at[p]
            loop = stack[i:]
            for q in loop[1:]:
                del at[q]
            del stack[i + 1 :]
            out.append(np.array([*loop, p]))
        else:
            at[p] = len(stack)
            stack.append(p)
    out.append(np.array([*stack, stack[0]]))
    return out


def mask_to_polygons(
    free: np.ndarray, resolution_m: float, origin_xy_m: tuple[float, float] = (0.0, 0.0)
) -> shapely.Polygon | shapely.MultiPolygon:
    """The exact union of the True cells of ``free`` (shape (H, W), row 0 at top), in metres.

    The rings are traced along the cell edges in integer cell units (time ∝ cells + boundary,
    where a union of rectangles grew faster than the area), one polygon per 4-connected group of
    cells; cells meeting only at a corner touch there, as in a union.
    """
    free = np.asarray(free, dtype=bool)
    h, w = free.shape
    pad = np.zeros((h + 2, w + 2), dtype=np.bool_)
    pad[1:-1, 1:-1] = free[::-1]
    coords, starts, left, twice = _trace_rings(pad, _boundary_edges(pad))
    if len(starts) == 1:
        return shapely.Polygon()
    if twice.any():
        coords, starts, left = _split_rings(coords, starts, left, twice)
    sizes = np.diff(starts)
    ring_of = np.repeat(np.arange(len(sizes)), sizes)
    x, y = coords[:, 0], coords[:, 1]
    # twice the signed area of each ring (shoelace); shells run counter-clockwise
    cross = x[:-1] * y[1:] - x[1:] * y[:-1]
    same = ring_of[1:] == ring_of[:-1]
    area2 = np.bincount(ring_of[:-1][same], weights=cross[same], minlength=len(sizes))
    labels, _ = ndimage.label(pad)  # 4-connected, as the rings are traced
    component = labels[left[:, 1] + 1, left[:, 0] + 1]
    # each component's shell first, then its holes
    order = np.lexsort((area2 < 0, component))
    sizes_o = sizes[order]
    take = np.repeat(starts[:-1][order] - (np.cumsum(sizes_o) - sizes_o), sizes_o)
    take += np.arange(len(take))
    ring_index = np.repeat(np.arange(len(order)), sizes_o)
    ring_geoms = shapely.linearrings(coords[take], indices=ring_index)
    _, polygon_of = np.unique(component[order], return_inverse=True)
    polygons = shapely.polygons(ring_geoms, indices=polygon_of)
    merged = polygonal(polygons)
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


def polygonal(parts) -> shapely.Polygon | shapely.MultiPolygon:
    """One geometry of polygons ``parts`` (a sequence or array of Polygon): an empty Polygon if
    there are none, the part itself if one, else their MultiPolygon."""
    if len(parts) == 0:
        return shapely.Polygon()
    if len(parts) == 1:
        return parts[0]
    # shapely.MultiPolygon(list) re-tests every part for emptiness in Python: ~2 µs a part
    return shapely.multipolygons(parts)


def polygon_parts(geometry: shapely.Geometry) -> list[shapely.Polygon]:
    """The polygons of a Polygon / MultiPolygon / collection, or an array of them, at any depth
    of nesting (empty parts and non-polygonal ones dropped)."""
    parts = shapely.get_parts(geometry)
    # vectorised: a level piece of a large map has thousands of parts (Python tests ~2 µs each)
    kind = shapely.get_type_id(parts)
    while (nested := kind >= shapely.GeometryType.MULTIPOINT).any():
        # a collection holding a MultiPolygon or another collection: flatten one level more
        parts = np.concatenate([parts[~nested], shapely.get_parts(parts[nested])])
        kind = shapely.get_type_id(parts)
    keep = (kind == shapely.GeometryType.POLYGON) & ~shapely.is_empty(parts)
    return list(parts[keep])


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
