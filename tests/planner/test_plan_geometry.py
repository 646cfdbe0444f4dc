"""planner.pipeline with ``geometry="time"`` (the default) against ``"clearance"`` (the skeleton
route's spline) on the loop room: never slower, inside the margin, and the result says which."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.ops import substring

from dynamics import Vehicle
from planner import PlanOptions
from planner.graph.candidates import find_candidates
from planner.maps import map_from_dict
from planner.pipeline import plan_prepared, prepare_map
from planner.types import Pose
from tests.loop_room import LOOP_GOAL as GOAL
from tests.loop_room import LOOP_ROOM as ROOM
from tests.loop_room import LOOP_START as START


@pytest.fixture(scope="module")
def prepared():
    return prepare_map(map_from_dict(ROOM))


@pytest.fixture(scope="module")
def timed(prepared):
    return plan_prepared(prepared, START, GOAL, PlanOptions(geometry="time"))


@pytest.fixture(scope="module")
def centred(prepared):
    return plan_prepared(prepared, START, GOAL, PlanOptions(geometry="clearance"))


def test_time_geometry_is_never_slower_than_the_skeleton_plan(timed, centred):
    assert timed.status == centred.status == "ok"
    assert timed.duration_s <= centred.duration_s + 1e-9
    # the loop room's corners leave room to cut: the bent path wins here
    assert timed.geometry == "time"
    assert timed.duration_s < 0.99 * centred.duration_s


def test_the_result_says_which_geometry_and_what_it_saved(timed, centred):
    assert timed.skeleton_lower_bound_s - timed.lower_bound_s == pytest.approx(
        timed.geometry_saved_s
    )
    assert timed.geometry_saved_s > 0.0
    chosen = next(c.to_dict() for c in timed.candidates if c.chosen)
    assert chosen["geometry"] == "time"
    assert chosen["skeleton_lower_bound_s"] == pytest.approx(timed.skeleton_lower_bound_s)
    d = json.loads(json.dumps(timed.to_dict()))
    assert d["geometry"] == "time" and d["geometry_saved_s"] == pytest.approx(
        timed.geometry_saved_s
    )
    route = np.asarray(d["skeleton_route"])
    assert route.shape[1] == 2 and len(route) >= 2
    np.testing.assert_allclose(route[0], START[:2], atol=1e-3)
    assert centred.geometry == "clearance" and centred.geometry_saved_s == 0.0
    assert all(c.to_dict()["geometry"] == "clearance" for c in centred.candidates)
    # the clearance plan's path is its own skeleton route
    assert centred.skeleton_spline is centred.spline


def test_the_bent_path_keeps_the_spline_margin(prepared, timed):
    geom = prepared.territory.geometry
    p = timed.spline.sample(0.01)
    assert np.all(shapely.contains_xy(geom, p[:, 0], p[:, 1]))
    d = shapely.distance(shapely.boundary(geom), shapely.points(p))
    assert d.min() >= PlanOptions().spline_margin_m - 1e-9
    assert timed.min_clearance_m >= PlanOptions().spline_margin_m - 1e-9


@st.composite
def corridor_queries(draw):
    """A random corridor map (a polyline of 3 or 4 vertices buffered by a random half-width) and
    a query along it, for the small vehicle (side 0.6 m)."""
    n = draw(st.integers(3, 4))
    xs = np.cumsum([0.0] + [draw(st.floats(3.0, 7.0)) for _ in range(n - 1)])
    ys = [draw(st.floats(-4.0, 4.0)) for _ in range(n)]
    half = draw(st.floats(0.9, 2.0))
    line = shapely.LineString(np.column_stack([xs, ys]))
    poly = line.buffer(half, quad_segs=4, cap_style="flat", join_style="mitre")
    ring = np.round(np.asarray(poly.exterior.coords), 6).tolist()
    route = substring(line, half, line.length - half)
    (x0, y0), (x1, y1) = shapely.get_coordinates(route)[[0, -1]]
    doc = {
        "format": "omniplan-map",
        "version": 1,
        "name": "corridor",
        "units": "m",
        "boundary": [ring],
        "obstacles": [],
        "markers": [],
    }
    return doc, (float(x0), float(y0), 0.0), (float(x1), float(y1), 0.0)


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corridor_queries())
def test_random_corridors_time_plan_no_slower_than_skeleton_plan_and_inside(case):
    doc, start, goal = case
    small = Vehicle(side_m=0.6)
    prepared = prepare_map(map_from_dict(doc), small)
    timed = plan_prepared(prepared, start, goal, PlanOptions(vehicle=small, k=1))
    centred = plan_prepared(
        prepared, start, goal, PlanOptions(vehicle=small, k=1, geometry="clearance")
    )
    assert timed.status == centred.status
    if timed.status != "ok":
        return
    assert timed.duration_s <= centred.duration_s + 1e-9
    geom = prepared.territory.geometry
    p = timed.spline.sample(0.01)
    assert np.all(shapely.contains_xy(geom, p[:, 0], p[:, 1]))
    clearance = shapely.distance(shapely.boundary(geom), shapely.points(p))
    assert clearance.min() >= PlanOptions().spline_margin_m - 1e-9


#: A bent corridor (from ``corridor_queries``) whose start sees its goal along a segment passing
#: 0.073 m from the territory's rounded corner at the reflex vertex (6.823, 0.443): less than the
#: spline margin, although the corridor leaves ample room to keep it.
BENT_RING = [
    [2.375235, 1.90625],
    [7.176739, 5.432354],
    [11.33366, 1.362036],
    [8.66634, -1.362036],
    [6.823261, 0.442646],
    [3.624765, -1.90625],
    [0.0, -1.90625],
    [0.0, 1.90625],
    [2.375235, 1.90625],
]
BENT_START, BENT_GOAL = (1.90625, 0.0, 0.0), (8.637964, 1.33366, 0.0)


@pytest.fixture(scope="module")
def bent():
    doc = {
        "format": "omniplan-map",
        "version": 1,
        "name": "corridor",
        "units": "m",
        "boundary": [BENT_RING],
        "obstacles": [],
        "markers": [],
    }
    small = Vehicle(side_m=0.6)
    return small, prepare_map(map_from_dict(doc), small)


def test_the_straight_segment_grazing_a_corner_is_not_the_route(bent):
    small, prepared = bent
    geom = prepared.territory.geometry
    margin = PlanOptions().spline_margin_m
    edge = shapely.boundary(geom)
    direct = shapely.LineString([BENT_START[:2], BENT_GOAL[:2]])
    # the premise: both ends are far from the walls, the segment between them is not
    ends = shapely.distance(edge, shapely.points([BENT_START[:2], BENT_GOAL[:2]]))
    assert ends.min() > 1.0 and shapely.distance(edge, direct) < margin
    (route,) = find_candidates(
        prepared.routes(),
        prepared.territory,
        Pose(*BENT_START),
        Pose(*BENT_GOAL),
        small,
        k=1,
        margin_m=margin,
    )
    assert shapely.distance(edge, shapely.LineString(route.points)) >= margin - 1e-9


@pytest.mark.parametrize("geometry", ["time", "clearance"])
def test_the_bent_corridor_plan_keeps_the_spline_margin(bent, geometry):
    small, prepared = bent
    result = plan_prepared(
        prepared, BENT_START, BENT_GOAL, PlanOptions(vehicle=small, k=1, geometry=geometry)
    )
    assert result.status == "ok"
    geom = prepared.territory.geometry
    p = result.spline.sample(0.01)
    assert np.all(shapely.contains_xy(geom, p[:, 0], p[:, 1]))
    clearance = shapely.distance(shapely.boundary(geom), shapely.points(p))
    assert clearance.min() >= PlanOptions().spline_margin_m - 1e-9
