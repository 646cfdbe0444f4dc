"""Exact distance to a polygon boundary for many points at once (the skeleton's clearances).

GEOS's indexed nearest-neighbour query (``STRtree.query_nearest``) costs several µs per point,
and the skeleton needs the clearance of every vertex of every polyline. Here the nearest boundary
*sample* (one KD-tree query over points lying on the boundary) bounds each point's distance from
above; one envelope query of the segment STRtree with boxes of that half-width returns every
segment that can be as close; the point–segment distances of those candidates are evaluated in
numpy with GEOS's own formula (``geos::algorithm::Distance::pointToSegment``), so the result is
the one ``STRtree.query_nearest(..., return_distance=True)`` gives, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree

#: Relative and absolute widening (-, m) of the candidate boxes, so that rounding in the sample
#: coordinates or in the distance itself can never drop the nearest segment.
_BOX_MARGIN_REL = 1e-9
_BOX_MARGIN_M = 1e-9


@dataclass(frozen=True)
class BoundaryIndex:
    """Boundary segments and points on them, indexed for :func:`exact_boundary_distance`.

    Attributes:
        segments: STRtree of the boundary's two-point LineStrings.
        seg_start: first vertex of each segment, Shape (S, 2), m.
        seg_end: second vertex of each segment, Shape (S, 2), m.
        samples: KD-tree of points lying on the boundary (m); any such points give a valid
            upper bound, denser ones a tighter one.
    """

    segments: shapely.STRtree
    seg_start: np.ndarray
    seg_end: np.ndarray
    samples: cKDTree


def boundary_index(segment_tree: shapely.STRtree, boundary_points: np.ndarray) -> BoundaryIndex:
    """Index for :func:`exact_boundary_distance`.

    Args:
        segment_tree: STRtree of two-point LineStrings (``planner.graph.skeleton.boundary_tree``).
        boundary_points: points on those segments, Shape (N, 2), m, N >= 1.
    """
    ends = shapely.get_coordinates(segment_tree.geometries).reshape(-1, 2, 2)
    pts = np.asarray(boundary_points, dtype=float).reshape(-1, 2)
    if len(pts) == 0 or len(ends) == 0:
        raise ValueError("a boundary index needs at least one segment and one point on it")
    return BoundaryIndex(segment_tree, ends[:, 0].copy(), ends[:, 1].copy(), cKDTree(pts))


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """GEOS's ``Distance::pointToSegment``, operation for operation. Shapes (M, 2) -> (M,)."""
    px, py, ax, ay, bx, by = p[:, 0], p[:, 1], a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    bax, bay = bx - ax, by - ay
    len2 = bax * bax + bay * bay
    degenerate = len2 == 0.0
    len2_safe = np.where(degenerate, 1.0, len2)
    r = ((px - ax) * bax + (py - ay) * bay) / len2_safe
    s = ((ay - py) * bax - (ax - px) * bay) / len2_safe
    dxa, dya, dxb, dyb = px - ax, py - ay, px - bx, py - by
    to_a = np.sqrt(dxa * dxa + dya * dya)
    to_b = np.sqrt(dxb * dxb + dyb * dyb)
    inner = np.abs(s) * np.sqrt(len2)
    return np.where(degenerate | (r <= 0.0), to_a, np.where(r >= 1.0, to_b, inner))


def exact_boundary_distance(index: BoundaryIndex, points: np.ndarray) -> np.ndarray:
    """Exact distance (m) from each point to the nearest indexed segment. Shape (N,) for (N, 2)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must have finite coordinates (m)")
    upper, _ = index.samples.query(pts)
    half = upper * (1.0 + _BOX_MARGIN_REL) + _BOX_MARGIN_M
    boxes = shapely.box(pts[:, 0] - half, pts[:, 1] - half, pts[:, 0] + half, pts[:, 1] + half)
    qi, si = index.segments.query(boxes)
    order = np.argsort(qi, kind="stable")
    qi, si = qi[order], si[order]
    d = _point_segment_distance(pts[qi], index.seg_start[si], index.seg_end[si])
    out = np.full(len(pts), np.inf)
    if len(qi):
        starts = np.r_[0, np.flatnonzero(np.diff(qi)) + 1]
        out[qi[starts]] = np.minimum.reduceat(d, starts)
    missing = ~np.isfinite(out)
    if np.any(missing):
        # only if the samples were not on the segments; GEOS answers those points itself
        _, dist = index.segments.query_nearest(
            shapely.points(pts[missing]), return_distance=True, all_matches=False
        )
        out[missing] = dist
    return out
