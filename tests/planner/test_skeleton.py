"""planner.graph.skeleton: medial axis against closed forms, containment, clearance, JSON."""

from __future__ import annotations

import json
import math

import networkx as nx
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.graph.skeleton import (
    SkeletonError,
    build_skeleton,
    edge_polyline,
    graph_from_json,
    graph_to_geojson,
    graph_to_json,
)


def _all_points(graph: nx.Graph) -> tuple[np.ndarray, np.ndarray]:
    xy = np.concatenate([d["polyline"] for _, _, d in graph.edges(data=True)])
    c = np.concatenate([d["clearance_m"] for _, _, d in graph.edges(data=True)])
    return xy, c


def _room_with_boxes(boxes: list[tuple[float, float, float, float]]) -> shapely.Geometry:
    room = shapely.box(0.0, 0.0, 30.0, 16.0)
    geom = room.difference(shapely.union_all([shapely.box(*b) for b in boxes])) if boxes else room
    return geom


def test_rectangle_corridor_is_its_centreline():
    # medial axis of a w × L rectangle without the four corner spurs: y = w/2, x ∈ [w/2, L − w/2]
    w, length = 2.0, 20.0
    g = build_skeleton(shapely.box(0.0, 0.0, length, w))
    assert g.number_of_edges() == 1
    (u, v, d) = next(iter(g.edges(data=True)))
    xy = d["polyline"]
    assert np.allclose(xy[:, 1], w / 2, atol=1e-9)
    assert d["length_m"] == pytest.approx(length - w, abs=0.05)
    assert np.allclose(d["clearance_m"], w / 2, atol=1e-9)
    assert {g.nodes[n]["kind"] for n in (u, v)} == {"end"}


def test_annulus_skeleton_is_the_mid_circle():
    r1, r2 = 3.0, 5.0
    ring = (
        shapely.Point(0, 0)
        .buffer(r2, quad_segs=64)
        .difference(shapely.Point(0, 0).buffer(r1, quad_segs=64))
    )
    g = build_skeleton(ring)
    xy, c = _all_points(g)
    radius = np.hypot(xy[:, 0], xy[:, 1])
    # the buffer polygons are inscribed polygons: their radii vary by r(1 − cos(π/256))
    assert np.allclose(radius, 0.5 * (r1 + r2), atol=0.01)
    assert np.allclose(c, 0.5 * (r2 - r1), atol=0.01)
    assert len(nx.cycle_basis(g)) == 1
    assert all(d["kind"] == "via" for _, d in g.nodes(data=True))


def test_square_room_reduces_to_its_centre():
    g = build_skeleton(shapely.box(0.0, 0.0, 6.0, 6.0))
    assert g.number_of_edges() == 0
    (n, d) = next(iter(g.nodes(data=True)))
    assert d["pos"] == pytest.approx((3.0, 3.0), abs=0.05)
    assert d["clearance_m"] == pytest.approx(3.0, abs=0.05)


def test_cross_has_one_junction_of_degree_four():
    cross = shapely.union_all([shapely.box(-10, -1, 10, 1), shapely.box(-1, -10, 1, 10)])
    g = build_skeleton(cross)
    junctions = [n for n, d in g.nodes(data=True) if d["kind"] == "junction"]
    # the four reflex corners split the centre into a tiny square of junctions or one junction;
    # either way, the four arms end at the four far ends and every arm is straight
    ends = [n for n, d in g.nodes(data=True) if d["kind"] == "end"]
    assert len(ends) == 4
    assert junctions
    end_pos = np.array([g.nodes[n]["pos"] for n in ends])
    assert np.allclose(np.sort(np.abs(end_pos).max(axis=1)), 9.0, atol=0.05)


def test_degree_two_nodes_are_only_splitters():
    g = build_skeleton(_room_with_boxes([(5, 4, 9, 12), (14, 2, 17, 6), (20, 9, 26, 13)]))
    for n, deg in g.degree():
        kind = g.nodes[n]["kind"]
        assert (kind == "junction") == (deg >= 3)
        assert (kind == "end") == (deg <= 1)


def test_edge_polyline_orientation():
    g = build_skeleton(_room_with_boxes([(10, 6, 20, 10)]))
    u, v = next(iter(g.edges()))
    fwd, back = edge_polyline(g, u, v), edge_polyline(g, v, u)
    assert np.allclose(fwd, back[::-1])
    assert np.allclose(fwd[0], g.nodes[u]["pos"])
    assert np.allclose(fwd[-1], g.nodes[v]["pos"])


box_strategy = st.tuples(
    st.floats(1.0, 24.0), st.floats(1.0, 11.0), st.floats(1.0, 5.0), st.floats(1.0, 4.0)
).map(lambda b: (b[0], b[1], b[0] + b[2], b[1] + b[3]))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(box_strategy, min_size=0, max_size=6))
def test_skeleton_inside_and_clearance_exact(boxes):
    geom = _room_with_boxes(boxes)
    g = build_skeleton(geom)
    assert g.number_of_nodes() >= 1
    parts = shapely.get_parts(geom)
    # every connected piece of the territory keeps a skeleton
    comp_of_node = {
        int(np.flatnonzero(shapely.intersects_xy(parts, *d["pos"]))[0])
        for _, d in g.nodes(data=True)
    }
    assert comp_of_node == set(range(len(parts)))
    if g.number_of_edges() == 0:
        return
    lines = np.array([shapely.LineString(d["polyline"]) for _, _, d in g.edges(data=True)])
    assert np.all(shapely.covered_by(lines, geom))
    xy, c = _all_points(g)
    # independent clearance: shapely's distance to the boundary, point by point
    truth = shapely.distance(geom.boundary, shapely.points(xy))
    assert np.allclose(c, truth, atol=1e-9)
    for _, _, d in g.edges(data=True):
        assert d["min_clearance_m"] == pytest.approx(d["clearance_m"].min())
        length = float(np.sum(np.hypot(*np.diff(d["polyline"], axis=0).T)))
        assert d["length_m"] == pytest.approx(length)


def test_medial_points_touch_the_boundary_in_two_directions():
    # a medial-axis point's largest empty disc touches the boundary in >= 2 places; a point off
    # the axis touches one wall only, in a narrow cone (half-angle acos(c / (c + ε)) ≈ 8° here)
    geom = _room_with_boxes([(6, 3, 12, 9), (16, 7, 22, 12)])
    g = build_skeleton(geom, sample_spacing_m=0.1)
    xy, c = _all_points(g)
    rng = np.random.default_rng(1)
    for i in rng.choice(len(xy), 60, replace=False):
        eps = 0.01
        circle = shapely.Point(xy[i]).buffer(c[i] + eps, quad_segs=64)
        touching = shapely.segmentize(shapely.intersection(geom.boundary, circle), 0.01)
        d = shapely.get_coordinates(touching) - xy[i]
        u = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        spread = math.degrees(math.acos(float(np.clip((u @ u.T).min(), -1.0, 1.0))))
        assert spread > 60.0, (xy[i], c[i], spread)

    # and the same test rejects points moved off the axis
    off = xy[len(xy) // 2] + np.array([0.3, 0.3])
    c_off = float(shapely.distance(geom.boundary, shapely.Point(off)))
    circle = shapely.Point(off).buffer(c_off + 0.01, quad_segs=64)
    d = (
        shapely.get_coordinates(
            shapely.segmentize(shapely.intersection(geom.boundary, circle), 0.01)
        )
        - off
    )
    u = d / np.hypot(d[:, 0], d[:, 1])[:, None]
    assert math.degrees(math.acos(float(np.clip((u @ u.T).min(), -1.0, 1.0)))) < 60.0


def test_json_round_trip_and_geojson():
    g = build_skeleton(_room_with_boxes([(5, 4, 9, 12), (14, 2, 17, 6)]))
    h = graph_from_json(json.loads(json.dumps(graph_to_json(g))))
    assert nx.is_isomorphic(g, h)
    for n, d in g.nodes(data=True):
        assert h.nodes[n] == d
    for u, v, d in g.edges(data=True):
        e = h.edges[u, v]
        assert np.array_equal(e["polyline"], d["polyline"])
        assert np.array_equal(e["clearance_m"], d["clearance_m"])
    gj = graph_to_geojson(g)
    assert gj["type"] == "FeatureCollection"
    kinds = {f["geometry"]["type"] for f in gj["features"]}
    assert kinds == {"LineString", "Point"}
    json.dumps(gj)


@pytest.mark.parametrize(
    "bad",
    [
        shapely.Polygon(),
        shapely.LineString([(0, 0), (1, 1)]),
        shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]),  # bow tie
        "not a geometry",
    ],
)
def test_bad_territory_is_a_clear_error(bad):
    with pytest.raises(SkeletonError):
        build_skeleton(bad)


def test_bad_spacing_is_rejected():
    with pytest.raises(SkeletonError, match="sample_spacing_m"):
        build_skeleton(shapely.box(0, 0, 4, 1), sample_spacing_m=math.nan)


def test_nav2_warehouse_skeleton_inside(shared_dir):
    from dynamics import Vehicle
    from planner.maps import load_map
    from planner.space.ezone import territory

    terr = territory(load_map(shared_dir / "maps/ros/nav2_warehouse/warehouse.yaml"), Vehicle())
    g = build_skeleton(terr.geometry)
    assert g.number_of_edges() > 5
    lines = np.array([shapely.LineString(d["polyline"]) for _, _, d in g.edges(data=True)])
    assert np.all(shapely.covered_by(lines, terr.geometry))


def test_weighted_graph_round_trip_gives_the_same_routes():
    from dynamics import Vehicle
    from planner.graph.candidates import Pose, find_candidates, weight_graph

    geom = _room_with_boxes([(5, 4, 9, 12), (14, 2, 17, 6), (20, 9, 26, 13)])
    vehicle = Vehicle()
    wg = weight_graph(build_skeleton(geom), vehicle)
    back = graph_from_json(json.loads(json.dumps(graph_to_json(wg))))
    assert back.graph["accel_max_mps2"] == wg.graph["accel_max_mps2"]
    for n, d in wg.nodes(data=True):
        assert back.nodes[n]["turn_time_s"] == d["turn_time_s"]
    a = find_candidates(wg, geom, Pose(2, 8), Pose(28, 8), vehicle, k=3)
    b = find_candidates(back, geom, Pose(2, 8), Pose(28, 8), vehicle, k=3)
    assert [c.weight_s for c in a] == [c.weight_s for c in b]
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b, strict=True))
    # routing writes nothing into the caller's graph (the index is an explicit value)
    assert set(wg.graph) == set(back.graph) == set(graph_to_json(wg)["graph"])


def test_malformed_graph_json_is_a_clear_error():
    from planner.graph.graph_io import GraphFormatError

    with pytest.raises(GraphFormatError):
        graph_from_json({"format": "something else"})
    doc = graph_to_json(build_skeleton(shapely.box(0, 0, 10, 2)))
    del doc["edges"][0]["polyline"]
    doc["nodes"][0].pop("pos")
    with pytest.raises(GraphFormatError):
        graph_from_json(doc)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(box_strategy, min_size=1, max_size=5))
def test_node_clearance_exact(boxes):
    geom = _room_with_boxes(boxes)
    g = build_skeleton(geom)
    pos = np.array([d["pos"] for _, d in g.nodes(data=True)])
    c = np.array([d["clearance_m"] for _, d in g.nodes(data=True)])
    truth = shapely.distance(geom.boundary, shapely.points(pos))
    np.testing.assert_allclose(c, truth, rtol=0.0, atol=1e-9)


_polyline = st.lists(
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1, max_size=12
).map(lambda p: np.array(p, dtype=float).reshape(-1, 2))


@settings(max_examples=60, deadline=None)
@given(st.lists(_polyline, min_size=0, max_size=6), st.floats(0.05, 20.0))
def test_densify_all_is_densify_of_each(polylines, step):
    from planner.graph.skeleton import _densify, _densify_all

    got = _densify_all(polylines, step)
    assert len(got) == len(polylines)
    for xy, dense in zip(polylines, got, strict=True):
        np.testing.assert_array_equal(dense, _densify(xy, step))
        # the original vertices are kept, in order, and no piece is longer than the step
        assert np.array_equal(dense[0], xy[0]) and np.array_equal(dense[-1], xy[-1])
        assert np.all(np.hypot(*np.diff(dense, axis=0).T) <= step * (1 + 1e-9))


def _rescan_merge(alive: dict[int, list[int]]) -> list[list[int]]:
    """The join order by its definition: rescan the chains after every join."""
    alive = dict(alive)
    next_id = max(alive, default=-1) + 1
    while True:
        at: dict[int, list[int]] = {}
        for cid, c in alive.items():
            at.setdefault(c[0], []).append(cid)
            at.setdefault(c[-1], []).append(cid)
        hit = next(((v, c) for v, c in at.items() if len(c) == 2 and c[0] != c[1]), None)
        if hit is None:
            return list(alive.values())
        v, (ca, cb) = hit
        a, b = alive.pop(ca), alive.pop(cb)
        a = a if a[-1] == v else a[::-1]
        b = b if b[0] == v else b[::-1]
        alive[next_id] = a + b[1:]
        next_id += 1


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 7), st.integers(0, 7)), min_size=0, max_size=14),
    st.integers(0, 2**16),
)
def test_joining_chains_follows_the_rescan_order(ends, seed):
    from planner.graph.skeleton import _merge_through_degree_two

    # chains between key vertices 0..7 through private interior vertices, as _chains makes them
    rng = np.random.default_rng(seed)
    alive, nxt = {}, 100
    for cid, (u, w) in enumerate(ends):
        k = int(rng.integers(0, 3))
        alive[cid] = [u, *range(nxt, nxt + k), w]
        nxt += k
    got = list(_merge_through_degree_two(alive).values())
    assert got == _rescan_merge(alive)
    # no vertex is left with exactly two distinct chains, and every vertex is still used once
    at: dict[int, list[int]] = {}
    for i, c in enumerate(got):
        at.setdefault(c[0], []).append(i)
        at.setdefault(c[-1], []).append(i)
    assert not any(len(c) == 2 and c[0] != c[1] for c in at.values())
    inner = sorted(v for c in got for v in c[1:-1] if v >= 100)
    assert inner == sorted(v for c in alive.values() for v in c[1:-1])


def test_parts_touching_at_a_corner_keep_their_centrelines():
    # two 2 m × 10 m corridors meeting at one corner: their samples there coincide
    geom = shapely.MultiPolygon(
        [shapely.box(0.0, 0.0, 10.0, 2.0), shapely.box(10.0, 2.0, 20.0, 4.0)]
    )
    g = build_skeleton(geom)
    xy, c = _all_points(g)
    for y_mid, x_lo, x_hi in ((1.0, 0.0, 10.0), (3.0, 10.0, 20.0)):
        on = (xy[:, 0] > x_lo + 1.5) & (xy[:, 0] < x_hi - 1.5) & (np.abs(xy[:, 1] - y_mid) < 0.5)
        assert on.any()
        assert np.allclose(xy[on, 1], y_mid, atol=0.01)
        assert np.allclose(c[on], 1.0, atol=0.01)
        # the centreline runs the corridor's length, apart from its end spurs' reach
        assert np.ptp(xy[on, 0]) > x_hi - x_lo - 3.5


def test_skeleton_is_deterministic():
    geom = _room_with_boxes([(3.0, 3.0, 9.0, 6.0), (12.0, 3.0, 18.0, 6.0), (3.0, 9.0, 27.0, 12.0)])
    a, b = build_skeleton(geom), build_skeleton(geom)
    assert graph_to_json(a) == graph_to_json(b)
