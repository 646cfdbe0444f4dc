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

import math
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.spatial import cKDTree

from planner.space.segment_grid import SegmentGrid

#: Relative and absolute widening (-, m) of the candidate boxes, so that rounding in the sample
#: coordinates or in the distance itself can never drop the nearest segment.
_BOX_MARGIN_REL = 1e-9
_BOX_MARGIN_M = 1e-9
#: Spacing (m) of the boundary points behind :func:`geometry_boundary_index`: denser points give
#: a tighter upper bound, so fewer candidate segments per query point.
INDEX_SAMPLE_SPACING_M = 0.2

_SHARED: dict[int, tuple[weakref.ref, BoundaryIndex]] = {}
_SHARED_LOCK = threading.Lock()


@dataclass(frozen=True)
class BoundaryIndex:
    """Boundary segments and points on them, indexed for :func:`exact_boundary_distance`.

    Attributes:
        segments: STRtree of the boundary's two-point LineStrings.
        seg_start: first vertex of each segment, Shape (S, 2), m.
        seg_end: second vertex of each segment, Shape (S, 2), m.
        samples: KD-tree of points lying on the boundary (m); any such points give a valid
            upper bound, denser ones a tighter one.
        grid: the segments bucketed for the compiled search (planner.segment_grid), if built:
            then it answers the points inside its box.
    """

    segments: shapely.STRtree
    seg_start: np.ndarray
    seg_end: np.ndarray
    samples: cKDTree
    grid: SegmentGrid | None = None


def boundary_index(
    segment_tree: shapely.STRtree, boundary_points: np.ndarray, *, grid: bool = False
) -> BoundaryIndex:
    """Index for :func:`exact_boundary_distance`.

    Args:
        segment_tree: STRtree of two-point LineStrings (``planner.graph.skeleton.boundary_tree``).
        boundary_points: points on those segments, Shape (N, 2), m, N >= 1.
        grid: also bucket the segments for the compiled search (worth it for an index queried
            many times, as a map's shared one is).
    """
    ends = shapely.get_coordinates(segment_tree.geometries).reshape(-1, 2, 2)
    pts = np.asarray(boundary_points, dtype=float).reshape(-1, 2)
    if len(pts) == 0 or len(ends) == 0:
        raise ValueError("a boundary index needs at least one segment and one point on it")
    start, end = ends[:, 0].copy(), ends[:, 1].copy()
    return BoundaryIndex(
        segment_tree, start, end, cKDTree(pts), SegmentGrid.of(start, end) if grid else None
    )


def boundary_segments(geom: shapely.Geometry) -> np.ndarray:
    """The boundary of a (Multi)Polygon as two-point LineStrings, Shape (S,)."""
    rings = shapely.get_rings(shapely.get_parts(geom))
    coords, ring_id = shapely.get_coordinates(rings, return_index=True)
    same = ring_id[1:] == ring_id[:-1]
    return shapely.linestrings(np.stack([coords[:-1][same], coords[1:][same]], axis=1))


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
    if index.grid is not None:
        out = index.grid.distance(pts)
        rest = np.isnan(out)
        if np.any(rest):
            out[rest] = _searched_distance(index, pts[rest])
        return out
    return _searched_distance(index, pts)


def _searched_distance(index: BoundaryIndex, pts: np.ndarray) -> np.ndarray:
    """The distances by KD-tree bound, STRtree envelope query and the formula in numpy."""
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


def geometry_boundary_index(geom: shapely.Geometry) -> BoundaryIndex:
    """The :class:`BoundaryIndex` of a territory geometry's boundary, built once per geometry.

    Kept while the geometry lives (keyed by identity, dropped with it), so every spline fit and
    query on one prepared map shares one index instead of rebuilding the boundary's STRtree
    (for a large map that rebuild cost more than the fit itself).
    """
    key = id(geom)
    with _SHARED_LOCK:
        hit = _SHARED.get(key)
        if hit is not None and hit[0]() is geom:
            return hit[1]
    rings = shapely.get_rings(shapely.get_parts(geom))
    samples = shapely.get_coordinates(shapely.segmentize(rings, INDEX_SAMPLE_SPACING_M))
    index = boundary_index(shapely.STRtree(boundary_segments(geom)), samples, grid=True)
    with _SHARED_LOCK:
        _SHARED[key] = (weakref.ref(geom, lambda _, k=key: _SHARED.pop(k, None)), index)
    return index


#: Spacing (m) of the spline samples at which a path's clearance is measured.
CLEARANCE_STEP_M = 0.05


def prepared_boundary(geometry: shapely.Geometry) -> shapely.Geometry:
    """The boundary of ``geometry``, GEOS-prepared for many distance queries."""
    boundary = shapely.boundary(geometry)
    shapely.prepare(boundary)
    return boundary


def path_clearance(
    path: Any, geometry: shapely.Geometry
) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
    """Clearance along ``path`` (``PathSpline`` interface): distance to the territory's boundary.

    The distances are :func:`exact_boundary_distance` over the geometry's shared index (the
    compiled grid search): the values GEOS's distance to the boundary gives, bit for bit, at
    about a ninth of the cost of a prepared ``shapely.distance`` per sample (a long route has
    tens of thousands of samples).

    Returns:
        ``(clearance(s) for arc lengths s (m, Shape (N,)) → m, Shape (N,); its minimum in m)``,
        interpolated between samples ``CLEARANCE_STEP_M`` apart.
    """
    s = np.linspace(
        0.0, path.length_m, max(int(math.ceil(path.length_m / CLEARANCE_STEP_M)), 2) + 1
    )
    c = exact_boundary_distance(geometry_boundary_index(geometry), path.position(s))
    return (lambda q: np.interp(np.asarray(q, float), s, c)), float(c.min())


class LazyClearance:
    """``path_clearance`` of a path, computed when first called or asked for its minimum."""

    def __init__(self, path: Any, geometry: shapely.Geometry) -> None:
        self._args = (path, geometry)
        self._fn: tuple[Callable[[np.ndarray], np.ndarray], float] | None = None

    def _get(self) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
        if self._fn is None:
            self._fn = path_clearance(*self._args)
        return self._fn

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Clearance (m, Shape (N,)) at arc lengths ``s`` (m, Shape (N,))."""
        return self._get()[0](s)

    @property
    def minimum_m(self) -> float:
        """Smallest clearance along the path (m)."""
        return self._get()[1]
