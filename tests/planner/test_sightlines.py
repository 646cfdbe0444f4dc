"""planner.sightlines: the compiled screen never contradicts GEOS, and with GEOS deciding the
unsure pairs the sight lines (and so the σ field) are GEOS's own."""

from __future__ import annotations

import math

import numpy as np
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.maps import Map, Marker, SensorModel, load_example
from planner.space.ezone import _SightBlockers, fisher_information
from planner.space.sightlines import BLOCKED, CLEAR, UNSURE, screen_kernel

obstacle = st.tuples(
    st.integers(1, 17),
    st.integers(1, 9),
    st.integers(1, 4),
    st.integers(1, 4),
    st.floats(0.0, math.pi / 2),
)


def _map(obstacles, n_markers: int, seed: int) -> Map:
    """A 20 m × 12 m room with axis-parallel and rotated boxes; markers on walls, on obstacle
    faces and corners, and in the open (every kind of contact the screen must handle)."""
    rng = np.random.default_rng(seed)
    boundary = shapely.box(0, 0, 20, 12)
    obs = [
        shapely.affinity.rotate(shapely.box(x, y, x + w, y + h), a, use_radians=True)
        if k % 2
        else shapely.box(x, y, x + w, y + h)
        for k, (x, y, w, h, a) in enumerate(obstacles)
    ]
    obs = [o.intersection(boundary) for o in obs if o.intersection(boundary).area > 0.01]
    rings = [boundary.exterior] + [o.exterior for o in obs]
    spots = []
    for _ in range(n_markers):
        ring = rings[rng.integers(len(rings))]
        kind = rng.integers(3)
        if kind == 0:  # a vertex
            xy = shapely.get_coordinates(ring)[rng.integers(4)]
        elif kind == 1:  # on a face; on the outer wall exactly (integers)
            d = rng.uniform(0, ring.length)
            xy = shapely.get_coordinates(ring.interpolate(d))[0]
            if ring is boundary.exterior:
                xy = np.round(xy)
        else:  # in the open
            xy = rng.uniform((0, 0), (20, 12))
        if any(shapely.Point(*xy).within(o) for o in obs):
            continue  # on one obstacle but inside another that overlaps it
        spots.append(Marker(float(xy[0]), float(xy[1]), f"m{len(spots)}"))
    return Map(
        boundary=boundary,
        obstacles=tuple(obs),
        markers=tuple(spots),
        sensor=SensorModel(max_range_m=30.0),
    )


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(obstacle, max_size=6), st.integers(2, 8), st.integers(0, 2**16))
def test_screen_verdicts_agree_with_geos(obstacles, n_markers, seed):
    m = _map(obstacles, n_markers, seed)
    if not m.markers:
        return
    blockers = _SightBlockers.of(m)
    rng = np.random.default_rng(seed)
    # grid nodes (on the walls too) and random points, some inside obstacles or outside
    gx, gy = np.meshgrid(np.arange(0, 20.5, 0.5), np.arange(0, 12.5, 0.5))
    pts = np.vstack(
        [np.column_stack([gx.ravel(), gy.ravel()]), rng.uniform((-1, -1), (21, 13), (300, 2))]
    )
    mk = m.marker_xy
    ip = np.repeat(np.arange(len(pts)), len(mk))
    im = np.tile(np.arange(len(mk)), len(pts))
    exact = blockers.visible_exact(pts[ip], mk[im])
    verdict = screen_kernel(pts[ip], mk[im], im, *blockers.near)
    inside = blockers.inside(pts)[ip]
    assert not np.any(exact & (verdict == BLOCKED))
    np.testing.assert_array_equal(exact[verdict == CLEAR], inside[verdict == CLEAR])
    np.testing.assert_array_equal(blockers.visible(pts[ip], im, mk, inside), exact)


def test_most_pairs_of_the_example_warehouse_need_no_geos():
    m = load_example()
    blockers = _SightBlockers.of(m)
    gx, gy = np.meshgrid(np.arange(0, 60.5, 0.5), np.arange(0, 40.5, 0.5))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[shapely.intersects_xy(m.free_space, pts[:, 0], pts[:, 1])]  # the σ grid's nodes
    mk = m.marker_xy
    d = np.hypot(mk[None, :, 0] - pts[:, None, 0], mk[None, :, 1] - pts[:, None, 1])
    ip, im = np.nonzero(d <= m.sensor.max_range_m)
    verdict = screen_kernel(pts[ip], mk[im], im, *blockers.near)
    # markers on rack faces and on the outer walls, grid nodes on the walls: decided here (all
    # but ~0.5 %: lines along a face or through a corner)
    assert np.mean(verdict == UNSURE) < 0.02
    exact = blockers.visible_exact(pts[ip], mk[im])
    np.testing.assert_array_equal(
        blockers.visible(pts[ip], im, mk, blockers.inside(pts)[ip]), exact
    )


def test_fisher_information_equals_the_all_pairs_geos_sum():
    m = _map([(3, 3, 4, 2, 0.0), (10, 5, 2, 3, 0.4), (14, 1, 3, 1, 0.0)], 8, 7)
    pts = np.random.default_rng(3).uniform((0, 0), (20, 12), (500, 2))
    info, count = fisher_information(m, pts)
    blockers = _SightBlockers.of(m)
    ref, ref_count = np.zeros((len(pts), 3)), np.zeros(len(pts), dtype=int)
    for mx, my in m.marker_xy:
        d = np.hypot(mx - pts[:, 0], my - pts[:, 1])
        vis = blockers.visible_exact(pts, np.broadcast_to([mx, my], pts.shape)) & (d > 1e-9)
        vis &= d <= m.sensor.max_range_m
        ux, uy = (mx - pts[:, 0]) / d, (my - pts[:, 1]) / d
        wr, wb = 1 / m.sensor.range_sigma_m**2, 1 / m.sensor.bearing_sigma_rad**2 / d**2
        ref[vis, 0] += (wr * ux * ux + wb * uy * uy)[vis]
        ref[vis, 1] += ((wr - wb) * ux * uy)[vis]
        ref[vis, 2] += (wr * uy * uy + wb * ux * ux)[vis]
        ref_count += vis
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_allclose(info, ref, rtol=1e-12, atol=0.0)


def test_fisher_information_of_shuffled_points_is_the_per_marker_screens_sum():
    """Points in any order (grouped and re-scattered inside) give the sums of the per-marker
    screen (each marker's whole range box of edges) over their pairs, in marker order."""
    m = load_example()
    gx, gy = np.meshgrid(np.arange(0, 60.5, 0.5), np.arange(0, 40.5, 0.5))
    pts = np.vstack(
        [
            np.column_stack([gx.ravel(), gy.ravel()]),
            np.random.default_rng(5).uniform((-1, -1), (61, 41), (2000, 2)),
        ]
    )
    pts = pts[np.random.default_rng(6).permutation(len(pts))]
    info, count = fisher_information(m, pts)
    blockers = _SightBlockers.of(m)
    mk = m.marker_xy
    d = np.hypot(mk[None, :, 0] - pts[:, None, 0], mk[None, :, 1] - pts[:, None, 1])
    ip, im = np.nonzero((d <= m.sensor.max_range_m) & (d > 1e-9))  # by point, then marker
    vis = blockers.visible(pts[ip], im, mk, blockers.inside(pts)[ip])
    ip, im = ip[vis], im[vis]
    dx, dy = mk[im, 0] - pts[ip, 0], mk[im, 1] - pts[ip, 1]
    dist = np.hypot(dx, dy)
    ux, uy = dx / dist, dy / dist
    wr, wb = 1 / m.sensor.range_sigma_m**2, 1 / m.sensor.bearing_sigma_rad**2 / dist**2
    ref = np.column_stack(
        [
            np.bincount(ip, wr * ux * ux + wb * uy * uy, minlength=len(pts)),
            np.bincount(ip, (wr - wb) * ux * uy, minlength=len(pts)),
            np.bincount(ip, wr * uy * uy + wb * ux * ux, minlength=len(pts)),
        ]
    )
    np.testing.assert_array_equal(count, np.bincount(ip, minlength=len(pts)))
    np.testing.assert_array_equal(info, ref)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(obstacle, max_size=6), st.integers(2, 8), st.integers(0, 2**16))
def test_free_space_points_need_no_obstacle_test(obstacles, n_markers, seed):
    """Grid nodes in the free space (many on obstacle faces and walls) are inside for the
    full test too, so ``in_free_space`` only skips work."""
    m = _map(obstacles, n_markers, seed)
    gx, gy = np.meshgrid(np.arange(0, 20.25, 0.25), np.arange(0, 12.25, 0.25))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[shapely.intersects_xy(m.free_space, pts[:, 0], pts[:, 1])]
    blockers = _SightBlockers.of(m)
    np.testing.assert_array_equal(blockers.inside(pts, in_free_space=True), blockers.inside(pts))
