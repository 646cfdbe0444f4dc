"""planner.maps: loaders on real third-party maps, exact grid round trips, bad-input validation."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from planner.maps import (
    Map,
    MapError,
    MapFormatError,
    MapGeometryError,
    MapLimits,
    MapMarkerError,
    MapSizeError,
    Marker,
    load_example,
    load_map,
    load_scenarios,
    map_content_hash,
    map_from_dict,
    map_from_json_bytes,
    map_json_schema,
    map_to_geojson,
    map_to_json,
    mask_to_polygons,
    polygons_to_mask,
)
from planner.maps.movingai import load_movingai_grid, parse_movingai
from planner.maps.ros import classify, decode_image, load_ros_grid
from tests.synthetic_maps import (
    ROS_FREE,
    ROS_OCCUPIED,
    ros_pixels,
    write_movingai_map,
    write_ros_map,
)

MOVINGAI = "maps/movingai/warehouse-10-20-10-2-1.map"
SCEN = "maps/movingai/warehouse-10-20-10-2-1-random-1.scen"
NAV2 = "maps/ros/nav2_warehouse/warehouse.yaml"
TB3 = "maps/ros/turtlebot3/map.yaml"


def square(x0: float, y0: float, side: float) -> list:
    return [[[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]]]


def own(boundary, obstacles=(), markers=()) -> dict:
    return {
        "format": "omniplan-map",
        "boundary": boundary,
        "obstacles": list(obstacles),
        "markers": list(markers),
    }


# --- real maps -------------------------------------------------------------------------------


def test_movingai_warehouse_has_5699_free_cells(shared_dir: Path) -> None:
    grid = load_movingai_grid(shared_dir / MOVINGAI, cell_size_m=3.0)
    assert grid.shape == (63, 161)
    assert int(grid.free.sum()) == 5699
    # Independent count straight from the text.
    rows = (shared_dir / MOVINGAI).read_text().splitlines()[4:]
    assert sum(r.count(".") for r in rows) == 5699


def test_movingai_map_free_area_is_cell_exact(shared_dir: Path) -> None:
    m = load_map(shared_dir / MOVINGAI, cell_size_m=2.5)
    assert m.free_space.area == pytest.approx(5699 * 2.5**2, rel=1e-12)
    assert m.boundary.bounds == pytest.approx((0.0, 0.0, 161 * 2.5, 63 * 2.5))


def test_movingai_needs_a_cell_size(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match="cell"):
        load_map(write_movingai_map(tmp_path / "hall.map"))


def test_nav2_warehouse_pixel_classes(shared_dir: Path) -> None:
    grid, yaw = load_ros_grid(shared_dir / NAV2)
    pixels = np.asarray(Image.open(shared_dir / "maps/ros/nav2_warehouse/warehouse.pgm"))
    assert grid.shape == pixels.shape == (1674, 1006)
    assert yaw == 0.0
    # README: 254 free, 205 unknown, 0 occupied (and the 255 background is free too).
    assert set(np.unique(pixels)) == {0, 205, 254, 255}
    np.testing.assert_array_equal(grid.free, (pixels == 254) | (pixels == 255))
    np.testing.assert_array_equal(grid.occupied, pixels == 0)
    np.testing.assert_array_equal(grid.unknown, pixels == 205)
    assert grid.resolution_m == 0.03
    assert grid.origin_xy_m == (-15.1, -25.0)


def test_nav2_warehouse_map_extent_and_round_trip(shared_dir: Path) -> None:
    grid, _ = load_ros_grid(shared_dir / NAV2)
    m = load_map(shared_dir / NAV2)
    xmin, ymin, xmax, ymax = m.boundary.bounds
    assert (xmin, ymin) == pytest.approx((-15.1, -25.0))
    assert (xmax - xmin, ymax - ymin) == pytest.approx((1006 * 0.03, 1674 * 0.03))
    back = polygons_to_mask(m.free_space, grid.shape, grid.resolution_m, grid.origin_xy_m)
    np.testing.assert_array_equal(back, grid.free)
    assert m.free_space.area == pytest.approx(grid.free.sum() * 0.03**2, rel=1e-9)


def test_turtlebot3_threshold_keeps_unknown_unknown(shared_dir: Path) -> None:
    # free_thresh 0.196 < 50/255 = 0.19608: grey 205 stays unknown, no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grid, _ = load_ros_grid(shared_dir / TB3)
    pixels = np.asarray(Image.open(shared_dir / "maps/ros/turtlebot3/map.pgm"))
    np.testing.assert_array_equal(grid.free, pixels == 254)
    np.testing.assert_array_equal(grid.unknown, pixels == 205)


def test_warns_when_free_thresh_lets_unknown_load_as_free(tmp_path: Path) -> None:
    pixels = ros_pixels()
    yaml_path = write_ros_map(tmp_path, pixels, free_thresh=0.25)
    with pytest.warns(UserWarning, match="unknown grey 205"):
        grid, _ = load_ros_grid(yaml_path)
    np.testing.assert_array_equal(grid.free, pixels != ROS_OCCUPIED)


def test_unknown_is_free_flag(tmp_path: Path) -> None:
    pixels = ros_pixels()
    grid, _ = load_ros_grid(write_ros_map(tmp_path, pixels), unknown_is_free=True)
    np.testing.assert_array_equal(grid.free, pixels != ROS_OCCUPIED)
    strict, _ = load_ros_grid(write_ros_map(tmp_path, pixels))
    np.testing.assert_array_equal(strict.free, pixels == ROS_FREE)


def test_scenarios_land_on_free_cells(shared_dir: Path) -> None:
    queries = load_scenarios(shared_dir / SCEN, cell_size_m=3.0)
    assert len(queries) == 1000
    m = load_map(shared_dir / MOVINGAI, cell_size_m=3.0)
    pts = np.array([q.start_xy_m for q in queries] + [q.goal_xy_m for q in queries])
    # Real benchmark truth: every start and goal is a passable cell; at its centre in our frame.
    assert shapely.contains_xy(m.free_space, pts[:, 0], pts[:, 1]).all()
    first = queries[0]
    assert first.start_cell == (143, 57) and first.height_cells == 63
    assert first.start_xy_m == pytest.approx((143.5 * 3.0, (63 - 57 - 0.5) * 3.0))


# --- nav2 rules on synthetic pixels ----------------------------------------------------------


@pytest.mark.parametrize(
    ("pixel", "negate", "mode", "expected"),
    [
        (254, False, "trinary", "free"),  # occ = 1/255
        (205, False, "trinary", "unknown"),  # occ = 0.196
        (0, False, "trinary", "occupied"),
        (100, False, "trinary", "unknown"),  # occ = 0.608 < 0.65
        (50, False, "trinary", "occupied"),  # occ = 0.804
        (0, True, "trinary", "free"),  # negate: occ = shade = 0
        (255, True, "trinary", "occupied"),
        (140, False, "scale", "unknown"),  # in-between band: probability, not free
        (0, False, "raw", "free"),  # raw value 0 %
        (100, False, "raw", "occupied"),  # raw value 100 %
        (200, False, "raw", "unknown"),  # raw value outside 0..100
    ],
)
def test_nav2_classification(pixel: int, negate: bool, mode: str, expected: str) -> None:
    shade = np.array([[pixel / 255.0]])
    free, occupied = classify(shade, None, mode, negate, occupied_thresh=0.65, free_thresh=0.196)
    got = "free" if free[0, 0] else "occupied" if occupied[0, 0] else "unknown"
    assert got == expected


def test_ros_origin_is_lower_left_pixel_and_row0_is_top(tmp_path: Path) -> None:
    # 3 wide × 2 high; only the bottom-left pixel is free (white).
    pixels = np.zeros((2, 3), dtype=np.uint8)
    pixels[1, 0] = 255
    Image.fromarray(pixels).save(tmp_path / "tiny.png")
    (tmp_path / "tiny.yaml").write_text(
        "image: tiny.png\nresolution: 0.5\norigin: [2.0, -1.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = load_map(tmp_path / "tiny.yaml")
    assert m.free_space.equals(shapely.box(2.0, -1.0, 2.5, -0.5))


def test_pgm_p2_and_16bit(tmp_path: Path) -> None:
    # Plain P2 with maxval 4: 0 → black (occupied), 2 → mid grey (unknown), 4 → white (free).
    plain = b"P2\n# comment\n3 1\n4\n0 2 4\n"
    shade, alpha = decode_image(plain, "p2.pgm")
    assert alpha is None
    np.testing.assert_allclose(shade, [[0.0, 0.5, 1.0]], atol=0.002)
    # 16-bit binary P5.
    wide = b"P5 2 1 65535\n" + np.array([0, 65535], dtype=">u2").tobytes()
    np.testing.assert_allclose(decode_image(wide, "p5.pgm")[0], [[0.0, 1.0]])
    grid, _ = load_ros_grid(_write_ros(tmp_path, plain))
    np.testing.assert_array_equal(grid.occupied, [[True, False, False]])
    np.testing.assert_array_equal(grid.free, [[False, False, True]])


# --- exact grid <-> polygon round trips ------------------------------------------------------


def _masks(max_side: int) -> st.SearchStrategy[np.ndarray]:
    """Random boolean grids of 1..``max_side`` rows and columns."""
    return st.integers(1, max_side).flatmap(
        lambda h: st.integers(1, max_side).flatmap(
            lambda w: st.lists(st.booleans(), min_size=h * w, max_size=h * w).map(
                lambda v: np.array(v, dtype=bool).reshape(h, w)
            )
        )
    )


@settings(max_examples=60, deadline=None)
@given(
    _masks(12),
    st.sampled_from([0.05, 0.3, 1.0, 2.5]),
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
def test_grid_polygon_grid_round_trip_is_exact(free: np.ndarray, res: float, origin) -> None:
    geom = mask_to_polygons(free, res, origin)
    assert geom.is_valid
    assert geom.area == pytest.approx(free.sum() * res * res, rel=1e-9, abs=1e-12)
    back = polygons_to_mask(geom, free.shape, res, origin)
    np.testing.assert_array_equal(back, free)


def _cell_union(free: np.ndarray) -> shapely.Geometry:
    """The free cells as unit boxes (y up, lower-left cell at the origin), unioned by GEOS."""
    h = free.shape[0]
    rows, cols = np.nonzero(free)
    return shapely.union_all(shapely.box(cols, h - 1 - rows, cols + 1, h - rows))


@settings(max_examples=150, deadline=None)
@given(_masks(14))
def test_traced_polygons_are_the_union_of_the_cells(free: np.ndarray) -> None:
    geom = mask_to_polygons(free, 1.0)
    union = _cell_union(free)
    assert geom.is_valid, shapely.is_valid_reason(geom)
    if union.is_empty:
        assert geom.is_empty
        return
    assert shapely.equals(geom, union)
    # the same parts and holes as GEOS's union, and only corners (what simplify(0) leaves)
    simple = shapely.simplify(union, 0.0)
    parts, ref = shapely.get_parts(geom), shapely.get_parts(simple)
    assert len(parts) == len(ref)
    assert shapely.get_num_interior_rings(parts).sum() == shapely.get_num_interior_rings(ref).sum()
    assert shapely.get_num_coordinates(geom) == shapely.get_num_coordinates(simple)


def test_holes_meeting_at_a_corner_are_two_valid_holes() -> None:
    free = np.ones((4, 4), dtype=bool)
    free[1, 1] = free[2, 2] = False  # two blocked cells touching diagonally
    geom = mask_to_polygons(free, 0.5, (1.0, 2.0))
    assert isinstance(geom, shapely.Polygon) and geom.is_valid
    assert len(geom.interiors) == 2
    assert geom.area == pytest.approx(14 * 0.25)
    diagonal = mask_to_polygons(np.eye(3, dtype=bool), 1.0)  # free cells touching at corners
    assert diagonal.is_valid and len(shapely.get_parts(diagonal)) == 3


def test_movingai_round_trip_exact(shared_dir: Path) -> None:
    grid = load_movingai_grid(shared_dir / MOVINGAI, cell_size_m=3.0)
    m = load_map(shared_dir / MOVINGAI, cell_size_m=3.0)
    back = polygons_to_mask(m.free_space, grid.shape, 3.0, (0.0, 0.0))
    np.testing.assert_array_equal(back, grid.free)


# --- own format / GeoJSON --------------------------------------------------------------------


def test_example_validates_against_schema_and_round_trips() -> None:
    m = load_example()
    schema = map_json_schema()
    doc = map_to_json(m)
    jsonschema.validate(doc, schema)
    again = map_from_dict(json.loads(json.dumps(doc)))
    assert map_content_hash(again) == map_content_hash(m)
    assert again.boundary.equals(m.boundary)
    assert again.localisation == m.localisation and again.sensor == m.sensor


def test_geojson_round_trip() -> None:
    m = load_example()
    gj = map_to_geojson(m)
    assert gj["type"] == "FeatureCollection"
    roles = [f["properties"]["role"] for f in gj["features"]]
    assert roles.count("boundary") == 1
    assert roles.count("obstacle") == len(m.obstacles)
    assert roles.count("marker") == len(m.markers)
    again = map_from_dict(gj)
    assert map_content_hash(again) == map_content_hash(m)


def test_example_map_contents() -> None:
    m = load_example()
    xmin, ymin, xmax, ymax = m.boundary.bounds
    assert (xmax - xmin, ymax - ymin) == (60.0, 40.0)
    assert 24 <= len(m.markers) <= 80
    q = m.metadata["example_query"]
    d = math.dist((q["start"]["x"], q["start"]["y"]), (q["goal"]["x"], q["goal"]["y"]))
    assert d > 40.0


def test_content_hash_changes_with_content() -> None:
    a = map_from_dict(own(square(0, 0, 10)))
    b = map_from_dict(own(square(0, 0, 10), obstacles=[square(2, 2, 1)]))
    assert map_content_hash(a) != map_content_hash(b)
    assert map_content_hash(a) == map_content_hash(map_from_dict(own(square(0, 0, 10))))


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "error"),
    [
        (own([[[0, 0], [10, 10], [10, 0], [0, 10]]]), MapGeometryError),  # bow-tie
        (own([[[0, 0], [1, 1], [2, 2]]]), MapGeometryError),  # zero area
        (own([]), MapFormatError),
        (own(square(0, 0, 10), obstacles=[square(8, 8, 5)]), MapGeometryError),  # outside
        (own([[[0, 0], [float("nan"), 0], [1, 1]]]), MapGeometryError),
        (
            own(square(0, 0, 10), markers=[{"x_m": 2.5, "y_m": 2.5}], obstacles=[square(2, 2, 1)]),
            MapMarkerError,
        ),
        (own(square(0, 0, 10), markers=[{"x_m": 20, "y_m": 2}]), MapMarkerError),
        ({"type": "FeatureCollection", "features": []}, MapFormatError),
        ({"hello": 1}, MapFormatError),
        ([1, 2], MapFormatError),
    ],
)
def test_bad_maps_raise_map_errors(doc, error) -> None:
    with pytest.raises(error) as info:
        map_from_dict(doc)
    assert str(info.value)


def test_nan_from_json_text_is_rejected() -> None:
    text = b'{"format": "omniplan-map", "boundary": [[[0, 0], [NaN, 0], [1, 1]]]}'
    with pytest.raises(MapGeometryError, match="NaN"):
        map_from_json_bytes(text)


def test_marker_on_obstacle_face_is_fine() -> None:
    m = map_from_dict(
        own(square(0, 0, 10), obstacles=[square(2, 2, 1)], markers=[{"x_m": 2.5, "y_m": 2}])
    )
    assert m.markers[0] == Marker(2.5, 2.0, "M0")


def test_vertex_limit() -> None:
    ring = [[math.cos(t), math.sin(t)] for t in np.linspace(0, 2 * math.pi, 500, endpoint=False)]
    with pytest.raises(MapSizeError, match="max_vertices"):
        map_from_dict(own([ring]), limits=MapLimits(max_vertices=100))


def test_cell_limit(tmp_path: Path) -> None:
    movingai = write_movingai_map(tmp_path / "hall.map", 40, 30)  # 1200 cells
    ros = write_ros_map(tmp_path, ros_pixels(40, 30))
    with pytest.raises(MapSizeError, match="max_cells"):
        load_map(movingai, cell_size_m=3.0, limits=MapLimits(max_cells=1000))
    with pytest.raises(MapSizeError, match="max_cells"):
        load_map(ros, limits=MapLimits(max_cells=1000))
    # At the limit both load.
    load_map(movingai, cell_size_m=3.0, limits=MapLimits(max_cells=1200))
    load_map(ros, limits=MapLimits(max_cells=1200))


def _write_ros(tmp_path: Path, image_bytes: bytes, yaml_extra: str = "") -> Path:
    (tmp_path / "m.pgm").write_bytes(image_bytes)
    y = tmp_path / "m.yaml"
    y.write_text(
        "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n" + yaml_extra
    )
    return y


def test_unknown_pgm_variant(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match="P4"):
        load_map(_write_ros(tmp_path, b"P4\n8 1\n\xff"))


def test_truncated_pgm(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match="truncated"):
        load_map(_write_ros(tmp_path, b"P5\n10 10\n255\n" + b"\xfe" * 50))


@pytest.mark.parametrize("field", ["image", "resolution", "origin", "negate", "free_thresh"])
def test_yaml_missing_fields(tmp_path: Path, field: str) -> None:
    y = _write_ros(tmp_path, b"P5\n2 2\n255\n" + b"\xfe" * 4)
    lines = [ln for ln in y.read_text().splitlines() if not ln.startswith(field + ":")]
    y.write_text("\n".join(lines) + "\n")
    with pytest.raises(MapFormatError, match=field):
        load_map(y)


def test_truncated_png(tmp_path: Path) -> None:
    Image.fromarray(np.full((20, 20), 254, dtype=np.uint8)).save(tmp_path / "a.png")
    data = (tmp_path / "a.png").read_bytes()
    (tmp_path / "a.png").write_bytes(data[: len(data) // 2])
    (tmp_path / "a.yaml").write_text(
        "image: a.png\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    with pytest.raises(MapFormatError):
        load_map(tmp_path / "a.yaml")


@pytest.mark.parametrize(
    "text",
    [
        "type octile\nheight 2\nwidth 3\nmap\n...\n",  # too few rows
        "type octile\nheight 1\nwidth 3\nmap\n....\n",  # row too long
        "type octile\nwidth 3\nheight 1\nmap\n...\n",  # header order
        "type octile\nheight 1\nwidth 3\nmap\n.x.\n",  # unknown terrain
        "height 1\nwidth 3\nmap\n...\n",
    ],
)
def test_movingai_bad_headers(text: str) -> None:
    with pytest.raises(MapFormatError):
        parse_movingai(text)


def test_missing_file_is_a_map_error(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match="does not exist"):
        load_map(tmp_path / "nope.json")
    with pytest.raises(MapFormatError, match="suffix"):
        load_map(tmp_path / "x.txt")


# --- hypothesis: loaders never crash ---------------------------------------------------------


def _map_or_map_error(fn, *args, **kwargs) -> None:
    try:
        result = fn(*args, **kwargs)
    except MapError:
        return
    assert isinstance(result, Map)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(max_size=400), suffix=st.sampled_from([".json", ".geojson", ".map"]))
def test_any_bytes_give_map_or_map_error(tmp_path: Path, data: bytes, suffix: str) -> None:
    path = tmp_path / f"f{suffix}"
    path.write_bytes(data)
    _map_or_map_error(load_map, path, cell_size_m=1.0)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(pgm=st.binary(max_size=300), yaml_text=st.text(max_size=200))
def test_any_ros_bytes_give_map_or_map_error(tmp_path: Path, pgm: bytes, yaml_text: str) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n" + pgm)
    (tmp_path / "r.pgm").write_bytes(pgm)
    good = tmp_path / "g.yaml"
    good.write_text(
        "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    _map_or_map_error(load_map, good)
    raw = tmp_path / "y.yaml"
    raw.write_text("image: r.pgm\n" + yaml_text, encoding="utf-8")
    _map_or_map_error(load_map, raw)
    (tmp_path / "r.png").write_bytes(b"\x89PNG\r\n\x1a\n" + pgm)
    good.write_text(good.read_text().replace("m.pgm", "r.png"))
    _map_or_map_error(load_map, good)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(max_size=300), text=st.text(max_size=300))
def test_any_scen_bytes_give_queries_or_map_error(tmp_path: Path, data: bytes, text: str) -> None:
    for i, content in enumerate((data, ("version 1\n" + text).encode("utf-8", "replace"))):
        path = tmp_path / f"q{i}.scen"
        path.write_bytes(content)
        try:
            queries = load_scenarios(path)
        except MapError:
            continue
        assert all(math.isfinite(q.start_xy_m[0] + q.goal_xy_m[1]) for q in queries)


coord = st.one_of(st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True))
ring = st.lists(st.tuples(coord, coord).map(list), min_size=0, max_size=8)


@settings(max_examples=200, deadline=None)
@given(
    boundary=st.lists(ring, min_size=0, max_size=2),
    obstacles=st.lists(st.lists(ring, min_size=1, max_size=2), max_size=3),
    markers=st.lists(st.fixed_dictionaries({"x_m": coord, "y_m": coord}), max_size=3),
)
def test_random_geometry_gives_map_or_map_error(boundary, obstacles, markers) -> None:
    _map_or_map_error(map_from_dict, own(boundary, obstacles, markers))
    doc = map_to_geojson_like(boundary, obstacles, markers)
    _map_or_map_error(map_from_dict, doc)


def map_to_geojson_like(boundary, obstacles, markers) -> dict:
    feats = [
        {
            "type": "Feature",
            "properties": {"role": "boundary"},
            "geometry": {"type": "Polygon", "coordinates": boundary},
        }
    ]
    feats += [
        {
            "type": "Feature",
            "properties": {"role": "obstacle"},
            "geometry": {"type": "Polygon", "coordinates": o},
        }
        for o in obstacles
    ]
    feats += [
        {
            "type": "Feature",
            "properties": {"role": "marker"},
            "geometry": {"type": "Point", "coordinates": [k["x_m"], k["y_m"]]},
        }
        for k in markers
    ]
    return {"type": "FeatureCollection", "features": feats}


# --- occupancy grids as data (nav_msgs/OccupancyGrid order) -----------------------------------


def grid_doc(data, width=3, height=2, **extra) -> dict:
    grid = {"resolution_m": 0.5, "origin": [1.0, 2.0, 0.0], "width": width, "height": height}
    grid.update(data=data, **extra)
    return {"format": "omniplan-map", "occupancy_grid": grid}


def test_occupancy_grid_rows_start_at_the_origin() -> None:
    # First row of data is the bottom row (at the origin): free, occupied, unknown.
    m = map_from_dict(grid_doc([0, 100, -1, 0, 0, 50]))
    expected = shapely.union_all([shapely.box(1.0, 2.0, 1.5, 2.5), shapely.box(1.0, 2.5, 2.0, 3.0)])
    assert m.free_space.equals(expected)
    assert m.boundary.equals(shapely.box(1.0, 2.0, 2.5, 3.0))


def test_occupancy_grid_unknown_is_free_flag() -> None:
    m = map_from_dict(grid_doc([0, 100, -1, 0, 0, 50], unknown_is_free=True))
    assert m.free_space.area == pytest.approx(5 * 0.25)


def test_occupancy_grid_round_trip_through_dict(tmp_path: Path) -> None:
    from planner.maps.occupancy import grid_from_occupancy_dict, occupancy_dict_from_grid

    grid, _ = load_ros_grid(write_ros_map(tmp_path, ros_pixels()))
    assert grid.free.any() and grid.occupied.any() and grid.unknown.any()
    back, yaw = grid_from_occupancy_dict(occupancy_dict_from_grid(grid))
    np.testing.assert_array_equal(back.free, grid.free)
    np.testing.assert_array_equal(back.occupied, grid.occupied)
    assert back.origin_xy_m == grid.origin_xy_m and yaw == 0.0


@pytest.mark.parametrize(
    "doc",
    [
        grid_doc([0, 0, 0]),  # wrong length
        grid_doc([0, 0, 0, 0, 0, 101]),  # out of range
        grid_doc([0, 0, 0, 0, 0, 0.5]),  # not an integer
        grid_doc([100] * 6),  # nothing free
        grid_doc([0] * 6, width=0),
    ],
)
def test_occupancy_grid_bad_input(doc) -> None:
    with pytest.raises(MapError):
        map_from_dict(doc)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.5, 15), st.floats(0.5, 7), st.floats(0.1, 4), st.floats(0.1, 2.5)),
        max_size=6,
    ),
    st.lists(st.tuples(st.floats(0, 20), st.floats(0, 10)), max_size=5),
)
def test_valid_random_maps_round_trip_and_match_the_schema(boxes, marker_xy) -> None:
    obstacles = [shapely.box(x, y, x + w, y + h) for x, y, w, h in boxes]
    markers = [
        Marker(x, y, f"k{i}")
        for i, (x, y) in enumerate(marker_xy)
        if not any(o.contains(shapely.Point(x, y)) for o in obstacles)
    ]
    m = Map(boundary=shapely.box(0, 0, 20, 10), obstacles=tuple(obstacles), markers=tuple(markers))
    doc = map_to_json(m)
    jsonschema.validate(doc, map_json_schema())
    for text in (json.dumps(doc), json.dumps(map_to_geojson(m))):
        again = map_from_json_bytes(text.encode())
        assert map_content_hash(again) == map_content_hash(m)
        assert again.free_space.equals(m.free_space)


def _png_map(tmp_path: Path, pixels: np.ndarray, ros_mode: str = "trinary") -> Path:
    Image.fromarray(pixels).save(tmp_path / "p.png")  # mode from the array: LA, RGB, I;16
    (tmp_path / "p.yaml").write_text(
        f"image: p.png\nmode: {ros_mode}\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp_path / "p.yaml"


def test_png_alpha_follows_nav2(tmp_path: Path) -> None:
    # Grey 254: opaque, and fully transparent. Trinary averages opacity in as a 4th channel:
    # shade = (3·254 + 0)/4/255 = 0.747 → occ 0.253 → unknown; scale mode: transparent → unknown.
    pixels = np.array([[[254, 255], [254, 0]]], dtype=np.uint8)
    for ros_mode in ("trinary", "scale"):
        grid, _ = load_ros_grid(_png_map(tmp_path, pixels, ros_mode))
        np.testing.assert_array_equal(grid.free, [[True, False]])
        np.testing.assert_array_equal(grid.occupied, [[False, False]])


def test_png_rgb_shade_is_the_channel_mean(tmp_path: Path) -> None:
    # (255, 255, 0): shade 2/3 → occ 1/3 → unknown; (255, 255, 240) → occ 0.0196 → free.
    pixels = np.array([[[255, 255, 0], [255, 255, 240], [0, 0, 30]]], dtype=np.uint8)
    grid, _ = load_ros_grid(_png_map(tmp_path, pixels))
    np.testing.assert_array_equal(grid.free, [[False, True, False]])
    np.testing.assert_array_equal(grid.occupied, [[False, False, True]])


def test_16bit_png_uses_the_full_range(tmp_path: Path) -> None:
    pixels = np.array([[255, 65535]], dtype=np.uint16)
    grid, _ = load_ros_grid(_png_map(tmp_path, pixels))
    # 255/65535 is nearly black (occupied); 65535 is white (free).
    np.testing.assert_array_equal(grid.occupied, [[True, False]])
    np.testing.assert_array_equal(grid.free, [[False, True]])


def test_ros_origin_yaw_rotates_about_the_lower_left_corner(tmp_path: Path) -> None:
    pixels = np.array([[0, 0], [255, 0]], dtype=np.uint8)  # free: the lower-left pixel only
    Image.fromarray(pixels).save(tmp_path / "y.png")
    (tmp_path / "y.yaml").write_text(
        f"image: y.png\nresolution: 1.0\norigin: [1.0, 2.0, {math.pi / 2}]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = load_map(tmp_path / "y.yaml")
    # The unit cell [1, 2] × [2, 3] turned 90° counter-clockwise about (1, 2).
    assert shapely.equals_exact(
        shapely.normalize(m.free_space), shapely.normalize(shapely.box(0.0, 2.0, 1.0, 3.0)), 1e-9
    )


def test_huge_image_header_is_a_size_error() -> None:
    with pytest.raises(MapSizeError):
        decode_image(b"P5 20000 20000 255\n\x00\x01", "bomb.pgm")


def test_vertex_limit_applies_to_geojson_before_building_polygons() -> None:
    ring = [[math.cos(t), math.sin(t)] for t in np.linspace(0, 2 * math.pi, 300, endpoint=False)]
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        ],
    }
    with pytest.raises(MapSizeError):
        map_from_dict(doc, limits=MapLimits(max_vertices=100))
    assert len(map_from_dict(doc).boundary.exterior.coords) == 301


def test_marker_limit() -> None:
    markers = [{"x_m": 1.0 + i * 0.01, "y_m": 1.0} for i in range(20)]
    with pytest.raises(MapSizeError, match="max_markers"):
        map_from_dict(own(square(0, 0, 10), markers=markers), limits=MapLimits(max_markers=10))


def test_the_documented_example_loads_and_matches_the_schema() -> None:
    docs = Path(__file__).resolve().parents[2] / "docs" / "maps.md"
    text = docs.read_text(encoding="utf-8")
    block = text.split("```json", 1)[1].split("```", 1)[0]
    doc = json.loads(block)
    jsonschema.validate(doc, map_json_schema())
    m = map_from_dict(doc)
    assert m.markers[0].range_sigma_m == 0.03
    assert m.free_space.area == pytest.approx(20 * 10 - 2 * 4)
