"""Compiled screen: does a straight segment keep a given distance from the territory boundary?

A query attaches start and goal to the skeleton by straight segments that must keep a little
clearance (``candidates._visible``); GEOS's indexed ``dwithin`` answered that at ~0.5 ms a call,
most of a short query. Here each segment is walked in numba over the boundary's segment grid
(``planner.space.segment_grid``, the map's shared one): samples every half cell along it, and at
each the 3 × 3 block of cells around its own, hold every boundary segment that can come within
``need`` of it (each of its points is within a quarter cell of a sample, and ``need`` is asked
to be below half a cell). Segment-to-segment distance is the least of the four end-to-segment
distances unless the two cross (orientation test). Verdicts within :data:`TOL_M` of ``need``,
or a segment outside the grid, are left to GEOS, so the answers are GEOS's own.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynamics.jit import INLINED, KERNEL
from planner.kernels import larger, smaller
from planner.space.segment_grid import SegmentGrid, _point_segment

CLEAR, NEAR, UNSURE = 1, 0, 2
#: Distances this close (m) to the threshold are decided by GEOS (rounding of the formulas).
TOL_M = 1e-7


@njit(**INLINED)
def _segment_segment(ax, ay, bx, by, cx, cy, dx, dy):
    """Distance between segments ab and cd; 0 when they properly cross."""
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if o1 * o2 < 0.0 and o3 * o4 < 0.0:
        return 0.0
    return smaller(
        smaller(
            smaller(_point_segment(ax, ay, cx, cy, dx, dy), _point_segment(bx, by, cx, cy, dx, dy)),
            _point_segment(cx, cy, ax, ay, bx, by),
        ),
        _point_segment(dx, dy, ax, ay, bx, by),
    )


@njit(**KERNEL)
def _screen(a, b, need, origin, cell, nx, ny, ptr, ids, ends, tol):
    out = np.empty(len(a), np.int64)  # np.empty then a fill: see planner.kernels (allocations)
    for k in range(len(a)):
        ax, ay, bx, by = a[k, 0], a[k, 1], b[k, 0], b[k, 1]
        if need[k] >= 0.5 * cell:
            out[k] = UNSURE
            continue
        n = int(math.ceil(math.hypot(bx - ax, by - ay) / (0.5 * cell))) + 1
        verdict = CLEAR
        for step in range(n + 1):
            f = step / n
            fx = (ax + f * (bx - ax) - origin[0]) / cell
            fy = (ay + f * (by - ay) - origin[1]) / cell
            if not (0.0 <= fx < nx and 0.0 <= fy < ny):
                verdict = UNSURE
                break
            ci, cj = int(fx), int(fy)
            for j in range(larger(cj - 1, 0), smaller(cj + 1, ny - 1) + 1):
                for i in range(larger(ci - 1, 0), smaller(ci + 1, nx - 1) + 1):
                    c = j * nx + i
                    for q in range(ptr[c], ptr[c + 1]):
                        e = ids[q]
                        d = _segment_segment(
                            ax, ay, bx, by, ends[e, 0], ends[e, 1], ends[e, 2], ends[e, 3]
                        )
                        if d < need[k] - tol:
                            verdict = NEAR
                        elif d < need[k] + tol and verdict == CLEAR:
                            verdict = UNSURE
                    if verdict == NEAR:
                        break
                if verdict == NEAR:
                    break
            if verdict == NEAR:
                break
        out[k] = verdict
    return out


def screen_segments(
    grid: SegmentGrid, a: np.ndarray, b: np.ndarray, need: np.ndarray
) -> np.ndarray:
    """For each segment a[i] → b[i] (Shapes (N, 2), m): :data:`CLEAR` if every boundary segment
    is at least ``need[i]`` (m, Shape (N,)) from it, :data:`NEAR` if one is closer, else
    :data:`UNSURE` (within :data:`TOL_M` of it, outside the grid, or ``need`` not below half a
    cell). Shape (N,) int."""
    nx, ny = grid.shape
    # Writable C arrays (callers may pass read-only ones): one specialisation of the kernel.
    return _screen(
        np.require(a, float, "CW"),
        np.require(b, float, "CW"),
        np.require(need, float, "CW"),
        grid.origin,
        grid.cell_m,
        nx,
        ny,
        grid.ptr,
        grid.ids,
        grid.ends,
        TOL_M,
    )
