"""Geometry for time: a candidate route's path bent inside the territory to be traversed faster.

The skeleton keeps the largest clearance; the territory already holds every safety margin the
vehicle needs, so clearance beyond the spline margin only costs time. The skeleton route fixes
the homotopy class (which side of each obstacle to pass); inside it the path is re-shaped:

* **Corridor.** The route resampled every ``step_m``; around each sample a disc of radius
  ``clearance − reserve`` (the clearance a lower bound by the 1-Lipschitz distance function, from
  the route's own clearance at its vertices: no new distance queries). Every point of a disc is
  at least ``reserve`` from the territory edge.
* **Band.** An elastic band through the discs: point i stays in disc i, the ends are the poses;
  it minimises tension ``Σ|Δp|²/h`` (length: the taut string in the limit) plus stiffness
  ``β Σ|Δ²p|²/h³`` (≈ β∫|r''|² ds: wider, faster corners) plus optionally a clearance weight
  ``w Σ|p − c|² h`` pulling back to the centre line, by accelerated projected gradient (FISTA).
* **Time.** Bands for a few stiffnesses β (warm-started from one another) each become a
  smoothing spline, scored by ``score(spline)`` (the caller's coarse grid-only profile time, with
  the yaw, curvature and DESIGN §2 limits inside it). The fastest spline whose dense samples keep
  the margin (checked with shapely, exact distances) is returned; the caller keeps the skeleton
  spline when that is faster.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import shapely
from numba import njit
from scipy.spatial import cKDTree

from dynamics.jit import KERNEL
from planner.graph.weights import resample_polyline
from planner.path.penalised_fit import penalised_fit
from planner.path.splines import PathSpline, SplineError, make_path_spline
from planner.space.clearance import exact_boundary_distance, geometry_boundary_index

#: Band stiffnesses β (m²) tried, in order (0 would be the taut string); each warm-starts the
#: next. Two stiffnesses keep 99.8 % of the gain of (0, 2, 8, 32) at about a third of its CPU
#: (the taut string itself verifies worst: its corners need the most tightening).
STIFFNESSES_M2 = (2.0, 32.0)
#: Spacing (m) of the band points along the route.
BAND_STEP_M = 0.5
#: Extra distance (m) the band keeps beyond the spline margin: room for the spline's smoothing.
RESERVE_EXTRA_M = 0.03
#: Iterations of the projected gradient per stiffness (the warm start makes later ones short).
BAND_ITERATIONS = 600
#: Spacing (m) of the samples on which the margin is checked.
CHECK_STEP_M = 0.05
#: Segments per quarter circle of the eroded territory's offset arcs.
_QUAD_SEGS = 8
#: Largest distance (m) the spline may run from the chords between its check samples; the eroded
#: territory is eroded by this much more than the margin, so covering the chords covers the path.
SAGITTA_M = 1e-3
#: Spacing (m) of the exact-distance samples where less than the margin is required.
_FINE_STEP_M = 0.005


@dataclass(frozen=True)
class Corridor:
    """Discs along a route, each inside the territory shrunk by ``reserve_m``.

    Attributes:
        centres: disc centres on the route, Shape (N, 2), m; the first and last are the poses.
        radii: disc radii (m), Shape (N,); 0 pins a point to the route (and the two ends).
        clearance: lower bound of the territory clearance at each centre (m), Shape (N,).
        step_m: spacing of the centres along the route (m).
        reserve_m: distance every disc point keeps from the territory edge (m).
    """

    centres: np.ndarray
    radii: np.ndarray
    clearance: np.ndarray
    step_m: float
    reserve_m: float


@dataclass(frozen=True)
class Optimised:
    """The fastest band spline found for one route.

    Attributes:
        spline: the path; keeps the margin at every dense sample.
        score_s: its ``score`` (coarse profile time, s).
        stiffness_m2: the band stiffness β it came from (m²).
        points: the band it was fitted to, Shape (N, 2), m.
        evaluations: how many splines were scored (one per stiffness with a spline).
        scores_s: the score of each tried stiffness; inf where it gave no spline or its spline
            was checked and failed the margin (a slower one than the returned spline is not
            checked).
    """

    spline: PathSpline
    score_s: float
    stiffness_m2: float
    points: np.ndarray
    evaluations: int
    scores_s: tuple[float, ...]


def corridor(
    route_xy: np.ndarray,
    route_clearance_m: np.ndarray,
    reserve_m: float,
    step_m: float = BAND_STEP_M,
) -> Corridor:
    """The disc corridor of a route (see the module docstring).

    Args:
        route_xy: the route, start to goal, Shape (K, 2), m.
        route_clearance_m: exact clearance at each route vertex, Shape (K,), m.
        reserve_m: distance every disc point keeps from the territory edge (m).
        step_m: largest spacing of the disc centres (m).
    """
    xy = np.asarray(route_xy, float)
    clear = np.asarray(route_clearance_m, float)
    if xy.ndim != 2 or xy.shape[1] != 2 or clear.shape != (len(xy),) or len(xy) < 2:
        raise ValueError("route_xy must be (K, 2) with K >= 2 and route_clearance_m (K,)")
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s_route = np.r_[0.0, np.cumsum(seg)]
    length = float(s_route[-1])
    if not length > 0.0:
        raise ValueError("the route has no length")
    n = max(int(math.ceil(length / step_m)), 2)
    centres, s = resample_polyline(xy, length / n)
    # Clearance is 1-Lipschitz: at distance d along a segment from a vertex of clearance c it is
    # at least c - d; the better of the segment's two ends bounds it from below.
    j = np.clip(np.searchsorted(s_route, s, side="right") - 1, 0, len(seg) - 1)
    d0 = s - s_route[j]
    d1 = s_route[j + 1] - s
    lower = np.maximum(clear[j] - d0, clear[j + 1] - d1)
    radii = np.maximum(lower - reserve_m, 0.0)
    radii[[0, -1]] = 0.0
    return Corridor(centres, radii, np.maximum(lower, 0.0), length / n, float(reserve_m))


@njit(**KERNEL, error_model="numpy")
def _band_kernel(
    x: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    h: float,
    beta: float,
    w: float,
    iterations: int,
) -> np.ndarray:
    """FISTA on tension + stiffness + clearance weight (module docstring), projected onto each
    point's disc after every step. ``x`` (N, 2): the start, inside its discs; returns the band.

    Each sweep computes the segment (tension) and triple (stiffness) forces first, then each
    point's gradient as the sum of its five (zero-padded at the ends) in the order the earlier
    scatter passes added them, so the band is the same to the bit; one array per coordinate
    keeps every loop unit-stride (vectorised)."""
    n = x.shape[0]
    # h * h * h, not h**3: numba compiles its integer power as a function of its own per
    # calling kernel's options (~0.1 s of a first run); the same two products, the same bits
    h3 = h * h * h
    lip = 8.0 / h + 32.0 * beta / h3 + 2.0 * w * h
    ka = 2.0 / h
    kb = 2.0 * beta / h3
    kw = 2.0 * w * h
    px, py = x[:, 0].copy(), x[:, 1].copy()
    yx, yy = px.copy(), py.copy()
    cx, cy = centres[:, 0].copy(), centres[:, 1].copy()
    # np.empty then a fill: see planner.kernels (allocations)
    fx, fy = np.empty(n + 1), np.empty(n + 1)
    bx, by = np.empty(n + 2), np.empty(n + 2)
    fx[:] = 0.0
    fy[:] = 0.0
    bx[:] = 0.0
    by[:] = 0.0
    t = 1.0
    for _ in range(iterations):
        for i in range(n - 1):
            fx[i + 1] = (yx[i + 1] - yx[i]) * ka
            fy[i + 1] = (yy[i + 1] - yy[i]) * ka
        if beta > 0.0:
            for i in range(n - 2):
                bx[i + 2] = (yx[i + 2] - 2.0 * yx[i + 1] + yx[i]) * kb
                by[i + 2] = (yy[i + 2] - 2.0 * yy[i + 1] + yy[i]) * kb
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        m = (t - 1.0) / t_new
        for i in range(n):
            gx = (((0.0 + fx[i]) - fx[i + 1]) + bx[i]) - 2.0 * bx[i + 1] + bx[i + 2]
            gy = (((0.0 + fy[i]) - fy[i + 1]) + by[i]) - 2.0 * by[i + 1] + by[i + 2]
            ox = yx[i] - gx / lip - cx[i]
            oy = yy[i] - gy / lip - cy[i]
            if w > 0.0:
                ox -= kw * (yx[i] - cx[i]) / lip
                oy -= kw * (yy[i] - cy[i]) / lip
            r = math.sqrt(ox * ox + oy * oy)
            # (x * 1.0 is x: the select form projects without a branch)
            scale = radii[i] / r if r > radii[i] else 1.0
            qx = cx[i] + ox * scale
            qy = cy[i] + oy * scale
            # the momentum points overwrite y in place: the forces already read it
            yx[i] = qx + m * (qx - px[i])
            yy[i] = qy + m * (qy - py[i])
            px[i] = qx
            py[i] = qy
        t = t_new
    # Written element by element: a slice assignment from an array compiles numba's shape
    # mismatch error (its message formatting), ~2.5 s of a fresh install's compile CPU.
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = px[i]
        out[i, 1] = py[i]
    return out


def _project(p: np.ndarray, cor: Corridor) -> np.ndarray:
    off = p - cor.centres
    dist = np.hypot(off[:, 0], off[:, 1])
    scale = np.where(dist > cor.radii, cor.radii / np.maximum(dist, 1e-300), 1.0)
    return cor.centres + off * scale[:, None]


def relax_band(
    cor: Corridor,
    stiffness_m2: float,
    clearance_weight: float = 0.0,
    start: np.ndarray | None = None,
    iterations: int = BAND_ITERATIONS,
) -> np.ndarray:
    """The elastic band through ``cor``'s discs for stiffness β (m²). Shape (N, 2), m.

    Accelerated projected gradient (FISTA) with the step 1/L of the energy's Lipschitz constant;
    the projection onto each disc keeps every iterate inside the corridor exactly.
    """
    x = _project(cor.centres if start is None else np.asarray(start, float), cor)
    return _band_kernel(
        np.ascontiguousarray(x),
        np.ascontiguousarray(cor.centres),
        np.ascontiguousarray(cor.radii),
        float(cor.step_m),
        float(stiffness_m2),
        float(clearance_weight),
        int(iterations),
    )


def band_spline(points: np.ndarray, tolerance_m: float) -> PathSpline:
    """A quintic smoothing spline through band points, each missed by about ``tolerance_m``,
    starting and ending at the first and last (``penalised_fit``: FITPACK's criterion with a
    knot at every point, one banded solve per trial smoothing).

    Raises:
        SplineError: the points do not make a smooth path.
    """
    pts = np.asarray(points, float)
    keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6]
    pts = pts[keep]
    if len(pts) < 2:
        raise SplineError("a band needs two distinct points")
    k = min(5, len(pts) - 1)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    u = np.r_[0.0, np.cumsum(seg)] / seg.sum()
    u[-1] = 1.0
    w = np.full(len(pts), 1.0 / max(tolerance_m, 1e-6))
    try:
        tck = penalised_fit(pts, u, w, k, float(len(pts)))
    except ValueError as exc:
        raise SplineError(f"no spline through the band: {exc}") from None
    return make_path_spline(tck)


@dataclass(frozen=True)
class Keep:
    """Where a path may run: the territory, its boundary and the territory eroded by the margin.

    Attributes:
        geometry: the territory (shapely, prepared).
        boundary: its boundary (prepared), for exact distances.
        eroded: the territory eroded by slightly more than ``margin_m`` + ``SAGITTA_M``
            (prepared): GEOS draws the offset arcs as chords, so the margin is divided by the
            chord's cosine and every point of ``eroded`` is at least that far from the edge.
        margin_m: distance (m) a path keeps from the edge.
    """

    geometry: object
    boundary: object
    eroded: object
    margin_m: float


def keep_region(geometry, margin_m: float, boundary=None) -> Keep:
    """The :class:`Keep` of a territory for a margin (m); ``boundary``: its prepared boundary."""
    if boundary is None:
        boundary = shapely.boundary(geometry)
        shapely.prepare(boundary)
    shapely.prepare(geometry)
    chord = math.cos(math.pi / (4.0 * _QUAD_SEGS))
    eroded = geometry.buffer(-(margin_m / chord + SAGITTA_M + 1e-9), quad_segs=_QUAD_SEGS)
    shapely.prepare(eroded)
    return Keep(geometry, boundary, eroded, float(margin_m))


def _check_s(spline: PathSpline) -> np.ndarray:
    """Arc lengths of check samples close enough that the spline runs within ``SAGITTA_M`` of the
    chords between them: an arc of curvature κ leaves its chord h by about κh²/8; the curvature
    is taken twice its largest sampled value, for peaks between samples. Shape (N,)."""
    s = spline.sample_s(CHECK_STEP_M)
    kappa = 2.0 * float(np.max(np.abs(spline.curvature(s))))
    step = min(CHECK_STEP_M, math.sqrt(8.0 * SAGITTA_M / max(kappa, 1e-12)))
    return s if step >= CHECK_STEP_M else spline.sample_s(step)


def _chord_runs(p: np.ndarray, full: np.ndarray) -> list[np.ndarray]:
    """The polylines of consecutive chords flagged in ``full`` (Shape (N - 1,)) of points p."""
    edges = np.diff(np.r_[0, full.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [p[a : b + 1] for a, b in zip(starts, ends, strict=True)]


def keeps_margin(
    spline: PathSpline, keep: Keep, required_m: Callable[[np.ndarray], np.ndarray]
) -> bool:
    """Whether the whole of ``spline`` lies in the territory at least ``required_m(points (N, 2))
    -> (N,)`` (at most the margin) from its edge.

    Where both ends of a chord between check samples (:func:`_check_s`) ask for the full margin,
    the chord must lie in the territory eroded by the margin plus ``SAGITTA_M`` (one shapely
    ``covers`` per run of chords, exact). The other chords (near the poses, where less is
    required) are sampled every ``_FINE_STEP_M`` and each sample's exact distance must exceed the
    smaller demand of its chord by half that step (the distance is 1-Lipschitz), measured on the
    territory's shared boundary index (GEOS's distances to the bit, no shapely point per sample:
    those were a garbage-collector pass over the whole heap every route or two).
    """
    s = _check_s(spline)
    p = spline.position(s)
    need = required_m(p)
    full_end = need >= keep.margin_m - 1e-12
    full = full_end[:-1] & full_end[1:]
    runs = _chord_runs(p, full)
    if runs and not keep.eroded.covers(shapely.MultiLineString(runs)):
        return False
    idx = np.flatnonzero(~full)
    if idx.size == 0:
        return True
    n = max(int(math.ceil(float(np.max(s[idx + 1] - s[idx])) / _FINE_STEP_M)), 1) + 1
    frac = np.linspace(0.0, 1.0, n)
    fine_s = (s[idx, None] + (s[idx + 1] - s[idx])[:, None] * frac[None, :]).ravel()
    step = float(np.max(s[idx + 1] - s[idx])) / (n - 1)
    demand = np.repeat(np.minimum(need[idx], need[idx + 1]), n) + 0.5 * step
    q = spline.position(fine_s)
    if not np.all(shapely.intersects_xy(keep.geometry, q[:, 0], q[:, 1])):
        return False
    dist = exact_boundary_distance(geometry_boundary_index(keep.geometry), q)
    return bool(np.all(dist >= demand))


def _required(
    centres: np.ndarray, need: np.ndarray, margin_m: float, tree: cKDTree, p: np.ndarray
) -> np.ndarray:
    """What points ``p`` (Shape (N, 2), in order along a path that follows the route) must keep
    from the edge (m, Shape (N,)): the least ``need`` of each point's three nearest corridor
    centres (``centres`` (K, 2), indexed by ``tree``; ``need`` (K,), at most ``margin_m``).

    Only the centres near the poses need less than the margin. A point whose nearest such centre
    is farther than three consecutive centres near its place along the route (an upper bound on
    its third-nearest distance) has none of them among its three nearest and keeps the margin;
    only the others are looked up in the tree (the lookup of every check sample was a seventh
    of the bending on a 1.4 km route).
    """
    k = min(3, len(need))
    low = need < margin_m
    out = np.full(len(p), float(margin_m))
    if not np.any(low) or len(p) == 0:
        return out
    d_low, _ = cKDTree(centres[low]).query(p)
    if len(need) > 2 and len(p) > 1:
        j = np.rint(np.linspace(1.0, len(need) - 2.0, len(p))).astype(np.int64)
        near = np.stack([centres[j - 1], centres[j], centres[j + 1]], axis=1)
        third = np.hypot(*(near - p[:, None, :]).transpose(2, 0, 1)).max(axis=1)
        # (with room for the two distances' rounding: a low centre may be one of the three)
        ask = np.flatnonzero(d_low <= third * (1.0 + 1e-9) + 1e-12)
    else:
        ask = np.arange(len(p))
    if ask.size:
        _, idx = tree.query(p[ask], k=k)
        out[ask] = need[np.asarray(idx).reshape(ask.size, -1)].min(axis=1)
    return out


def optimise_route(
    route_xy: np.ndarray,
    route_clearance_m: np.ndarray,
    keep: Keep,
    score: Callable[[PathSpline], float],
    clearance_weight: float = 0.0,
    stiffnesses_m2: tuple[float, ...] = STIFFNESSES_M2,
) -> Optimised | None:
    """The fastest band spline along a route by ``score`` (module docstring), or None when no
    band spline keeps the margin.

    Args:
        route_xy, route_clearance_m: the candidate route and its exact clearance, (K, 2), (K,).
        keep: the territory and its margin (:func:`keep_region`); where the route itself is
            closer to the edge than the margin (near the poses) the spline keeps 90 % of the
            route's clearance there instead, as ``fit_spline`` demands.
        score: traversal time of a path (s), e.g. its coarse profile time; inf when infeasible.
        clearance_weight: weight of the pull back to the centre line (1/m², 0 = time only).
    """
    margin_m = keep.margin_m
    cor = corridor(route_xy, route_clearance_m, margin_m + RESERVE_EXTRA_M)
    need = np.minimum(margin_m, 0.9 * cor.clearance)
    required = partial(_required, cor.centres, need, margin_m, cKDTree(cor.centres))

    # Every stiffness's spline is scored, then the margin checked from the fastest down until
    # one keeps it: the checks of the slower splines decided nothing, and a check costs more than
    # a score (a third of the bending of the example plan was checks).
    tried: list[tuple[int, np.ndarray, PathSpline]] = []
    scores: list[float] = []
    band = None
    for beta in stiffnesses_m2:
        band = relax_band(cor, beta, clearance_weight, start=band)
        try:
            spline = band_spline(band, RESERVE_EXTRA_M / 3.0)
        except SplineError:
            scores.append(math.inf)
            continue
        tried.append((len(scores), band, spline))
        scores.append(float(score(spline)))
    # (a stable sort: of equal scores the stiffness tried first wins)
    for i, band, spline in sorted(tried, key=lambda e: scores[e[0]]):
        if keeps_margin(spline, keep, required):
            return Optimised(
                spline, scores[i], float(stiffnesses_m2[i]), band, len(tried), tuple(scores)
            )
        scores[i] = math.inf
    return None
