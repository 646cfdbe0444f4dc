"""Exact distance to the nearest of many segments, compiled, for points along paths.

The segments are bucketed in a uniform grid (each in every cell its bounding box touches). For a
point the cells are visited in square rings around its own; once the best distance found is no
more than the distance to the outside of the rings visited, no other segment can be closer, so
the minimum is exact. The point-segment distance is GEOS's ``Distance::pointToSegment``
operation for operation (as in ``planner.clearance``), so the result equals GEOS's nearest
distance bit for bit. Points outside the grid's box are left to the caller (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dynamics.jit import INLINED, KERNEL
from planner.kernels import larger, smaller

#: Aimed-at number of segment registrations per cell (sets the cell size from the data).
_PER_CELL = 4.0


@dataclass(frozen=True, eq=False)
class SegmentGrid:
    """Segments bucketed in a uniform grid.

    Attributes:
        origin: lower-left corner (m), Shape (2,).
        cell_m: cell side (m).
        shape: cells along x and y.
        ptr: CSR row pointers per cell (row-major, x fastest), Shape (nx * ny + 1,).
        ids: segment ids by cell, Shape (R,).
        ends: (ax, ay, bx, by) per segment, Shape (S, 4), m.
    """

    origin: np.ndarray
    cell_m: float
    shape: tuple[int, int]
    ptr: np.ndarray
    ids: np.ndarray
    ends: np.ndarray

    @classmethod
    def of(cls, seg_start: np.ndarray, seg_end: np.ndarray) -> SegmentGrid:
        """Grid of the segments seg_start[i] → seg_end[i] (Shape (S, 2) each, S >= 1)."""
        ends = np.column_stack([seg_start, seg_end]).astype(float)
        lo = np.minimum(seg_start, seg_end).min(axis=0)
        hi = np.maximum(seg_start, seg_end).max(axis=0)
        extent = np.maximum(hi - lo, 1e-9)
        total = float(np.hypot(*(seg_end - seg_start).T).sum())
        # cells about as long as _PER_CELL segments' worth of boundary, at most ~4 per segment
        cell = max(total / len(ends) * _PER_CELL / 2.0, math.sqrt(extent.prod() / (4 * len(ends))))
        cell = max(cell, float(extent.max()) / 4096.0)
        nx, ny = (int(v) for v in np.floor(extent / cell) + 1)
        x0, y0 = np.minimum(ends[:, 0], ends[:, 2]), np.minimum(ends[:, 1], ends[:, 3])
        x1, y1 = np.maximum(ends[:, 0], ends[:, 2]), np.maximum(ends[:, 1], ends[:, 3])
        i0 = np.clip(((x0 - lo[0]) / cell).astype(np.int64), 0, nx - 1)
        i1 = np.clip(((x1 - lo[0]) / cell).astype(np.int64), 0, nx - 1)
        j0 = np.clip(((y0 - lo[1]) / cell).astype(np.int64), 0, ny - 1)
        j1 = np.clip(((y1 - lo[1]) / cell).astype(np.int64), 0, ny - 1)
        cells, segs = _registrations(i0, i1, j0, j1, nx)
        order = np.argsort(cells, kind="stable")
        ptr = np.searchsorted(cells[order], np.arange(nx * ny + 1)).astype(np.int64)
        return cls(lo.astype(float), float(cell), (nx, ny), ptr, segs[order], ends)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact distance (m) to the nearest segment; NaN outside the grid. Shape (N,)."""
        pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
        nx, ny = self.shape
        return _nearest(pts, self.origin, self.cell_m, nx, ny, self.ptr, self.ids, self.ends)


def _registrations(
    i0: np.ndarray, i1: np.ndarray, j0: np.ndarray, j1: np.ndarray, nx: int
) -> tuple[np.ndarray, np.ndarray]:
    """(cell, segment) pairs: segment s in every cell of its box [i0, i1] × [j0, j1] (int, Shape
    (S,) each), row by row, x fastest; Shape (R,) each. Vectorised, not compiled: it runs once
    per grid, and compiling it was most of a second of a fresh install's first plan."""
    width = i1 - i0 + 1
    counts = width * (j1 - j0 + 1)
    segs = np.repeat(np.arange(len(i0), dtype=np.int64), counts)
    k = np.arange(len(segs), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    w = width[segs]
    return (j0[segs] + k // w) * nx + i0[segs] + k % w, segs


@njit(**INLINED)
def _point_segment(px, py, ax, ay, bx, by):
    """GEOS's Distance::pointToSegment, as planner.clearance._point_segment_distance."""
    bax, bay = bx - ax, by - ay
    len2 = bax * bax + bay * bay
    if len2 == 0.0:
        dxa, dya = px - ax, py - ay
        return np.sqrt(dxa * dxa + dya * dya)
    r = ((px - ax) * bax + (py - ay) * bay) / len2
    if r <= 0.0:
        dxa, dya = px - ax, py - ay
        return np.sqrt(dxa * dxa + dya * dya)
    if r >= 1.0:
        dxb, dyb = px - bx, py - by
        return np.sqrt(dxb * dxb + dyb * dyb)
    s = ((ay - py) * bax - (ax - px) * bay) / len2
    return np.abs(s) * np.sqrt(len2)


@njit(**KERNEL)
def _nearest(pts, origin, cell, nx, ny, ptr, ids, ends):
    out = np.empty(len(pts))
    for k in range(len(pts)):
        px, py = pts[k, 0], pts[k, 1]
        fx, fy = (px - origin[0]) / cell, (py - origin[1]) / cell
        if not (0.0 <= fx < nx and 0.0 <= fy < ny):
            out[k] = np.nan
            continue
        ci, cj = int(fx), int(fy)
        best = np.inf
        r = 0
        while True:
            for j in range(larger(cj - r, 0), smaller(cj + r, ny - 1) + 1):
                edge_row = j == cj - r or j == cj + r
                step = 1 if edge_row else 2 * r
                i = ci - r
                while i <= ci + r:
                    if 0 <= i < nx:
                        c = j * nx + i
                        for q in range(ptr[c], ptr[c + 1]):
                            e = ids[q]
                            ax, ay, bx, by = ends[e, 0], ends[e, 1], ends[e, 2], ends[e, 3]
                            d = _point_segment(px, py, ax, ay, bx, by)
                            if d < best:
                                best = d
                    i += step
            # distance from the point to the outside of the (2r + 1)² block of cells visited
            left = px - (origin[0] + (ci - r) * cell)
            right = origin[0] + (ci + r + 1) * cell - px
            down = py - (origin[1] + (cj - r) * cell)
            up = origin[1] + (cj + r + 1) * cell - py
            reach = smaller(smaller(smaller(left, right), down), up)
            covers_all = ci - r <= 0 and cj - r <= 0 and ci + r >= nx - 1 and cj + r >= ny - 1
            # a margin so that rounding in the cell of a segment on a block side cannot matter
            if best <= reach - 1e-9 * (1.0 + reach) or covers_all:
                break
            r += 1
        out[k] = best
    return out
