"""planner.path.splines: arc length, curvature against closed forms, margin kept, NURBS."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynamics import Vehicle
from planner.graph.candidates import Pose, find_candidates, weight_graph
from planner.graph.skeleton import build_skeleton
from planner.path.splines import (
    CORNER_ALLOWANCE_M,
    REFIT_WINDOW_POINTS,
    SEED_COVER,
    SEED_MAX_PER,
    SEED_MIN_PER,
    SEED_STEP_M,
    SplineError,
    _all_inside,
    _curve,
    _Demand,
    _hermite,
    _seen_violations,
    _tables,
    _tight_corners,
    _violations,
    fit_spline,
)
from planner.space.clearance import geometry_boundary_index

ANNULUS = (
    shapely.Point(0, 0)
    .buffer(8.0, quad_segs=64)
    .difference(shapely.Point(0, 0).buffer(2.0, quad_segs=64))
)


def _arc(radius: float = 5.0, n: int = 80) -> np.ndarray:
    th = np.linspace(0.0, math.pi, n)
    return np.column_stack([radius * np.cos(th), radius * np.sin(th)])


def test_arc_length_and_curvature_of_a_circle():
    sp = fit_spline(_arc(), ANNULUS, 0.1)
    assert sp.length_m == pytest.approx(5.0 * math.pi, rel=1e-3)
    s = np.linspace(0.5, sp.length_m - 0.5, 200)
    assert np.allclose(sp.curvature(s), 1.0 / 5.0, rtol=0.03)
    # the circle turns left (counter-clockwise): positive curvature, unit-speed parameter
    h = 1e-5
    speed = np.hypot(*((sp.position(s + h) - sp.position(s - h)) / (2 * h)).T)
    assert np.allclose(speed, 1.0, atol=1e-6)


def test_derivatives_agree_with_finite_differences():
    sp = fit_spline(_arc(), ANNULUS, 0.1)
    s = np.linspace(1.0, sp.length_m - 1.0, 25)
    h = 1e-4
    for order in (1, 2, 3):
        lower = sp.position if order == 1 else (lambda x, o=order: sp.derivative(x, o - 1))
        fd = (lower(s + h) - lower(s - h)) / (2 * h)
        assert np.allclose(sp.derivative(s, order), fd, atol=1e-5 * 10**order)
    fd = (sp.curvature(s + h) - sp.curvature(s - h)) / (2 * h)
    assert np.allclose(sp.curvature_derivative(s), fd, atol=1e-5)
    # tangent is unit and orthogonal to the curvature vector; |r_ss| = |κ|
    t, n = sp.tangent(s), sp.derivative(s, 2)
    assert np.allclose(np.hypot(*t.T), 1.0, atol=1e-9)
    assert np.allclose(np.sum(t * n, axis=1), 0.0, atol=1e-7)
    assert np.allclose(np.hypot(*n.T), np.abs(sp.curvature(s)), atol=1e-9)


def test_straight_line_is_exact():
    room = shapely.box(-1, -1, 11, 1)
    pts = np.column_stack([np.linspace(0, 10, 7), np.zeros(7)])
    sp = fit_spline(pts, room, 0.2)
    assert sp.length_m == pytest.approx(10.0, rel=1e-9)
    s = np.linspace(0, 10, 41)
    assert np.allclose(sp.position(s), np.column_stack([s, np.zeros_like(s)]), atol=1e-9)
    assert np.allclose(sp.curvature(s), 0.0, atol=1e-9)
    assert np.allclose(sp.position(3.0), (3.0, 0.0))


def test_ends_are_the_route_ends():
    pts = _arc()
    sp = fit_spline(pts, ANNULUS, 0.1)
    assert np.allclose(sp.position(0.0), pts[0], atol=1e-6)
    assert np.allclose(sp.position(sp.length_m), pts[-1], atol=1e-6)
    samples = sp.sample(0.1)
    assert np.allclose(samples[0], pts[0], atol=1e-6)
    assert np.max(np.hypot(*np.diff(samples, axis=0).T)) <= 0.1 + 1e-9


def _margin_ok(sp, geom, margin: float) -> float:
    """Smallest slack of dense samples against the margin, measured with shapely only."""
    p = sp.sample(0.01)
    assert np.all(shapely.contains_xy(geom, p[:, 0], p[:, 1]))
    return float(np.min(shapely.distance(geom.boundary, shapely.points(p)))) - margin


def test_zigzag_corridor_keeps_the_margin():
    # an S-bend corridor 1.2 m wide: the smoothing wants to cut the corners, the margin forbids it
    corridor = shapely.LineString([(0, 0), (10, 0), (10, 6), (20, 6), (20, 12)]).buffer(
        0.6, cap_style="flat", join_style="mitre"
    )
    route = np.array([(1.0, 0), (10, 0), (10, 6), (20, 6), (20, 11.0)], float)
    margin = 0.25
    sp = fit_spline(route, corridor, margin)
    assert _margin_ok(sp, corridor, margin) >= -1e-6
    # the corners are rounded: finite curvature, C² so curvature continuous on a fine grid
    s = np.linspace(0, sp.length_m, 4000)
    kappa = sp.curvature(s)
    assert np.all(np.isfinite(kappa))
    assert np.max(np.abs(np.diff(kappa))) < 0.2


def test_narrow_zigzag_keeps_the_margin_and_its_tight_corners_are_marked():
    # the same S-bend 0.3 m wide with a 0.1 m margin (an allowance of 0.05 m, as on narrow
    # aisles): the first fit starts with raised weights at the corners; the margin holds
    corridor = shapely.LineString([(0, 0), (10, 0), (10, 6), (20, 6), (20, 12)]).buffer(
        0.15, cap_style="flat", join_style="mitre"
    )
    route = np.array([(1.0, 0), (10, 0), (10, 6), (20, 6), (20, 11.0)], float)
    sp = fit_spline(route, corridor, 0.1)
    assert _margin_ok(sp, corridor, 0.1) >= -1e-6
    # marked: the points within REFIT_WINDOW_POINTS of one whose directions two points either
    # side turn by more than CORNER_TURN_DEG, where its allowance is small; nothing elsewhere
    data = np.column_stack(
        [
            np.r_[np.arange(0.0, 10.0, 0.25), np.full(24, 10.0)],
            np.r_[np.zeros(40), np.arange(0.25, 6.01, 0.25)],
        ]
    )
    expect = np.zeros(len(data), bool)
    for i in range(2, len(data) - 2):
        before = math.atan2(*(data[i] - data[i - 2])[::-1])
        after = math.atan2(*(data[i + 2] - data[i])[::-1])
        if abs(after - before) > math.radians(15.0):
            expect[max(i - REFIT_WINDOW_POINTS, 0) : i + REFIT_WINDOW_POINTS + 1] = True
    assert expect.sum() == 4 + 2 * REFIT_WINDOW_POINTS  # four points turn, around the corner
    assert np.array_equal(_tight_corners(data, np.full(len(data), 0.05)), expect)
    assert not _tight_corners(data, np.full(len(data), CORNER_ALLOWANCE_M)).any()
    assert not _tight_corners(data[:40], np.full(40, 0.05)).any()  # straight


@pytest.mark.parametrize("n", [5, 6, 7, 8])
def test_tight_corners_of_fewer_points_than_the_window(n):
    # fewer data points than the window (2 REFIT_WINDOW_POINTS + 1): a mask of the data's own
    # length, the points within REFIT_WINDOW_POINTS of the turning ones
    half = n // 2
    data = 0.25 * np.column_stack(
        [
            np.r_[np.arange(half + 1), np.full(n - half - 1, half)],
            np.r_[np.zeros(half + 1), 1 : n - half],
        ]
    )
    turning = [
        i
        for i in range(2, n - 2)
        if np.dot(data[i] - data[i - 2], data[i + 2] - data[i])
        < 0.25**2 * 4 * math.cos(math.radians(15))
    ]
    assert turning  # the corner is there
    expect = np.array([min(abs(i - j) for j in turning) <= REFIT_WINDOW_POINTS for i in range(n)])
    assert np.array_equal(_tight_corners(data, np.full(n, 0.05)), expect)


@pytest.mark.parametrize("side", [0.5, 0.6, 0.75, 0.9])
def test_a_short_cubic_fit_keeps_the_margin(side):
    # a short L-bend: the cubic fit has fewer data points (7 or 8) than the corner window (a
    # numpy ValueError, a 500 in the service, before the window was cut to the points); each of
    # these sides fits (corridor 0.5 m wide, margin 0.1 m)
    corridor = shapely.LineString([(0, 0), (side, 0), (side, side)]).buffer(
        0.25, cap_style="flat", join_style="mitre"
    )
    # (the ends 5 cm inside the caps: 90 % of that is the least the fit is asked to keep)
    route = np.array([(0.05, 0), (side, 0), (side, side - 0.05)])
    sp = fit_spline(route, corridor, 0.1, degree=3)
    assert _margin_ok(sp, corridor, 0.045) >= -1e-6


box = st.tuples(
    st.floats(8.0, 20.0), st.floats(1.0, 12.0), st.floats(1.0, 3.0), st.floats(1.0, 3.0)
)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(box, min_size=1, max_size=5), st.floats(0.05, 0.4))
def test_candidate_splines_keep_the_margin(boxes, margin):
    geom = shapely.box(0, 0, 30, 16).difference(
        shapely.union_all([shapely.box(x, y, x + w, y + h) for x, y, w, h in boxes])
    )
    vehicle = Vehicle()
    wg = weight_graph(build_skeleton(geom), vehicle)
    start, goal = Pose(2.0, 8.0), Pose(28.0, 8.0)
    if not (geom.contains(shapely.Point(2, 8)) and geom.contains(shapely.Point(28, 8))):
        return
    for cand in find_candidates(wg, geom, start, goal, vehicle, k=3):
        sp = fit_spline(cand.points, geom, margin, cand.clearance_m)
        p = sp.sample(0.01)
        # the territory is closed: a route may graze an obstacle's face (clearance 0)
        assert np.all(shapely.distance(geom, shapely.points(p)) <= 1e-9)
        dist = shapely.distance(geom.boundary, shapely.points(p))
        # where the route itself is closer than the margin, 90 % of its clearance is required:
        # the route's clearance measured on its own dense resampling, by shapely
        route = shapely.get_coordinates(shapely.segmentize(shapely.LineString(cand.points), 0.01))
        own = float(np.min(shapely.distance(geom.boundary, shapely.points(route))))
        assert dist.min() >= min(margin, 0.9 * own) - 1e-6


def test_nurbs_export_matches_the_spline():
    sp = fit_spline(_arc(), ANNULUS, 0.1)
    nb = sp.to_nurbs()
    m = len(nb.control_points)
    assert len(nb.knots) == m + nb.degree + 1
    assert nb.knots[0] == 0.0 and nb.knots[-1] == 1.0
    assert np.all(np.diff(nb.knots) >= 0)
    assert np.all(nb.knots[: nb.degree + 1] == 0.0) and np.all(nb.knots[-nb.degree - 1 :] == 1.0)
    assert np.array_equal(nb.weights, np.ones(m))

    # independent evaluation: Cox–de Boor recursion written here
    def basis(i: int, p: int, u: float) -> float:
        t = nb.knots
        if p == 0:
            last = u == 1.0 and t[i + 1] == 1.0 and t[i] < 1.0
            return 1.0 if (t[i] <= u < t[i + 1]) or last else 0.0
        a = 0.0 if t[i + p] == t[i] else (u - t[i]) / (t[i + p] - t[i]) * basis(i, p - 1, u)
        b = (
            0.0
            if t[i + p + 1] == t[i + 1]
            else (t[i + p + 1] - u) / (t[i + p + 1] - t[i + 1]) * basis(i + 1, p - 1, u)
        )
        return a + b

    dense = sp.sample(0.005)
    for u in np.linspace(0.0, 1.0, 9):
        point = sum(basis(i, nb.degree, u) * nb.control_points[i] for i in range(m))
        assert np.min(np.hypot(*(dense - point).T)) < 5e-3
    start = sum(basis(i, nb.degree, 0.0) * nb.control_points[i] for i in range(m))
    assert np.allclose(start, sp.position(0.0), atol=1e-9)
    d = nb.to_dict()
    assert len(d["controlPoints"]) == m and d["knotVector"][0] == 0.0


@pytest.mark.parametrize(
    "points",
    [np.array([[0.0, 0.0]]), np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0, 0], [np.nan, 1]])],
)
def test_bad_routes_are_rejected(points):
    with pytest.raises(SplineError):
        fit_spline(points, shapely.box(-5, -5, 5, 5), 0.1)


def test_bad_arguments_are_rejected():
    geom = shapely.box(-1, -1, 11, 1)
    pts = np.array([[0.0, 0.0], [10.0, 0.0]])
    with pytest.raises(SplineError, match="margin"):
        fit_spline(pts, geom, -0.1)
    with pytest.raises(SplineError, match="degree"):
        fit_spline(pts, geom, 0.1, degree=4)
    sp = fit_spline(pts, geom, 0.1)
    with pytest.raises(ValueError, match="order"):
        sp.derivative(1.0, 4)
    with pytest.raises(ValueError, match="finite"):
        sp.position(np.array([np.nan]))
    with pytest.raises(ValueError, match="spacing"):
        sp.sample(0.0)


def test_impossible_margin_is_a_clear_error():
    corridor = shapely.box(0, -0.2, 10, 0.2)
    pts = np.array([[0.5, 0.0], [9.5, 0.0]])
    # the route's clearance is 0.2 m everywhere; asking for 0.5 m falls back to 90 % of 0.2 m,
    # which the straight route satisfies
    sp = fit_spline(pts, corridor, 0.5)
    assert _margin_ok(sp, corridor, 0.18) >= -1e-6


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    holes=st.lists(
        st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(0.2, 1.5)), min_size=1, max_size=6
    ),
    margin=st.floats(0.0, 0.6),
)
def test_margin_check_holds_for_the_whole_curve_and_only_flags_near_violations(holes, margin):
    # the check certifies stretches between samples and halves the uncovered ones: every point
    # of the curve (resampled far finer than the check) outside or closer than the margin lies
    # within the stated distance of a flagged arc length, and a flagged arc length has a point of
    # the curve within 1 mm of it outside or closer than the margin plus 1 mm; the same from
    # the uniform first samples and from the pre-check's (the fit's own path), where it has some
    geom = shapely.box(-8, -8, 8, 8).difference(
        shapely.union_all([shapely.Point(x, y).buffer(r) for x, y, r in holes])
    )
    th = np.linspace(0.0, 1.5 * math.pi, 60)
    sp = fit_spline(np.column_stack([5.0 * np.cos(th), 5.0 * np.sin(th)]), ANNULUS, 0.1)
    index = geometry_boundary_index(geom)

    def required(p):
        return np.full(len(p), margin)

    def short(arc):
        p = sp.position(arc)
        inside = shapely.intersects_xy(geom, p[:, 0], p[:, 1])
        return inside, shapely.distance(geom.boundary, shapely.points(p))

    fine = np.linspace(0.0, sp.length_m, int(sp.length_m / 2e-4) + 1)
    f_in, f_dist = short(fine)
    truth = fine[~f_in | (f_dist < margin - 1e-9)]
    checks = [_violations(sp, geom, required, index, margin)]
    seed = _pre_check_seed(sp, geom, index, required, margin)
    if seed is not None:
        checks.append(_violations(sp, geom, required, index, margin, seed=seed))
    for bad_s, tol in checks:
        assert tol <= SEED_STEP_M + 1e-9
        for x in truth:
            assert np.min(np.abs(bad_s - x), initial=np.inf) <= tol + 1e-9
        for x in bad_s:
            around = np.clip(x + np.linspace(-1e-3, 1e-3, 21), 0.0, sp.length_m)
            a_in, a_dist = short(around)
            assert np.any(~a_in | (a_dist < margin + 1e-3))


@pytest.mark.parametrize("depth", [0.004, -0.002])
def test_margin_check_finds_a_violation_shorter_than_its_sample_spacing(depth):
    # a small post beside a straight path: the stretch closer than the margin is a few cm long,
    # shorter than the first samples' spacing, wherever it falls between them; a violation
    # 4 mm deep is flagged there (from the uniform samples and from the pre-check's), one that
    # keeps the margin by 2 mm is not (the halving certifies down to 1 mm)
    sp = fit_spline(np.array([[0.0, 0.0], [10.0, 0.0]]), shapely.box(-1, -1, 11, 1), 0.1)
    margin, r = 0.1, 0.02

    def required(p):
        return np.full(len(p), margin)

    for x0 in 3.0 + 0.0137 * np.arange(8):
        post = shapely.Point(x0, margin + r - depth).buffer(r, quad_segs=32)
        geom = shapely.box(-1, -1, 11, 1).difference(post)
        index = geometry_boundary_index(geom)
        checks = [_violations(sp, geom, required, index, margin)]
        seed = _pre_check_seed(sp, geom, index, required, margin)
        if seed is not None:
            checks.append(_violations(sp, geom, required, index, margin, seed=seed))
        for bad_s, tol in checks:
            if depth > 0:
                assert len(bad_s) and np.min(np.abs(bad_s - x0)) <= tol + 0.05
            else:
                assert len(bad_s) == 0


@pytest.mark.parametrize("x0", 5.0 + 0.0137 * np.arange(8))
def test_margin_check_sees_a_demand_that_rises_between_its_samples(x0):
    # a straight path in a corridor (clearance 0.25 m everywhere along it); the fit's demand
    # (the smallest of the five nearest data points'): 0.1 m from data points every 1 cm,
    # 0.3 m from nine of them around x0, so above the clearance only on ~5 cm, shorter than the
    # first samples' spacing: every point of the curve whose demand exceeds its clearance is
    # within the stated distance of a flag, and every flag within 5 cm of such a point
    geom = shapely.box(-1, -0.25, 11, 0.25)
    index = geometry_boundary_index(geom)
    sp = fit_spline(np.array([[0.0, 0.0], [10.0, 0.0]]), geom, 0.1)
    x = np.round(np.arange(0.0, 10.0 + 1e-9, 0.01), 9)
    data = np.column_stack([x, np.zeros_like(x)])
    demand = _Demand(data, np.where(np.abs(x - round(x0, 2)) < 0.045, 0.3, 0.1))
    fine = np.linspace(0.0, sp.length_m, int(sp.length_m / 2e-4) + 1)
    p = sp.position(fine)
    dist = shapely.distance(geom.boundary, shapely.points(p))
    truth = fine[dist < demand(p) - 1e-9]
    assert 0.03 < np.ptp(truth) < SEED_STEP_M
    checks = [_violations(sp, geom, demand, index, 0.3)]
    seed = _pre_check_seed(sp, geom, index, demand, 0.3)
    if seed is not None:
        checks.append(_violations(sp, geom, demand, index, 0.3, seed=seed))
    for bad_s, tol in checks:
        assert len(bad_s)
        for t in truth:
            assert np.min(np.abs(bad_s - t)) <= tol + 1e-9
        assert np.all(np.min(np.abs(bad_s[:, None] - truth[None, :]), axis=1) <= 0.05)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), radius=st.floats(0.0, 2.0))
def test_the_demands_upper_bound_holds_over_its_disc(seed, n, radius):
    # the bound of the fit's demand over a disc is at least the demand at every point of it
    # (a dense random sample), and the demand itself at the centre for a disc of radius 0
    rng = np.random.default_rng(seed)
    data = rng.uniform(-3, 3, (n, 2))
    demand = _Demand(data, rng.uniform(0.0, 0.3, n))
    p = rng.uniform(-4, 4, (6, 2))
    bound = demand.upper(p, np.full(6, radius))
    for centre, b in zip(p, bound, strict=True):
        r = radius * np.sqrt(rng.uniform(size=2000))
        a = rng.uniform(0, 2 * math.pi, 2000)
        x = centre + np.column_stack([r * np.cos(a), r * np.sin(a)])
        assert np.all(demand(x) <= b)
    assert np.array_equal(demand.upper(p, np.zeros(6)), demand(p))


@settings(max_examples=40, deadline=None)
@given(
    holes=st.lists(
        st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(0.2, 1.5)), min_size=1, max_size=6
    ),
    seed=st.integers(0, 2**32 - 1),
    step=st.floats(0.05, 2.0),
)
def test_inside_by_overlapping_clearance_balls_is_geos_verdict(holes, seed, step):
    # a random walk of vertices through a territory with holes (some vertices in the holes or
    # outside the box): the run-wise test says "all inside" exactly when GEOS does for every one
    geom = shapely.box(-8, -8, 8, 8).difference(
        shapely.union_all([shapely.Point(x, y).buffer(r) for x, y, r in holes])
    )
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(scale=step, size=(60, 2)), axis=0) + rng.uniform(-6, 6, size=2)
    clear = shapely.distance(geom.boundary, shapely.points(p))
    assert _all_inside(geom, p, clear) == bool(np.all(shapely.intersects_xy(geom, *p.T)))


def _pre_check_seed(sp, geom, index, required, margin):
    """The pre-check's samples of ``sp`` (data: its own points at 60 parameters) placed by arc
    length, as the fit passes them to the dense check; None when the pre-check rejects it."""
    u_data = np.linspace(0.0, 1.0, 60)
    data = sp._raw(u_data, 0)
    d_in = shapely.intersects_xy(geom, data[:, 0], data[:, 1])
    if not np.all(d_in):
        return None
    clear = shapely.distance(geom.boundary, shapely.points(data))
    seen, samples = _seen_violations(
        sp.tck, data, u_data, clear, 1e3, (geom, index, required, margin)
    )
    if seen is not None:
        return None
    _, u, s, speed = _tables(_curve(sp.tck))
    return replace(samples, at=_hermite(u, s, speed)(samples.at))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    holes=st.lists(
        st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(0.2, 1.5)), min_size=1, max_size=6
    ),
    margin=st.floats(0.0, 0.6),
    shift=st.floats(-0.5, 0.5),
)
def test_early_rejection_names_only_true_violations_and_every_one_it_samples(holes, margin, shift):
    # the pre-check: judged against GEOS at the same curve points (every data parameter and
    # between them, equally spaced, as densely as the data points' clearance over the margin
    # asks), it flags exactly the points outside or closer than the margin, whatever its
    # clearance shortcut skipped; None exactly when there is none
    geom = shapely.box(-8, -8, 8, 8).difference(
        shapely.union_all([shapely.Point(x, y).buffer(r) for x, y, r in holes])
    )
    th = np.linspace(0.0, 1.5 * math.pi, 60)
    data = np.column_stack([(5.0 + shift) * np.cos(th), (5.0 + shift) * np.sin(th)])
    sp = fit_spline(np.column_stack([5.0 * np.cos(th), 5.0 * np.sin(th)]), ANNULUS, 0.1)
    u_data = np.linspace(0.0, 1.0, len(data))
    index = geometry_boundary_index(geom)
    d_in = shapely.intersects_xy(geom, data[:, 0], data[:, 1])
    # the shortcut needs each data point's clearance; outside points get none (0 m)
    clear = np.where(d_in, shapely.distance(geom.boundary, shapely.points(data)), 0.0)

    def required(p):
        return np.full(len(p), margin)

    seen, samples = _seen_violations(
        sp.tck, data, u_data, clear, 1e3, (geom, index, required, margin)
    )
    u = samples.at
    at_data = np.searchsorted(u, u_data)
    assert np.array_equal(u[at_data], u_data) and np.all(np.diff(u) > 0.0)
    per = np.diff(at_data)
    assert np.all((per >= SEED_MIN_PER) & (per <= SEED_MAX_PER))
    # equally spaced within each interval, the denser the less the data points' clearance
    # exceeds the margin
    step = np.diff(u_data) / per
    np.testing.assert_allclose(np.diff(u), np.repeat(step, per), rtol=1e-9, atol=1e-15)
    slack = np.maximum(clear - margin, 0.1 * clear)
    h = np.hypot(*np.diff(data, axis=0).T)
    cover = 2.0 * SEED_COVER * np.minimum(slack[:-1], slack[1:])
    assert np.all((per == SEED_MAX_PER) | (per * cover >= h - 1e-12))
    p = sp._raw(u, 0)
    inside = shapely.intersects_xy(geom, p[:, 0], p[:, 1])
    dist = shapely.distance(geom.boundary, shapely.points(p))
    truth = u[~inside | (dist < margin - 1e-9)]
    if len(truth) == 0:
        assert seen is None
        # its samples (the dense check's first level): these points, a lower bound of each one's
        # distance, exact where so marked
        assert np.array_equal(samples.at, u)
        assert np.all(samples.clear <= dist + 1e-9)
        assert np.allclose(samples.clear[samples.exact], dist[samples.exact], atol=1e-9)
    else:
        assert seen is not None
        assert np.array_equal(np.sort(seen), truth)
    with pytest.raises(SplineError, match="oscillates"):
        _seen_violations(sp.tck, data, u_data, clear, 1.0, (geom, index, required, margin))


@settings(max_examples=50, deadline=None)
@given(
    steps=st.lists(st.floats(1e-3, 2.0), min_size=1, max_size=60),
    seed=st.integers(0, 2**32 - 1),
)
def test_inverse_table_is_scipys_cubic_hermite_bit_for_bit(steps, seed):
    from scipy.interpolate import CubicHermiteSpline

    rng = np.random.default_rng(seed)
    x = np.r_[0.0, np.cumsum(steps)]
    y, dydx = rng.normal(size=len(x)), rng.normal(size=len(x))
    ours, scipys = _hermite(x, y, dydx), CubicHermiteSpline(x, y, dydx)
    q = rng.uniform(-0.5, x[-1] + 0.5, 64)
    for nu in (0, 1, 2):
        np.testing.assert_array_equal(ours(q, nu), scipys(q, nu))


@settings(max_examples=100, deadline=None)
@given(
    spans=st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=40),
    repeat=st.integers(0, 3),
    degree=st.sampled_from([3, 5]),
    seed=st.integers(0, 2**32 - 1),
)
def test_power_form_is_the_bspline(spans, repeat, degree, seed):
    # the margin check and the arc-length table evaluate r(u) in power form per knot span:
    # against scipy's de Boor evaluation of the same B-spline, position and first derivative,
    # on non-uniform knots, a repeated interior knot (a derivative jump) and at every breakpoint.
    # The margin check tolerates 1e-9 m: positions (coordinates of a map, tens of metres) must
    # agree well within that, in metres, not relative to the coordinates
    rng = np.random.default_rng(seed)
    inner = np.cumsum(spans)
    inner = inner / inner[-1]
    if repeat and len(inner) > 2:
        inner = np.sort(np.r_[inner, np.repeat(inner[len(inner) // 2], min(repeat, degree - 1))])
    t = np.r_[np.zeros(degree + 1), inner[:-1], np.ones(degree + 1)]
    n = len(t) - degree - 1
    coef = rng.normal(scale=50.0, size=(2, n))
    curve = _curve((t, [coef[0], coef[1]], degree))
    power = _tables(curve)[0]
    u = np.sort(np.r_[rng.uniform(0.0, 1.0, 200), np.unique(t)])
    scale = 1.0 + np.abs(coef).max()
    np.testing.assert_allclose(power(u), curve(u), rtol=0, atol=1e-10)
    np.testing.assert_allclose(power.derivative(1)(u), curve(u, nu=1), rtol=1e-9, atol=1e-9 * scale)


@settings(max_examples=30, deadline=None)
@given(
    spans=st.lists(st.floats(0.05, 1.0), min_size=6, max_size=30),
    degree=st.sampled_from([3, 5]),
    seed=st.integers(0, 2**32 - 1),
)
def test_arc_table_is_the_integral_of_the_speed(spans, degree, seed):
    # s(u) of the table against adaptive quadrature (scipy's quad, per knot span) of |r'(u)|
    # from de Boor's evaluation: every table node, and the speeds there
    from scipy.integrate import quad

    rng = np.random.default_rng(seed)
    inner = np.cumsum(spans) / np.sum(spans)
    t = np.r_[np.zeros(degree + 1), inner[:-1], np.ones(degree + 1)]
    n = len(t) - degree - 1
    # a winding planar curve at map scale (40 m, bends of radius ~2 m; no cusp, as a fitted
    # route has none): coefficients on a sine wave at the Greville abscissae
    xi = np.array([t[i + 1 : i + degree + 1].mean() for i in range(n)])
    amp, freq, phase = rng.uniform(0.5, 3.0), rng.uniform(2.0, 12.0), rng.uniform(0, 2 * np.pi)
    coef = np.column_stack([30.0 + 40.0 * xi, 30.0 + amp * np.sin(freq * xi + phase)])
    curve = _curve((t, [coef[:, 0], coef[:, 1]], degree))
    d1 = curve.derivative(1)
    _, u, s, speed = _tables(curve)
    assert u[0] == 0.0 and u[-1] == 1.0 and np.all(np.diff(u) > 0.0)
    np.testing.assert_allclose(speed, np.hypot(*d1(u).T), rtol=1e-9, atol=1e-9)

    def speed_at(x: float) -> float:
        return float(np.hypot(*d1(x)))

    ends = zip(u[:-1], u[1:], strict=True)
    pieces = [quad(speed_at, a, b, epsabs=1e-12, limit=200)[0] for a, b in ends]
    truth = np.r_[0.0, pieces]
    np.testing.assert_allclose(s, np.cumsum(truth), rtol=0, atol=1e-9)
