"""planner.space.clearance: exact boundary distance against GEOS and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.graph.skeleton import boundary_distance, boundary_tree
from planner.space.clearance import (
    CLEARANCE_STEP_M,
    boundary_index,
    boundary_segments,
    exact_boundary_distance,
    geometry_boundary_index,
    path_clearance,
)
from planner.space.segment_grid import SegmentGrid


def _index(geom: shapely.Geometry, spacing_m: float):
    rings = shapely.segmentize(shapely.get_rings(shapely.get_parts(geom)), spacing_m)
    return boundary_index(boundary_tree(geom), shapely.get_coordinates(rings))


def test_rectangle_distance_is_the_nearest_side():
    # closed form inside an L × W rectangle: min(x, y, L − x, W − y)
    length, width = 7.0, 3.0
    geom = shapely.box(0.0, 0.0, length, width)
    rng = np.random.default_rng(3)
    pts = rng.uniform((0.0, 0.0), (length, width), size=(500, 2))
    expect = np.min([pts[:, 0], pts[:, 1], length - pts[:, 0], width - pts[:, 1]], axis=0)
    got = exact_boundary_distance(_index(geom, 0.2), pts)
    np.testing.assert_allclose(got, expect, rtol=0.0, atol=1e-12)


def test_points_outside_and_on_the_boundary():
    geom = shapely.box(0.0, 0.0, 4.0, 4.0)
    pts = np.array([[2.0, 0.0], [4.0, 4.0], [7.0, 8.0], [-3.0, 2.0]])
    got = exact_boundary_distance(_index(geom, 0.5), pts)
    np.testing.assert_allclose(got, [0.0, 0.0, 5.0, 3.0], rtol=0.0, atol=1e-12)


def test_samples_off_the_boundary_fall_back_to_geos():
    # a "sample" that is not on the boundary cannot bound the distance; the point it leaves
    # without a candidate segment is answered by GEOS itself
    geom = shapely.box(0.0, 0.0, 1.0, 1.0)
    index = boundary_index(boundary_tree(geom), np.array([[50.0, 1e-3]]))
    got = exact_boundary_distance(index, np.array([[50.0, 0.0]]))
    np.testing.assert_allclose(got, [49.0], rtol=0.0, atol=1e-12)


def test_bad_input_is_refused():
    geom = shapely.box(0.0, 0.0, 1.0, 1.0)
    index = _index(geom, 0.5)
    with pytest.raises(ValueError, match="finite"):
        exact_boundary_distance(index, np.array([[np.nan, 0.5]]))
    with pytest.raises(ValueError, match="at least one"):
        boundary_index(boundary_tree(geom), np.zeros((0, 2)))
    assert exact_boundary_distance(index, np.zeros((0, 2))).shape == (0,)


@st.composite
def _polygon_with_holes(draw):
    n = draw(st.integers(3, 9))
    angles = np.sort(draw(st.lists(st.floats(0.0, 6.28), min_size=n, max_size=n, unique=True)))
    radii = np.array(draw(st.lists(st.floats(2.0, 10.0), min_size=n, max_size=n)))
    outer = shapely.Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    geom = shapely.make_valid(outer).buffer(0)
    holes = draw(
        st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.1, 1.0)), max_size=3)
    )
    for x, y, r in holes:
        geom = geom.difference(shapely.Point(x, y).buffer(r, quad_segs=3))
    return geom


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    geom=_polygon_with_holes(),
    spacing=st.floats(0.05, 3.0),
    seed=st.integers(0, 2**16),
)
def test_equals_geos_nearest_bit_for_bit(geom, spacing, seed):
    if geom.is_empty or geom.area < 1e-3:
        return
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = geom.bounds
    pts = rng.uniform((minx - 2, miny - 2), (maxx + 2, maxy + 2), size=(200, 2))
    got = exact_boundary_distance(_index(geom, spacing), pts)
    # same answer as GEOS's indexed query (what the skeleton used before), exactly ...
    np.testing.assert_array_equal(got, boundary_distance(geom, pts))
    # ... and as the unindexed distance to the boundary
    ref = shapely.distance(shapely.boundary(geom), shapely.points(pts))
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-9)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(geom=_polygon_with_holes(), seed=st.integers(0, 2**16))
def test_shared_geometry_index_is_exact_and_built_once(geom, seed):
    if geom.is_empty or geom.area < 1e-3:
        return
    index = geometry_boundary_index(geom)
    assert geometry_boundary_index(geom) is index
    # an equal but distinct geometry gets its own index (keyed by identity, not equality)
    assert geometry_boundary_index(shapely.from_wkb(shapely.to_wkb(geom))) is not index
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = geom.bounds
    pts = rng.uniform((minx - 2, miny - 2), (maxx + 2, maxy + 2), size=(200, 2))
    np.testing.assert_array_equal(exact_boundary_distance(index, pts), boundary_distance(geom, pts))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(geom=_polygon_with_holes(), seed=st.integers(0, 2**16))
def test_segment_grid_equals_geos_nearest_bit_for_bit(geom, seed):
    if geom.is_empty or geom.area < 1e-3:
        return
    ends = shapely.get_coordinates(boundary_segments(geom)).reshape(-1, 2, 2)
    grid = SegmentGrid.of(ends[:, 0], ends[:, 1])
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = geom.bounds
    inner = rng.uniform((minx, miny), (maxx, maxy), size=(300, 2))
    # boundary vertices and points on the segments themselves: distance exactly 0
    on = np.vstack([ends[:, 0], 0.5 * (ends[:, 0] + ends[:, 1])])
    pts = np.vstack([inner, on[(on[:, 0] < maxx) & (on[:, 1] < maxy)]])
    np.testing.assert_array_equal(grid.distance(pts), boundary_distance(geom, pts))
    # outside the grid's box: left to the caller
    far = 2.0 * (maxx - minx + maxy - miny)
    assert np.all(np.isnan(grid.distance(np.array([[minx - 1.0, miny], [maxx + far, maxy]]))))


def test_segment_grid_registers_each_segment_in_every_cell_of_its_box_row_by_row():
    # the definition, spelled out: for each segment, rows j0..j1, in each row cells i0..i1
    from planner.space.segment_grid import _registrations

    rng = np.random.default_rng(11)
    nx = 13
    i0 = rng.integers(0, nx, 40)
    i1 = np.minimum(i0 + rng.integers(0, 4, 40), nx - 1)
    j0 = rng.integers(0, 9, 40)
    j1 = j0 + rng.integers(0, 4, 40)
    pairs = [
        (j * nx + i, s)
        for s in range(40)
        for j in range(j0[s], j1[s] + 1)
        for i in range(i0[s], i1[s] + 1)
    ]
    cells, segs = _registrations(i0, i1, j0, j1, nx)
    assert cells.dtype == segs.dtype == np.int64
    assert list(zip(cells.tolist(), segs.tolist(), strict=True)) == pairs


class _Polyline:
    """A path by arc length along straight pieces (the ``PathSpline`` interface path_clearance
    uses: ``length_m`` and ``position(s)``)."""

    def __init__(self, xy: np.ndarray) -> None:
        self._line = shapely.LineString(xy)
        self.length_m = self._line.length

    def position(self, s: np.ndarray) -> np.ndarray:
        return shapely.get_coordinates(shapely.line_interpolate_point(self._line, s))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(geom=_polygon_with_holes(), seed=st.integers(0, 2**16))
def test_path_clearance_is_geos_distance_to_the_boundary_at_its_samples(geom, seed):
    if geom.is_empty or geom.area < 1e-3:
        return
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = geom.bounds
    path = _Polyline(rng.uniform((minx, miny), (maxx, maxy), size=(4, 2)))
    clearance, minimum = path_clearance(path, geom)
    s = np.linspace(0.0, path.length_m, 37)
    # at its own samples (CLEARANCE_STEP_M apart) the interpolant is the distance itself
    steps = max(int(np.ceil(path.length_m / CLEARANCE_STEP_M)), 2)
    own = np.linspace(0.0, path.length_m, steps + 1)
    ref = shapely.distance(shapely.boundary(geom), shapely.points(path.position(own)))
    np.testing.assert_allclose(clearance(own), ref, rtol=0.0, atol=1e-9)
    assert minimum == pytest.approx(ref.min(), abs=1e-9)
    # between them it interpolates: within the samples' range
    assert np.all(clearance(s) >= ref.min() - 1e-9) and np.all(clearance(s) <= ref.max() + 1e-9)
