"""planner.space.ezone: σ(p) against closed forms, E-zone invariants, the example territory."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dynamics import Vehicle
from planner.maps import LocalisationSettings, Map, Marker, SensorModel, load_example
from planner.space.ezone import localisation_error, territory

R = Vehicle().circumradius_m
K = 2.0


@cache
def example_territory():
    return territory(load_example())


def open_hall(markers=(), sensor: SensorModel | None = None, obstacles=()) -> Map:
    return Map(
        boundary=shapely.box(0, 0, 20, 10),
        obstacles=tuple(obstacles),
        markers=tuple(markers),
        sensor=sensor or SensorModel(),
    )


def sample_inside(geometry, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = geometry.bounds
    pts = rng.uniform((xmin, ymin), (xmax, ymax), size=(n, 2))
    return pts[shapely.contains_xy(geometry, pts[:, 0], pts[:, 1])]


def clearance_to_walls(m: Map, pts: np.ndarray) -> np.ndarray:
    blocked = shapely.union_all([*m.obstacles, m.boundary.exterior])
    return shapely.distance(shapely.points(pts), blocked)


# --- σ(p) closed forms -----------------------------------------------------------------------


def test_one_marker_range_and_bearing_closed_form() -> None:
    sensor = SensorModel(range_sigma_m=0.05, bearing_sigma_rad=0.01, max_range_m=30, min_markers=1)
    m = open_hall([Marker(18.0, 5.0, "A")], sensor)
    pts = np.array([[2.0, 5.0], [17.0, 5.0], [10.0, 1.0]])
    d = np.hypot(18.0 - pts[:, 0], 5.0 - pts[:, 1])
    # Covariance eigenvalues σr² (along the sight line) and (σb·d)² (across it).
    expected = K * np.maximum(0.05, 0.01 * d)
    got = localisation_error(m, pts, LocalisationSettings(confidence_k=K))
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_two_orthogonal_markers_closed_form() -> None:
    sr, sb = 0.04, 0.02
    sensor = SensorModel(range_sigma_m=sr, bearing_sigma_rad=sb, max_range_m=30, min_markers=2)
    p = np.array([[4.0, 3.0]])
    d1, d2 = 10.0, 5.0  # marker 1 along +x, marker 2 along +y
    m = open_hall([Marker(4.0 + d1, 3.0, "x"), Marker(4.0, 3.0 + d2, "y")], sensor)
    var_x = 1.0 / (1.0 / sr**2 + 1.0 / (sb * d2) ** 2)
    var_y = 1.0 / (1.0 / (sb * d1) ** 2 + 1.0 / sr**2)
    got = localisation_error(m, p, LocalisationSettings(confidence_k=1.0))
    assert got[0] == pytest.approx(math.sqrt(max(var_x, var_y)), rel=1e-12)


def test_range_only_collinear_markers_are_singular() -> None:
    sensor = SensorModel(range_sigma_m=0.05, bearing_sigma_rad=None, max_range_m=30, min_markers=2)
    m = open_hall([Marker(15.0, 5.0, "a"), Marker(19.0, 5.0, "b")], sensor)
    assert np.isinf(localisation_error(m, np.array([[2.0, 5.0]]))).all()
    # Two range-only markers at right angles: σ = k·σr exactly.
    m2 = open_hall([Marker(15.0, 5.0, "a"), Marker(2.0, 9.0, "b")], sensor)
    got = localisation_error(m2, np.array([[2.0, 5.0]]), LocalisationSettings(confidence_k=1.0))
    assert got[0] == pytest.approx(0.05, rel=1e-12)


def test_too_few_markers_out_of_range_or_occluded_is_infinite() -> None:
    sensor = SensorModel(max_range_m=5.0, min_markers=1)
    wall = shapely.box(9.0, 2.0, 10.0, 8.0)
    m = open_hall([Marker(12.0, 5.0, "behind"), Marker(19.0, 9.5, "far")], sensor, [wall])
    pts = np.array([[7.5, 5.0], [14.5, 9.5], [11.0, 5.0]])
    sigma = localisation_error(m, pts)
    assert np.isinf(sigma[0])  # the wall hides the marker
    assert np.isfinite(sigma[1])  # 4.5 m from "far"
    assert np.isfinite(sigma[2])  # in front of the wall
    assert np.isinf(
        localisation_error(replace(m, sensor=replace(sensor, min_markers=2)), pts)
    ).all()


def test_no_markers_means_constant_error() -> None:
    s = LocalisationSettings(constant_error_m=0.07)
    sigma = localisation_error(open_hall(), np.array([[1.0, 1.0], [10.0, 5.0]]), s)
    np.testing.assert_array_equal(sigma, [0.07, 0.07])


def test_sight_line_grazing_a_face_is_not_blocked() -> None:
    rack = shapely.box(5.0, 4.0, 15.0, 5.0)
    sensor = SensorModel(max_range_m=30, min_markers=1)
    m = open_hall([Marker(14.0, 5.0, "on-face")], sensor, [rack])
    assert np.isfinite(localisation_error(m, np.array([[2.0, 5.0], [6.0, 7.0]]))).all()
    assert np.isinf(localisation_error(m, np.array([[10.0, 2.0]]))).all()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.5, 19.5), st.floats(0.5, 9.5)), min_size=1, max_size=6),
    st.tuples(st.floats(0.5, 19.5), st.floats(0.5, 9.5)),
)
def test_adding_a_marker_never_raises_sigma(markers, extra) -> None:
    sensor = SensorModel(max_range_m=12.0, min_markers=2)
    wall = shapely.box(9.0, 3.0, 11.0, 7.0)
    mk = [
        Marker(x, y, f"m{i}")
        for i, (x, y) in enumerate(markers)
        if not wall.contains(shapely.Point(x, y))
    ]
    # A map without markers uses the constant-error model; monotonicity is among marker maps.
    assume(mk and not wall.contains(shapely.Point(*extra)))
    base = open_hall(mk, sensor, [wall])
    more = open_hall([*mk, Marker(*extra, "extra")], sensor, [wall])
    pts = sample_inside(base.free_space, 200, seed=len(mk))
    s0, s1 = localisation_error(base, pts), localisation_error(more, pts)
    assert (s1 <= s0 * (1 + 1e-9)).all()


# --- E-zone and territory invariants ---------------------------------------------------------


def test_constant_error_territory_is_the_exact_erosion() -> None:
    s = LocalisationSettings(constant_error_m=0.1)
    t = territory(open_hall(), settings=s)
    r = R + 0.1
    exact = (20 - 2 * r) * (10 - 2 * r)
    assert t.area_m2 <= exact
    assert t.area_m2 == pytest.approx(exact, rel=0.01)
    assert t.n_components == 1


def test_constant_error_above_precision_leaves_no_territory() -> None:
    s = LocalisationSettings(constant_error_m=0.3, required_precision_m=0.25)
    t = territory(open_hall(), settings=s)
    assert t.geometry.is_empty and t.n_components == 0 and t.area_m2 == 0.0
    assert t.locate(10.0, 5.0) == "in_ezone_localisation"


def test_territory_never_closer_than_r_plus_sigma_without_markers() -> None:
    m = open_hall(obstacles=[shapely.box(6, 3, 8, 7), shapely.Polygon([(12, 2), (16, 4), (13, 6)])])
    s = LocalisationSettings(constant_error_m=0.15)
    t = territory(m, settings=s)
    pts = sample_inside(t.geometry, 4000)
    assert len(pts) > 500
    assert clearance_to_walls(m, pts).min() >= R + 0.15
    # ... and not needlessly conservative: points 2 cm beyond R + σ are in it.
    cand = sample_inside(m.free_space, 4000, seed=1)
    roomy = cand[clearance_to_walls(m, cand) >= R + 0.15 + 0.02]
    assert t.contains(roomy).all()


def test_example_territory_keeps_r_plus_sigma_clear() -> None:
    m, t = load_example(), example_territory()
    pts = sample_inside(t.geometry, 6000, seed=3)
    assert len(pts) > 1000
    clearance = clearance_to_walls(m, pts)
    sigma = localisation_error(m, pts, t.settings)
    assert (sigma <= t.settings.required_precision_m).all()
    assert (clearance >= R + sigma).all()


def test_adding_a_marker_never_shrinks_the_territory() -> None:
    m = load_example()
    s = replace(m.localisation, grid_resolution_m=1.0)
    before = territory(m, settings=s).geometry
    extra = Marker(46.0, 29.9, "new")  # in the sparse aisle
    after = territory(replace(m, markers=(*m.markers, extra)), settings=s).geometry
    assert shapely.difference(before, after).area < 1e-6
    assert after.area > before.area


def test_sparse_marker_aisle_is_closed_but_its_twin_is_open() -> None:
    t = example_territory()
    m = load_example()
    # Same aisle (between rack rows 6 and 7), left block has markers, right block has none.
    assert t.locate(16.5, 29.9) == "ok"
    assert t.locate(46.0, 29.9) == "in_ezone_localisation"
    assert localisation_error(m, np.array([[46.0, 29.9]]), t.settings)[0] > 0.25


def test_aisle_widths_against_the_vehicle() -> None:
    t = example_territory()
    assert t.locate(16.5, 20.9) == "in_ezone_clearance"  # 2.2 m aisle < 2R
    for y in (7.7, 13.0, 17.2, 25.2):  # 5.0, 3.2, 2.8, 4.0 m aisles are open
        assert t.locate(16.5, y) == "ok", y


def test_example_query_poses_and_two_corridors() -> None:
    m, t = load_example(), example_territory()
    q = m.metadata["example_query"]
    start, goal = (q["start"]["x"], q["start"]["y"]), (q["goal"]["x"], q["goal"]["y"])
    assert t.locate(*start) == "ok" and t.locate(*goal) == "ok"
    parts = shapely.get_parts(t.geometry)
    home = [p for p in parts if p.covers(shapely.Point(start))]
    assert len(home) == 1 and home[0].covers(shapely.Point(goal))
    # A hole in the component means at least two ways round it between the poses.
    assert len(home[0].interiors) >= 2


def test_locate_reasons_and_nearest_valid() -> None:
    t = example_territory()
    assert t.locate(-5.0, 5.0) == "outside_map"
    assert t.locate(16.0, 4.6) == "in_obstacle"  # inside rack row 1
    assert t.locate(0.3, 20.0) == "in_ezone_clearance"
    x, y = t.nearest_valid(16.0, 4.6)
    assert t.locate(x, y) == "ok"
    assert math.dist((x, y), (16.0, 4.6)) < 3.0
    assert t.nearest_valid(3.0, 2.5) == (3.0, 2.5)
    with pytest.raises(ValueError):
        t.locate(float("nan"), 0.0)


def test_summary_figures() -> None:
    t = example_territory()
    assert t.n_components >= 1
    assert 0 < t.area_m2 < 60 * 40
    assert t.swept_radius_m == pytest.approx(2 / math.sqrt(3))
    assert t.ezone.area == pytest.approx(60 * 40 - t.area_m2, rel=1e-9)
    # The narrowest open aisle (2.8 m) leaves 2.8 − 2(R + σ) with σ ≤ 0.25 m rounded up.
    assert 2.8 - 2 * (R + 0.25) - 0.02 < t.narrowest_passage_m < 2.8 - 2 * R


def test_narrowest_passage_ignores_dead_ends_and_slivers() -> None:
    # A room with a 0.3 m-wide (for S) dead-end spur and a separate small blob: no passage, so the
    # figure is the room's inscribed diameter, not the spur's or the blob's width.
    room = shapely.box(0, 0, 10, 6)
    spur = shapely.box(10, 2.85, 13, 3.15)
    blob = shapely.box(20, 0, 20.2, 0.2)
    geometry = shapely.MultiPolygon([shapely.union(room, spur), blob])
    from planner.space.ezone import _narrowest_passage

    assert _narrowest_passage(geometry) == pytest.approx(6.0, abs=0.02)


def test_narrowest_passage_of_a_dumbbell() -> None:
    # Two rooms joined by a corridor of known free width w; territory neck = w − 2(R + σ).
    w = 3.0
    boundary = shapely.union_all(
        [
            shapely.box(0, 0, 8, 8),
            shapely.box(8, 4 - w / 2, 14, 4 + w / 2),
            shapely.box(14, 0, 22, 8),
        ]
    )
    m = Map(boundary=boundary)
    t = territory(m, settings=LocalisationSettings(constant_error_m=0.1))
    neck = w - 2 * (R + 0.1)
    assert t.n_components == 1
    assert t.narrowest_passage_m == pytest.approx(neck, abs=0.03)


def test_nav2_warehouse_territory_keeps_clear_with_simplified_outline(shared_dir) -> None:
    from planner.maps import load_map

    m = load_map(shared_dir / "maps/ros/nav2_warehouse/warehouse.yaml")
    s = LocalisationSettings(constant_error_m=0.1)
    t = territory(m, settings=s)  # default: outline simplified by one cell, eroded 1 cell more
    pts = sample_inside(t.geometry, 20000, seed=5)
    assert len(pts) > 1000
    assert clearance_to_walls(m, pts).min() >= R + 0.1
    # Conservative by at most about one cell (0.03 m) of extra clearance.
    cand = sample_inside(m.free_space, 20000, seed=6)
    roomy = cand[clearance_to_walls(m, cand) >= R + 0.1 + 2 * 0.03 + 0.01]
    assert len(roomy) > 100 and t.contains(roomy).all()


def test_movingai_warehouse_at_3m_is_one_territory_holding_every_scenario(shared_dir) -> None:
    from planner.maps import WAREHOUSE_CELL_SIZE_M, load_map, load_scenarios

    maps = shared_dir / "maps/movingai"
    m = load_map(maps / "warehouse-10-20-10-2-1.map", cell_size_m=WAREHOUSE_CELL_SIZE_M)
    t = territory(m)
    queries = load_scenarios(maps / "warehouse-10-20-10-2-1-random-1.scen")
    pts = np.array([q.start_xy_m for q in queries] + [q.goal_xy_m for q in queries])
    assert t.n_components == 1
    assert t.contains(pts).all()
    # Every aisle is one 3 m cell: the narrowest passage is what erosion leaves of it.
    expected = 3.0 - 2 * (R + 0.1) / math.cos(math.pi / 32)
    assert t.narrowest_passage_m == pytest.approx(expected, abs=0.012)
    # Coarse cells (3 m) are eroded exactly: no one-cell simplification margin.
    exact = territory(m, simplify_tolerance_m=0.0)
    assert t.area_m2 == pytest.approx(exact.area_m2, rel=1e-12)


boxes = st.lists(
    st.tuples(st.floats(1.0, 17.0), st.floats(1.0, 7.0), st.floats(0.2, 3.0), st.floats(0.2, 3.0)),
    min_size=1,
    max_size=5,
)


@settings(max_examples=25, deadline=None)
@given(
    boxes,
    st.lists(st.tuples(st.floats(0.1, 19.9), st.floats(0.1, 9.9)), max_size=8),
    st.floats(0.0, 0.2),
)
def test_random_maps_territory_never_closer_than_r(obstacle_boxes, marker_xy, constant) -> None:
    obstacles = [shapely.box(x, y, x + w, y + h) for x, y, w, h in obstacle_boxes]
    obstacles = [o for o in obstacles if shapely.box(0, 0, 20, 10).covers(o)]
    markers = [
        Marker(x, y, f"m{i}")
        for i, (x, y) in enumerate(marker_xy)
        if not any(o.contains(shapely.Point(x, y)) for o in obstacles)
    ]
    m = open_hall(markers, SensorModel(max_range_m=10.0, min_markers=1), obstacles)
    s = LocalisationSettings(constant_error_m=constant, grid_resolution_m=1.0)
    t = territory(m, settings=s)
    pts = sample_inside(t.geometry, 1500, seed=7) if not t.geometry.is_empty else np.zeros((0, 2))
    if len(pts):
        floor = R + (constant if not markers else 0.0)
        assert clearance_to_walls(m, pts).min() >= floor
    assert t.area_m2 <= m.free_space.area


def test_sigma_grid_over_the_size_limit_is_a_map_error() -> None:
    from planner.maps import MapSizeError

    m = open_hall([Marker(5.0, 5.0, "a"), Marker(15.0, 5.0, "b")])
    with pytest.raises(MapSizeError, match="grid_resolution_m"):
        territory(m, settings=LocalisationSettings(grid_resolution_m=1e-4))


def test_narrowest_passage_of_a_strip_between_two_holes() -> None:
    from planner.space.ezone import _narrowest_passage

    # An aisle 0.4 m wide between two racks (holes), inside a 2 m wide ring.
    hall = shapely.Polygon(
        [(0, 0), (20, 0), (20, 12), (0, 12)],
        [[(2, 2), (9, 2), (9, 10), (2, 10)], [(9.4, 2), (18, 2), (18, 10), (9.4, 10)]],
    )
    assert _narrowest_passage(hall) == pytest.approx(0.4, abs=0.012)


def test_territory_parts_are_polygonal() -> None:
    t = example_territory()
    for geom in (t.geometry, t.ezone, t.ezone_localisation):
        assert isinstance(geom, shapely.Polygon | shapely.MultiPolygon)
        assert geom.is_valid


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.1, 0.6))
def test_fine_grid_territory_is_inside_the_exact_one_and_deterministic(seed, fill) -> None:
    from planner.maps.grid import OccupancyGrid, map_from_grid

    # a 6 m × 4 m room at 2 cm cells with random blocked blocks (a staircase outline to simplify)
    rng = np.random.default_rng(seed)
    free = np.ones((200, 300), dtype=bool)
    free[[0, -1], :] = free[:, [0, -1]] = False
    for _ in range(int(fill * 12)):
        r, c = rng.integers(5, 180), rng.integers(5, 280)
        free[r : r + rng.integers(3, 20), c : c + rng.integers(3, 20)] = False
    m = map_from_grid(OccupancyGrid(free, 0.02))
    s = LocalisationSettings(constant_error_m=0.05)
    t = territory(m, settings=s)  # outline simplified by one cell, eroded by it more
    exact = territory(m, settings=s, simplify_tolerance_m=0.0)
    # the simplified territory never holds a point the exact erosion does not (up to GEOS
    # rounding), and loses at most the tolerance's band
    assert shapely.difference(t.geometry, exact.geometry).area < 1e-9
    assert t.area_m2 >= exact.area_m2 - 0.02 * 2.5 * exact.geometry.boundary.length
    pts = sample_inside(t.geometry, 3000, seed=seed % 1000) if t.area_m2 > 0 else np.zeros((0, 2))
    if len(pts):
        assert clearance_to_walls(m, pts).min() >= R + 0.05
    again = territory(m, settings=s)
    assert shapely.equals_exact(t.geometry, again.geometry, tolerance=0.0)


def test_tiled_assembly_gives_the_map_wide_territory(monkeypatch) -> None:
    import planner.space.ezone as ezone

    m = load_example()
    s = replace(m.localisation, grid_resolution_m=1.0)
    monkeypatch.setattr(ezone, "TILE_CELLS", 10**6)  # one tile: the map-wide pieces
    whole = territory(m, settings=s).geometry
    monkeypatch.setattr(ezone, "TILE_CELLS", 7)  # 9 × 6 tiles with seams through the aisles
    tiled = territory(m, settings=s).geometry
    assert tiled.is_valid
    assert shapely.symmetric_difference(whole, tiled).area < 1e-6
    assert tiled.area == pytest.approx(whole.area, rel=1e-9)


def test_grouped_sigma_grid_equals_one_group(monkeypatch) -> None:
    """σ evaluated in compact groups of points (markers and edges found per group) is the
    σ of one map-wide group, bit for bit, and so is the territory."""
    import planner.space.ezone as ezone

    m = load_example()
    s = replace(m.localisation, grid_resolution_m=1.0)
    monkeypatch.setattr(ezone, "_GROUP_RANGES", 1e9)  # one group: every marker a candidate
    monkeypatch.setattr(ezone, "_POINT_BATCH", 10**9)
    whole = ezone._sigma_grid(m, s).sigma_m
    whole_t = territory(m, settings=s).geometry
    monkeypatch.setattr(ezone, "_GROUP_RANGES", 0.3)  # 3.6 m squares, groups of ≤ 7 points
    monkeypatch.setattr(ezone, "_GROUP_POINTS", 1)
    monkeypatch.setattr(ezone, "_POINT_BATCH", 7)
    grouped = ezone._sigma_grid(m, s).sigma_m
    nodes = np.argwhere(~np.isnan(grouped)).astype(float)
    assert len(ezone._groups(nodes, m.sensor.max_range_m)) > len(nodes) / 8  # many groups
    np.testing.assert_array_equal(grouped, whole)
    assert np.isfinite(grouped).any()
    assert shapely.equals_exact(territory(m, settings=s).geometry, whole_t, tolerance=0.0)


def test_union_of_touching_pieces_is_the_overlay_union(monkeypatch) -> None:
    """The one-pass union of the level pieces and of the tiles (a zero buffer) is the polygon
    ``union_all``'s cascade of overlays gives, vertex for vertex, with seams through aisles."""
    import planner.space.ezone as ezone

    m = load_example()
    s = replace(m.localisation, grid_resolution_m=1.0)
    monkeypatch.setattr(ezone, "TILE_CELLS", 7)  # 9 × 6 tiles with seams through the aisles
    one_pass = territory(m, settings=s).geometry
    monkeypatch.setattr(ezone, "_union_of_touching", shapely.union_all)
    cascade = territory(m, settings=s).geometry
    assert one_pass.is_valid and one_pass.area > 100.0
    assert shapely.equals_exact(shapely.normalize(one_pass), shapely.normalize(cascade), 0.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_union_of_touching_cells_and_curves(seed) -> None:
    """Random cell regions of four levels, each cut by its own disc (an erosion's curved edge):
    interior-disjoint pieces meeting along cell edges and curves; their one-pass union covers
    exactly what ``union_all`` covers."""
    from planner.maps.grid import mask_to_polygons
    from planner.space.ezone import _union_of_touching

    rng = np.random.default_rng(seed)
    level = rng.integers(0, 4, size=(12, 12))
    pieces = []
    for j in range(4):
        region = mask_to_polygons(np.flipud(level == j), 0.5)
        disc = shapely.Point(rng.uniform(1, 5, 2)).buffer(rng.uniform(1.5, 4.0), quad_segs=8)
        pieces.append(shapely.intersection(region, disc))
    got = _union_of_touching(pieces)
    want = shapely.union_all(pieces)
    assert got.is_valid
    assert shapely.symmetric_difference(got, want).area < 1e-12
    assert got.area == pytest.approx(want.area, rel=1e-12, abs=1e-12)
    assert shapely.get_num_geometries(got) == shapely.get_num_geometries(want)


def _jittered_pieces(seed: int, offset_m: float) -> list[shapely.Geometry]:
    # three label regions of an n × n grid of 0.37 m cells at ``offset_m``, their vertices moved
    # by ~1e-16 relative (as computed intersection points are): near-shared seams
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 9))
    jitter = 10.0 ** rng.uniform(-16, -12) * max(offset_m, 1.0)
    xs = np.arange(n + 1) * 0.37 + offset_m
    pts = np.stack(np.meshgrid(xs, xs), -1) + rng.normal(0, jitter, (n + 1, n + 1, 2))
    labels = rng.integers(0, 3, (n, n))
    pieces = []
    for lab in range(3):
        cells = [
            shapely.Polygon(
                [
                    p + rng.normal(0, jitter, 2) * (rng.random() < 0.5)
                    for p in (pts[i, j], pts[i, j + 1], pts[i + 1, j + 1], pts[i + 1, j])
                ]
            )
            for i in range(n)
            for j in range(n)
            if labels[i, j] == lab
        ]
        if cells:
            pieces.append(shapely.make_valid(shapely.union_all(cells)))
    return pieces


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 1e3, 3e6]))
def test_union_of_touching_is_conservative_at_large_coordinates(seed, offset_m) -> None:
    """Review finding: the zero buffer's reduced-precision retry at 3e6 m filled sliver gaps
    (0.58 m × 5e-4 m) and joined parts. The union stays inside the pieces' (robust) union and
    has its part count."""
    from planner.space.ezone import _union_of_touching

    pieces = _jittered_pieces(seed, offset_m)
    got = _union_of_touching(pieces)
    want = shapely.union_all(pieces)
    assert got.is_valid
    assert shapely.difference(got, want).area <= 1e-12 * want.area
    assert shapely.get_num_geometries(got) == shapely.get_num_geometries(want)


def test_union_of_touching_flattens_nested_collections_and_refuses_a_bowtie() -> None:
    """Review finding: a nested collection lost its polygons; an invalid bowtie was kept as one
    lobe where union_all raises."""
    from planner.space.ezone import _union_of_touching

    a, b, c = shapely.box(0, 0, 1, 1), shapely.box(1, 0, 2, 1), shapely.box(2, 0, 3, 1)
    nested = shapely.GeometryCollection(
        [shapely.GeometryCollection([shapely.MultiPolygon([a])]), b]
    )
    got = _union_of_touching([nested, c])
    assert shapely.equals(got, shapely.box(0, 0, 3, 1))
    bowtie = shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)])
    with pytest.raises(shapely.errors.GEOSException):
        shapely.union_all([bowtie, b])
    with pytest.raises(shapely.errors.GEOSException):
        _union_of_touching([bowtie, b])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_nodes_in_by_blocks_equals_one_map_wide_test(seed) -> None:
    """The σ grid's free-node test by blocks (rings that reach each block) gives the verdicts
    of one map-wide ``intersects_xy``: nodes on axis-parallel and slanted edges, in holes,
    on islands inside holes, and a free space of several parts."""
    import shapely.affinity

    import planner.space.ezone as ezone

    rng = np.random.default_rng(seed)
    holes = []
    for _ in range(12):
        x0, y0 = rng.integers(0, 36, 2) * 0.5  # corners on the nodes: nodes on the edges
        holes.append(shapely.box(x0, y0, x0 + rng.integers(1, 6) * 0.5, y0 + 1.0))
        c = rng.uniform(2, 18, 2)
        holes.append(shapely.affinity.rotate(shapely.box(*(c - 1), *(c + 1)), rng.uniform(0, 90)))
    free = shapely.difference(shapely.box(0, 0, 20, 20), shapely.union_all(holes))
    island = shapely.box(5.5, 5.5, 7.0, 7.0)
    free = shapely.union(shapely.difference(free, shapely.box(5, 5, 7.5, 7.5)), island)
    free = shapely.union(free, shapely.box(21, 0, 23, 4))  # a second part
    x, y = np.arange(-0.5, 23.6, 0.5), np.arange(-0.5, 20.6, 0.5)
    want = shapely.intersects_xy(free, *np.meshgrid(x, y))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ezone, "TILE_CELLS", int(rng.integers(3, 12)))
        got = ezone._nodes_in(free, x, y)
    np.testing.assert_array_equal(got, want)
    assert want.any() and not want.all()


def test_nodes_in_does_not_prepare_its_argument() -> None:
    """Review finding: the small-grid path prepared the caller's geometry (a shared Map's cached
    free space; GEOS prepared geometries are not thread-safe, GEOS#825; shapely.intersects_xy
    prepares its argument too). It prepares a copy."""
    import planner.space.ezone as ezone

    free = shapely.difference(shapely.box(0, 0, 5, 5), shapely.box(1, 1, 2, 2))
    x = y = np.linspace(0, 5, 11)
    assert len(x) <= ezone.TILE_CELLS  # the small-grid path
    got = ezone._nodes_in(free, x, y)
    assert not shapely.is_prepared(free)
    copy = shapely.from_wkb(shapely.to_wkb(free))  # intersects_xy prepares its argument
    np.testing.assert_array_equal(got, shapely.intersects_xy(copy, *np.meshgrid(x, y)))
