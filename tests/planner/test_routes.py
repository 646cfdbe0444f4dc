"""planner.graph.candidates / .weights: attachment, errors, turn weights, diverse candidates,
max-min clearance against a grid search, reachability on the Moving AI warehouse."""

from __future__ import annotations

import heapq
import math

import networkx as nx
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from dynamics import Vehicle
from dynamics.jit import python_twin
from dynamics.limits import max_acceleration_any_direction, max_speed_on_curvature
from planner.graph import candidates as candidates_module
from planner.graph.candidates import (
    NoPath,
    Pose,
    QueryError,
    _separated,
    _shortest_kernel,
    find_candidates,
    max_min_clearance,
    routing_index,
    weight_graph,
)
from planner.graph.skeleton import build_skeleton
from planner.graph.weights import (
    line_graph,
    speed_on_curvature_mps,
    turn_cost_s,
    turn_radius_m,
)
from planner.space.clearance import exact_boundary_distance, geometry_boundary_index

VEHICLE = Vehicle()


def _random_room(seed: int) -> shapely.Geometry:
    """A 30 m × 16 m room with random rectangular obstacles in its middle third."""
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(6):
        x, y = rng.uniform(8.0, 20.0), rng.uniform(0.5, 13.0)
        boxes.append(shapely.box(x, y, x + rng.uniform(1.0, 3.0), y + rng.uniform(1.0, 4.0)))
    geom = shapely.box(0.0, 0.0, 30.0, 16.0).difference(shapely.union_all(boxes))
    return geom


# --- independent truth: widest path on a distance transform -----------------------------------
def _grid_bottleneck(geom, start_xy, goal_xy, res: float) -> float:
    """Max over 8-connected grid paths of the min distance-transform value along the path."""
    xmin, ymin, xmax, ymax = geom.bounds
    xs = np.arange(xmin + res / 2, xmax, res)
    ys = np.arange(ymin + res / 2, ymax, res)
    xx, yy = np.meshgrid(xs, ys)
    inside = shapely.contains_xy(geom, xx, yy)
    # distance from each inside pixel centre to the nearest outside pixel centre (pad = outside)
    edt = ndimage.distance_transform_edt(np.pad(inside, 1))[1:-1, 1:-1] * res - res / 2
    si = (int((start_xy[1] - ymin) / res), int((start_xy[0] - xmin) / res))
    gi = (int((goal_xy[1] - ymin) / res), int((goal_xy[0] - xmin) / res))
    best = np.full(inside.shape, -1.0)
    best[si] = edt[si]
    heap = [(-edt[si], si)]
    moves = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
    while heap:
        neg, (i, j) = heapq.heappop(heap)
        width = -neg
        if (i, j) == gi:
            return width
        if width < best[i, j]:
            continue
        for di, dj in moves:
            a, b = i + di, j + dj
            if 0 <= a < inside.shape[0] and 0 <= b < inside.shape[1] and inside[a, b]:
                w = min(width, edt[a, b])
                if w > best[a, b]:
                    best[a, b] = w
                    heapq.heappush(heap, (-w, (a, b)))
    return 0.0


def _widest_point(geom, x_lo: float, x_hi: float) -> Pose:
    """The point of largest clearance in a vertical strip (start/goal in open space)."""
    xs, ys = np.meshgrid(np.linspace(x_lo, x_hi, 30), np.linspace(0.2, 15.8, 60))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    inside = shapely.contains_xy(geom, pts[:, 0], pts[:, 1])
    d = np.where(inside, shapely.distance(geom.boundary, shapely.points(pts)), -1.0)
    x, y = pts[int(np.argmax(d))]
    return Pose(float(x), float(y), 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_max_min_clearance_matches_grid_bottleneck(seed):
    geom = _random_room(seed)
    if not isinstance(geom, shapely.Polygon):
        pytest.skip("obstacles split the room")
    start, goal = _widest_point(geom, 1.0, 6.0), _widest_point(geom, 24.0, 29.0)
    wg = weight_graph(build_skeleton(geom, sample_spacing_m=0.1), VEHICLE)
    res = 0.05
    truth = _grid_bottleneck(geom, (start.x_m, start.y_m), (goal.x_m, goal.y_m), res)
    widest = max_min_clearance(wg, geom, start, goal, VEHICLE)
    # grid and skeleton sampling: a pixel diagonal either way
    assert widest.min_clearance_m == pytest.approx(truth, abs=2 * res * math.sqrt(2))
    # no route can beat the widest one, and every reported clearance is the shapely truth
    for cand in find_candidates(wg, geom, start, goal, VEHICLE, k=3):
        assert cand.min_clearance_m <= truth + 2 * res * math.sqrt(2)
        exact = shapely.distance(geom.boundary, shapely.points(cand.points))
        assert np.allclose(cand.clearance_m, exact, atol=1e-6)


def test_best_route_is_the_widest_when_corridors_differ_only_in_width():
    # two straight, equally long corridors around a central block; the upper one is wider. Equal
    # driving time, but the narrow corridor's junctions bound the turn arcs more tightly, so the
    # best route takes the wide corridor and its bottleneck is the max-min clearance
    geom = shapely.box(0, 0, 40, 14).difference(shapely.box(8, 3.0, 32, 8.0))
    wg = weight_graph(build_skeleton(geom, sample_spacing_m=0.1), VEHICLE)
    start, goal = Pose(4.0, 7.0), Pose(36.0, 7.0)
    best = find_candidates(wg, geom, start, goal, VEHICLE, k=1)[0]
    truth = _grid_bottleneck(geom, (4.0, 7.0), (36.0, 7.0), 0.05)
    assert truth == pytest.approx(3.0, abs=0.1)  # the upper corridor: 6 m wide
    assert best.min_clearance_m == pytest.approx(truth, abs=0.15)


# --- query errors ----------------------------------------------------------------------------
def test_start_outside_territory_raises_query_error_with_nearest_valid():
    geom = shapely.box(0, 0, 20, 10).difference(shapely.box(8, 3, 12, 7))
    wg = weight_graph(build_skeleton(geom), VEHICLE)
    with pytest.raises(QueryError) as info:
        find_candidates(wg, geom, Pose(10.0, 5.0), Pose(18.0, 5.0), VEHICLE)
    assert info.value.nearest_valid is not None
    nx_, ny_ = info.value.nearest_valid
    assert shapely.contains_xy(geom, nx_, ny_)
    # the nearest valid point is on the obstacle's face: 1 m (half the block's height... ) away
    assert math.hypot(nx_ - 10.0, ny_ - 5.0) == pytest.approx(2.0, abs=0.01)
    with pytest.raises(QueryError, match="goal"):
        find_candidates(wg, geom, Pose(1.0, 1.0), Pose(50.0, 5.0), VEHICLE)


def test_reasons_come_from_the_territory():
    from planner.maps import load_example
    from planner.space.ezone import territory

    m = load_example()
    terr = territory(m, VEHICLE)
    wg = weight_graph(build_skeleton(terr.geometry), VEHICLE)
    goal = Pose(
        **{
            k + ("_m" if k != "yaw" else "_rad"): v
            for k, v in m.metadata["example_query"]["goal"].items()
        }
    )
    ok = Pose(
        **{
            k + ("_m" if k != "yaw" else "_rad"): v
            for k, v in m.metadata["example_query"]["start"].items()
        }
    )
    obstacle = (
        shapely.get_coordinates(shapely.point_on_surface(terr.obstacles.geoms[0]))[0]
        if hasattr(terr.obstacles, "geoms")
        else shapely.get_coordinates(shapely.point_on_surface(terr.obstacles))[0]
    )
    cases = {
        "outside_map": Pose(-50.0, -50.0),
        "in_obstacle": Pose(float(obstacle[0]), float(obstacle[1])),
        "in_ezone_clearance": Pose(0.2, 0.2),
    }
    for reason, pose in cases.items():
        with pytest.raises(QueryError) as info:
            find_candidates(wg, terr, pose, goal, VEHICLE)
        assert info.value.reason == reason
        assert terr.locate(*info.value.nearest_valid) == "ok"
        assert str(pose.x_m)[:3] in str(info.value)
    assert find_candidates(wg, terr, ok, goal, VEHICLE, k=1)


def test_non_finite_pose_is_a_query_error():
    with pytest.raises(QueryError):
        Pose(math.nan, 0.0)
    with pytest.raises(QueryError):
        Pose(0.0, math.inf, 0.0)


def test_disconnected_rooms_give_no_path():
    rooms = shapely.union_all([shapely.box(0, 0, 10, 10), shapely.box(12, 0, 22, 10)])
    wg = weight_graph(build_skeleton(rooms), VEHICLE)
    with pytest.raises(NoPath) as info:
        find_candidates(wg, rooms, Pose(2, 2), Pose(20, 8), VEHICLE)
    assert "different" in info.value.reason


def test_bad_k_margin_and_penalty_are_rejected():
    geom = shapely.box(0, 0, 20, 4)
    wg = weight_graph(build_skeleton(geom), VEHICLE)
    for k in (0, -1, 2.5):
        with pytest.raises(ValueError, match="k must"):
            find_candidates(wg, geom, Pose(1, 2), Pose(19, 2), VEHICLE, k=k)
    for margin in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="margin_m must"):
            find_candidates(wg, geom, Pose(1, 2), Pose(19, 2), VEHICLE, margin_m=margin)
    # a negative penalty would make the k > 1 searches' weights negative (a search that never ends)
    for penalty in (-2.0, -0.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="penalty must"):
            find_candidates(wg, geom, Pose(1, 2), Pose(19, 2), VEHICLE, k=3, penalty=penalty)
    assert find_candidates(wg, geom, Pose(1, 2), Pose(19, 2), VEHICLE, k=3, penalty=0.0)


# --- turn weights ------------------------------------------------------------------------------
def test_turn_radius_closed_form():
    # a right angle at clearance d: the arc's closest approach to the corner ρ(√2 − 1) equals d
    d = 0.7
    rho = float(turn_radius_m(math.pi / 2, d))
    assert rho * (math.sqrt(2) - 1) == pytest.approx(d)
    assert math.isinf(float(turn_radius_m(0.0, d)))
    assert float(turn_radius_m(math.pi, d)) == pytest.approx(0.0, abs=1e-12)


def test_speed_on_curvature_equals_the_dynamics_law():
    kappa = np.array([0.0, 0.01, 0.3, 1.0, 7.0])
    a_max, _ = max_acceleration_any_direction(VEHICLE)
    assert np.allclose(
        speed_on_curvature_mps(VEHICLE, kappa, a_max), max_speed_on_curvature(VEHICLE, kappa)
    )


def test_turn_cost_monotone_in_angle_and_clearance():
    theta = np.linspace(0.0, math.pi, 181)
    for d in (0.1, 0.5, 2.0):
        cost = turn_cost_s(theta, d, 3.0, VEHICLE)
        assert np.all(np.diff(cost) >= -1e-12)
        assert cost[0] == 0.0
    clear = np.linspace(0.01, 5.0, 200)
    for th in (0.3, math.pi / 2, 2.5):
        cost = turn_cost_s(th, clear, 3.0, VEHICLE)
        assert np.all(np.diff(cost) <= 1e-12)
    # a reversal is a full stop and restart: v/a_max
    a_max, _ = max_acceleration_any_direction(VEHICLE)
    assert float(turn_cost_s(math.pi, 1.0, 3.0, VEHICLE)) == pytest.approx(3.0 / a_max)


@pytest.mark.parametrize(
    "worse",
    [Vehicle(body_height_m=1.2), Vehicle(mu=0.5)],
    ids=["higher COM", "lower mu"],
)
def test_turn_cost_rises_with_higher_com_or_lower_mu(worse):
    theta = np.linspace(0.2, math.pi, 30)
    base = turn_cost_s(theta, 0.5, 3.0, VEHICLE)
    other = turn_cost_s(theta, 0.5, 3.0, worse)
    assert np.all(other >= base - 1e-12)
    assert np.any(other > base + 1e-3)


def _t_junction_graph(vehicle: Vehicle, stem_width: float = 1.0):
    # a T of 1 m wide corridors (territory of the mass centre): the largest 90° arc at the
    # junction has ρ = 0.5 cos45°/(1 − cos45°) = 1.2 m, too tight for the top speed
    geom = shapely.union_all(
        [shapely.box(0, 0, 30, 1), shapely.box(15 - stem_width / 2, 0, 15 + stem_width / 2, 20)]
    )
    return weight_graph(build_skeleton(geom, sample_spacing_m=0.1), vehicle)


def test_graph_turns_sharper_cost_more_and_worse_vehicles_pay_more():
    g = _t_junction_graph(VEHICLE)
    junction = next(n for n, d in g.nodes(data=True) if d["kind"] == "junction")
    nbrs = list(g.neighbors(junction))
    pos = {n: np.array(g.nodes[n]["pos"]) for n in nbrs}
    left = min(nbrs, key=lambda n: pos[n][0])
    right = max(nbrs, key=lambda n: pos[n][0])
    up = max(nbrs, key=lambda n: pos[n][1])
    turns = g.nodes[junction]["turn_time_s"]
    straight = turns[(min(left, right), max(left, right))]
    corner = turns[(min(left, up), max(left, up))]
    assert straight < corner
    for worse in (Vehicle(body_height_m=1.2), Vehicle(mu=0.5)):
        gw = _t_junction_graph(worse)
        jw = next(n for n, d in gw.nodes(data=True) if d["kind"] == "junction")
        assert max(gw.nodes[jw]["turn_time_s"].values()) > max(turns.values())
        # and every edge takes at least as long
        assert sum(d["time_s"] for *_, d in gw.edges(data=True)) >= sum(
            d["time_s"] for *_, d in g.edges(data=True)
        )


def test_edge_time_of_a_straight_corridor_is_length_over_top_speed():
    geom = shapely.box(0, 0, 30, 3)
    g = weight_graph(build_skeleton(geom, sample_spacing_m=0.1), VEHICLE)
    (_, _, d) = next(iter(g.edges(data=True)))
    assert d["time_s"] == pytest.approx(d["length_m"] / VEHICLE.wheel_speed_max_mps, rel=1e-6)


def test_edge_time_of_an_arc_follows_the_curvature_limit():
    r1, r2 = 4.0, 6.0
    ring = (
        shapely.Point(0, 0)
        .buffer(r2, quad_segs=128)
        .difference(shapely.Point(0, 0).buffer(r1, quad_segs=128))
    )
    g = weight_graph(build_skeleton(ring, sample_spacing_m=0.05), VEHICLE)
    total_len = sum(d["length_m"] for *_, d in g.edges(data=True))
    total_t = sum(d["time_s"] for *_, d in g.edges(data=True))
    v = float(max_speed_on_curvature(VEHICLE, 1.0 / 5.0))
    assert total_len == pytest.approx(2 * math.pi * 5.0, rel=0.01)
    assert total_t == pytest.approx(total_len / v, rel=0.03)


# --- candidates ----------------------------------------------------------------------------------
def _example():
    from planner.maps import load_example
    from planner.space.ezone import territory

    m = load_example()
    terr = territory(m, VEHICLE)
    q = m.metadata["example_query"]
    start = Pose(q["start"]["x"], q["start"]["y"], q["start"]["yaw"])
    goal = Pose(q["goal"]["x"], q["goal"]["y"], q["goal"]["yaw"])
    return terr, weight_graph(build_skeleton(terr.geometry), VEHICLE), start, goal


def test_candidates_are_distinct_corridors_sorted_by_weight():
    terr, wg, start, goal = _example()
    cands = find_candidates(wg, terr, start, goal, VEHICLE, k=5)
    assert len(cands) >= 3
    weights = [c.weight_s for c in cands]
    assert weights == sorted(weights)
    lines = [shapely.LineString(c.points) for c in cands]
    for i, a in enumerate(lines):
        for b in lines[i + 1 :]:
            # independent measure: how much of the shorter route runs within 0.5 m of the other
            short, other = (a, b) if a.length <= b.length else (b, a)
            near = shapely.intersection(short, other.buffer(0.5)).length / short.length
            assert near < 0.8
    for c in cands:
        assert np.all(shapely.contains_xy(terr.geometry, c.points[:, 0], c.points[:, 1]))
        assert np.allclose(c.points[0], (start.x_m, start.y_m))
        assert np.allclose(c.points[-1], (goal.x_m, goal.y_m))
        assert c.length_m == pytest.approx(shapely.LineString(c.points).length)


def test_k1_is_the_single_best_route():
    terr, wg, start, goal = _example()
    one = find_candidates(wg, terr, start, goal, VEHICLE, k=1)
    five = find_candidates(wg, terr, start, goal, VEHICLE, k=5)
    assert len(one) == 1
    assert one[0].weight_s == pytest.approx(five[0].weight_s)
    assert np.array_equal(one[0].points, five[0].points)
    assert all(one[0].weight_s <= c.weight_s + 1e-12 for c in five)


def test_k1_equals_the_best_of_all_simple_paths_on_a_small_map():
    # brute force: every simple node path of the weighted skeleton between two end nodes, its
    # weight summed from edge times and turn times independently of the route search
    geom = shapely.union_all(
        [shapely.box(0, 0, 40, 2), shapely.box(0, 8, 40, 10)]
        + [shapely.box(x, 0, x + 2, 10) for x in (10, 19, 28)]
    )
    wg = weight_graph(build_skeleton(geom, sample_spacing_m=0.1), VEHICLE)
    ends = [n for n, d in wg.nodes(data=True) if d["kind"] == "end"]
    pos = {n: np.array(wg.nodes[n]["pos"]) for n in ends}
    a = min(ends, key=lambda n: pos[n][0] + pos[n][1])
    b = max(ends, key=lambda n: pos[n][0] + pos[n][1])
    paths = list(nx.all_simple_paths(wg, a, b))
    assert len(paths) >= 3

    def weight(path):
        w = sum(wg.edges[u, v]["time_s"] for u, v in zip(path[:-1], path[1:], strict=True))
        return w + sum(
            wg.nodes[v]["turn_time_s"][(min(u, x), max(u, x))]
            for u, v, x in zip(path[:-2], path[1:-1], path[2:], strict=True)
        )

    best = min(weight(p) for p in paths)

    # start and goal on the first interior vertex next to each end node: a trivial attachment
    def near(n):
        (m,) = list(wg.neighbors(n))
        xy = wg.edges[n, m]["polyline"]
        p = xy[1] if n < m else xy[-2]
        return Pose(float(p[0]), float(p[1]))

    def skipped_s(n):
        # time of the first polyline segment at end node n, which the attachment skips
        (m,) = list(wg.neighbors(n))
        t = wg.edges[n, m]["time_cum_s"]
        return float(t[1] - t[0]) if n < m else float(t[-1] - t[-2])

    route = find_candidates(wg, geom, near(a), near(b), VEHICLE, k=1)[0]
    assert route.weight_s == pytest.approx(best - skipped_s(a) - skipped_s(b), abs=1e-6)
    assert route.weight_s <= min(
        c.weight_s for c in find_candidates(wg, geom, near(a), near(b), VEHICLE, k=5)
    )


# --- reachability on the Moving AI warehouse ----------------------------------------------------
def _blocked_distance(blocked: np.ndarray, cell: float, pts: np.ndarray) -> np.ndarray:
    """Exact distance from points (m, map frame) to the nearest blocked cell square or outside."""
    h, w = blocked.shape
    col = np.floor(pts[:, 0] / cell).astype(int)
    row_up = np.floor(pts[:, 1] / cell).astype(int)  # rows counted from the bottom
    best = np.full(len(pts), np.inf)
    for dr in range(-2, 3):
        for dc in range(-2, 3):
            c, r = col + dc, row_up + dr
            outside = (c < 0) | (c >= w) | (r < 0) | (r >= h)
            is_blocked = outside.copy()
            inside = ~outside
            is_blocked[inside] = blocked[h - 1 - r[inside], c[inside]]
            cx, cy = (c + 0.5) * cell, (r + 0.5) * cell
            dx = np.maximum(np.abs(pts[:, 0] - cx) - cell / 2, 0.0)
            dy = np.maximum(np.abs(pts[:, 1] - cy) - cell / 2, 0.0)
            best = np.where(is_blocked, np.minimum(best, np.hypot(dx, dy)), best)
    return best


def _inflated_components(blocked: np.ndarray, cell: float, radius: float) -> np.ndarray:
    """Component label per cell (-1 blocked after inflation) on the inflated grid.

    A cell is free after inflation when its centre is farther than ``radius`` from every blocked
    cell; a step between 8-neighbours is allowed when the segment between their centres stays
    farther than ``radius`` too (checked at 9 points). Components by breadth-first search
    (``scipy.sparse.csgraph.connected_components``) over the allowed steps.
    """
    h, w = blocked.shape
    rows, cols = np.mgrid[0:h, 0:w]
    centres = np.stack([(cols + 0.5) * cell, (h - rows - 0.5) * cell], axis=-1)
    free = (_blocked_distance(blocked, cell, centres.reshape(-1, 2)) > radius).reshape(h, w)
    free &= ~blocked
    t = np.linspace(0.0, 1.0, 9)
    src, dst = [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, c0 = np.nonzero(free)
        r1, c1 = r0 + dr, c0 + dc
        ok = (r1 >= 0) & (r1 < h) & (c1 >= 0) & (c1 < w)
        r0, c0, r1, c1 = r0[ok], c0[ok], r1[ok], c1[ok]
        ok = free[r1, c1]
        r0, c0, r1, c1 = r0[ok], c0[ok], r1[ok], c1[ok]
        p0, p1 = centres[r0, c0], centres[r1, c1]
        seg = p0[:, None, :] + t[None, :, None] * (p1 - p0)[:, None, :]
        clear = _blocked_distance(blocked, cell, seg.reshape(-1, 2)).reshape(len(p0), len(t))
        ok = np.all(clear > radius, axis=1)
        src.append(r0[ok] * w + c0[ok])
        dst.append(r1[ok] * w + c1[ok])
    src, dst = np.concatenate(src), np.concatenate(dst)
    adjacency = coo_matrix((np.ones(len(src)), (src, dst)), shape=(h * w, h * w))
    _, label = connected_components(adjacency, directed=False)
    return np.where(free.ravel(), label, -1).reshape(h, w)


@pytest.mark.parametrize("cell_size_m", [3.0, 2.4])
def test_reachability_on_moving_ai_warehouse(shared_dir, cell_size_m):
    """Cell 3.0 m (the maps module's recommendation): one-cell aisles fit the seed vehicle, the
    warehouse is one piece. Cell 2.4 m: aisles are narrower than 2(R + σ), the open areas and
    the aisle crossings fall apart into 191 pieces and most pairs have no path."""
    from planner.maps import load_map, load_scenarios
    from planner.space.ezone import territory

    mdir = shared_dir / "maps/movingai"
    m = load_map(mdir / "warehouse-10-20-10-2-1.map", cell_size_m=cell_size_m)
    terr = territory(m, VEHICLE)
    lines = (mdir / "warehouse-10-20-10-2-1.map").read_text().split("\n")[4:]
    blocked = np.array([[ch not in ".GS" for ch in ln] for ln in lines if ln.strip()])
    exact = VEHICLE.circumradius_m + terr.settings.constant_error_m
    # the territory may be conservative by its outline simplification (<= 5 cm): pairs whose
    # answer differs between the exact and the conservative radius are ambiguous and skipped
    lab_exact = _inflated_components(blocked, cell_size_m, exact)
    lab_safe = _inflated_components(blocked, cell_size_m, exact + 0.06)
    wg = weight_graph(build_skeleton(terr.geometry), VEHICLE)
    h = blocked.shape[0]
    checked = found = skipped = 0
    for q in load_scenarios(mdir / "warehouse-10-20-10-2-1-random-1.scen", cell_size_m=cell_size_m):
        (sc, sr), (gc, gr) = q.start_cell, q.goal_cell
        if min(lab_safe[sr, sc], lab_safe[gr, gc]) < 0:
            continue  # not free after inflation
        same_exact = lab_exact[sr, sc] == lab_exact[gr, gc]
        same_safe = lab_safe[sr, sc] == lab_safe[gr, gc]
        if same_exact != same_safe:
            skipped += 1
            continue
        start, goal = Pose(*q.start_xy_m), Pose(*q.goal_xy_m)
        assert q.start_xy_m[1] == pytest.approx((h - sr - 0.5) * cell_size_m)
        try:
            cands = find_candidates(wg, terr, start, goal, VEHICLE, k=1)
        except NoPath:
            assert not same_safe, f"grid BFS connects {q.start_cell} → {q.goal_cell}"
        else:
            assert same_safe, f"grid BFS does not connect {q.start_cell} → {q.goal_cell}"
            assert len(cands) == 1
            found += 1
        checked += 1
        if checked == 200:
            break
    assert checked == 200
    assert skipped <= 20
    if cell_size_m == 3.0:
        assert found == 200
    else:
        assert 0 < found < 200


def test_route_through_a_node_without_edges():
    # a piece whose skeleton is one node (as for a square room): start and goal on either side of
    # a short wall do not see each other, but both see the node
    geom = shapely.box(0, 0, 6, 6).difference(shapely.box(2.9, 0, 3.1, 1.5))
    g = nx.Graph(sample_spacing_m=0.2)
    g.add_node(0, pos=(3.0, 3.0), clearance_m=1.5, kind="end")
    wg = weight_graph(g, VEHICLE)
    start, goal = Pose(2.5, 0.3), Pose(3.5, 0.3)
    (route,) = find_candidates(wg, geom, start, goal, VEHICLE, k=3)
    expected = 2 * math.hypot(0.5, 2.7)
    assert route.length_m == pytest.approx(expected, rel=1e-9)
    assert shapely.LineString(route.points).covered_by(geom)
    # without the node the pair is in one piece but has no route over the skeleton: the path
    # inside the piece joins them, round the wall's top corners (2.9, 1.5) and (3.1, 1.5)
    (local,) = find_candidates(weight_graph(nx.Graph(), VEHICLE), geom, start, goal, VEHICLE)
    np.testing.assert_allclose(local.points, [(2.5, 0.3), (2.9, 1.5), (3.1, 1.5), (3.5, 0.3)])
    assert local.length_m == pytest.approx(2 * math.hypot(0.4, 1.2) + 0.2, rel=1e-12)
    assert shapely.LineString(local.points).covered_by(geom)


def test_short_arms_of_a_crossing_still_connect():
    # arms shorter than twice the crossing's clearance prune away: the skeleton is the centre,
    # and a route between two arms that do not see each other passes through it
    cross = shapely.union_all([shapely.box(-3, -1.2, 3, 1.2), shapely.box(-1.2, -3, 1.2, 3)])
    g = weight_graph(build_skeleton(cross), VEHICLE)
    assert g.number_of_edges() == 0
    start, goal = Pose(-2.8, 1.0), Pose(1.0, 2.8)
    assert not shapely.LineString([(-2.8, 1.0), (1.0, 2.8)]).covered_by(cross)
    (route, *_) = find_candidates(g, cross, start, goal, VEHICLE)
    assert shapely.LineString(route.points).covered_by(cross)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.floats(1, 26), st.floats(1, 12), st.floats(0.5, 4), st.floats(0.5, 4)),
        max_size=7,
    ),
    st.integers(0, 2**16),
)
def test_connected_pairs_always_get_a_route_inside(boxes, seed):
    geom = shapely.box(0, 0, 30, 16)
    if boxes:
        geom = geom.difference(
            shapely.union_all([shapely.box(x, y, x + w, y + h) for x, y, w, h in boxes])
        )
    wg = weight_graph(build_skeleton(geom), VEHICLE)
    rng = np.random.default_rng(seed)
    for part in shapely.get_parts(geom):
        if part.area < 0.5:
            continue
        xmin, ymin, xmax, ymax = part.bounds
        pts = rng.uniform((xmin, ymin), (xmax, ymax), (400, 2))
        pts = pts[shapely.contains_xy(part, pts[:, 0], pts[:, 1])][:2]
        if len(pts) < 2:
            continue
        cands = find_candidates(wg, geom, Pose(*pts[0]), Pose(*pts[1]), VEHICLE, k=2)
        assert cands
        for c in cands:
            assert shapely.LineString(c.points).covered_by(geom)


def test_line_of_sight_is_best_and_alternatives_still_come():
    geom = shapely.box(0, 0, 20, 10).difference(shapely.box(8, 3, 12, 7))
    wg = weight_graph(build_skeleton(geom), VEHICLE)
    cands = find_candidates(wg, geom, Pose(1, 1), Pose(19, 1.5), VEHICLE, k=3)
    assert len(cands) == 3
    # the straight segment at the top speed is the best: 18.007 m / 3 m/s
    assert cands[0].length_m == pytest.approx(math.hypot(18, 0.5))
    assert cands[0].weight_s == pytest.approx(math.hypot(18, 0.5) / VEHICLE.wheel_speed_max_mps)
    # one alternative passes above the block, one below: where they cross its middle x = 10
    ys = sorted(float(c.points[np.argmin(np.abs(c.points[:, 0] - 10.0)), 1]) for c in cands[1:])
    assert ys[0] < 3.0 < 7.0 < ys[1]


def test_same_path_twice_is_one_candidate():
    # in a square room the route via its centre node lies on the diagonal: a duplicate
    room = shapely.box(0, 0, 6, 6)
    cands = find_candidates(
        weight_graph(build_skeleton(room), VEHICLE), room, Pose(1, 1), Pose(5, 5), VEHICLE
    )
    assert len(cands) == 1


def _rotated_boxes_room(boxes) -> shapely.Geometry:
    geom = shapely.box(0, 0, 16, 10)
    if not boxes:
        return geom
    obstacles = [
        shapely.affinity.rotate(shapely.box(x, y, x + w, y + h), a, use_radians=True)
        for x, y, w, h, a in boxes
    ]
    return geom.difference(shapely.union_all(obstacles))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    boxes=st.lists(
        st.tuples(
            st.floats(0.5, 14),
            st.floats(0.5, 8),
            st.floats(0.1, 3),
            st.floats(0.1, 3),
            st.floats(0.0, math.pi),
        ),
        max_size=8,
    ),
    seed=st.integers(0, 2**16),
    hop=st.floats(0.01, 4.0),
    skeleton=st.booleans(),
)
def test_pairs_in_one_part_always_get_a_route_inside(boxes, seed, hop, skeleton):
    # near pairs (hops along walls, into pockets) and far ones, over the real skeleton and over
    # none at all (so the path inside the part has to join them on its own)
    geom = _rotated_boxes_room(boxes)
    wg = weight_graph(build_skeleton(geom) if skeleton else nx.Graph(), VEHICLE)
    rng = np.random.default_rng(seed)
    for part in shapely.get_parts(geom):
        xmin, ymin, xmax, ymax = part.bounds
        pts = rng.uniform((xmin, ymin), (xmax, ymax), (200, 2))
        pts = pts[shapely.contains_xy(part, pts[:, 0], pts[:, 1])]
        for a, far in zip(pts[:2], pts[2:4] if len(pts) > 3 else pts[:0], strict=False):
            d = rng.normal(size=2)
            near = a + hop * d / np.hypot(*d)
            for b in (near, far):
                if not shapely.contains_xy(part, *b):
                    continue
                if np.hypot(*(b - a)) < 1e-3:
                    # in a sliver of a part two samples can fall within 1 mm: one position,
                    # which the search refuses as such rather than routing it
                    with pytest.raises(QueryError, match="is the start position"):
                        find_candidates(wg, geom, Pose(*a), Pose(*b), VEHICLE, k=2)
                    continue
                cands = find_candidates(wg, geom, Pose(*a), Pose(*b), VEHICLE, k=2)
                assert cands
                for c in cands:
                    np.testing.assert_allclose(c.points[[0, -1]], [a, b], atol=1e-9)
                    assert shapely.LineString(c.points).covered_by(geom)


def test_stored_edge_data_and_turns_are_the_graphs():
    # the index's per-edge arrays are the weighted graph's own, and its turns into each driven
    # edge (end, other) are line_graph's: every transition (z, end) -> (end, other), each with
    # the turn time the skeleton stores at ``end``, in the graph's neighbour order
    terr, wg, _, _ = _example()
    index = routing_index(wg, terr, VEHICLE)
    assert set(index.edge_arrays) == {(min(u, v), max(u, v)) for u, v in wg.edges}
    for (u, v), (xy, cl, tc) in index.edge_arrays.items():
        d = wg.edges[u, v]
        assert xy is d["polyline"] and cl is d["clearance_m"] and tc is d["time_cum_s"]
    lg = line_graph(wg)
    for (end, other), turns in index.arrivals.items():
        into = list(lg.predecessors((end, other)))
        assert [state for state, _ in turns] == into
        for (z, _), turn_s in turns:
            assert turn_s == wg.nodes[end]["turn_time_s"][(min(z, other), max(z, other))]
            assert turn_s == lg.edges[(z, end), (end, other)]["turn_time_s"]
    assert set(index.arrivals) == {(a, b) for u, v in wg.edges for a, b in ((u, v), (v, u))}


def test_stored_target_data_is_what_each_piece_gives():
    # each attachment target's clearance is its GEOS distance to the territory boundary, and
    # its leaving directions are those of the pieces from it to its edge's two ends, measured
    # one piece at a time (the index lays every edge on one arc-length axis instead)
    terr, wg, _, _ = _example()
    index = routing_index(wg, terr, VEHICLE)
    boundary = shapely.boundary(terr.geometry)
    np.testing.assert_allclose(
        index.point_clearance, shapely.distance(boundary, shapely.points(index.points)), atol=1e-9
    )
    for row, (u, v, j) in enumerate(index.refs.tolist()):
        xy, cl = wg.edges[u, v]["polyline"], wg.edges[u, v]["clearance_m"]
        look = max(float(cl[j]), 0.3)
        for side, piece in enumerate((xy[: j + 1][::-1], xy[j:])):
            s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(piece, axis=0).T))]
            at = min(look, s[-1])
            p = np.array([np.interp(at, s, piece[:, 0]), np.interp(at, s, piece[:, 1])])
            np.testing.assert_allclose(index.leave[row, side], p - piece[0], atol=1e-9)


_POLYLINE = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=12).map(
    lambda p: np.array(p, dtype=float)
)


@settings(max_examples=200, deadline=None)
@given(a=_POLYLINE, b=_POLYLINE, delta=st.floats(-0.04, 0.04), shift=st.floats(-0.5, 0.5))
def test_separation_test_agrees_with_geos_hausdorff(a, b, delta, shift):
    # the sampled test proves or refutes what GEOS's discrete Hausdorff distance h says about
    # the two routes (b shifted, so that near-copies and far ones both occur), at thresholds
    # within a sampling step of h, where the samples alone cannot tell
    b = b + shift
    # a polyline whose points all coincide is that point
    shape = [
        shapely.LineString(p) if len(np.unique(p, axis=0)) > 1 else shapely.Point(p[0])
        for p in (a, b)
    ]
    # GEOS sets floating-point flags on zero-length segments (numpy reports them as warnings);
    # its distance is used only where it is finite
    with np.errstate(divide="ignore", invalid="ignore"):
        h = float(shapely.hausdorff_distance(*shape))
    assume(math.isfinite(h))
    apart = max(h + delta, 0.0)
    if abs(h - apart) > 1e-9:
        assert _separated(a, b, apart) == (h > apart)
        assert _separated(b, a, apart) == (h > apart)


def _reference_search(n: int, rows: list[list[tuple[int, float]]], source: int, target: int):
    """Dijkstra with a heap of (distance, state) tuples, stopping when ``target`` is settled:
    each state's predecessor (or None when unreached), the rule ``_shortest_kernel`` states."""
    dist, pred, done, heap = {source: 0.0}, {}, set(), [(0.0, source)]
    while heap:
        d, a = heapq.heappop(heap)
        if a in done:
            continue
        if a == target:
            return pred
        done.add(a)
        for b, w in rows[a]:
            if d + w < dist.get(b, math.inf):
                dist[b], pred[b] = d + w, a
                heapq.heappush(heap, (d + w, b))
    return None


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 40),
    density=st.floats(0.5, 4.0),
    seed=st.integers(0, 2**32 - 1),
    ties=st.booleans(),
)
def test_shortest_kernel_finds_scipys_shortest_distances(n, density, seed, ties):
    # parallel transitions and self-loops included, split at random between the index's rows
    # (states below n_a only) and an overlay's: the path it returns has scipy's distance on
    # the merged graph, it finds one exactly when scipy's search reaches the target, and with
    # small integer weights (many ties) it keeps the path a (distance, state) tuple heap finds
    rng = np.random.default_rng(seed)
    e = int(density * n)
    src = np.sort(rng.integers(0, n, e))
    dst = rng.integers(0, n, e)
    if ties:
        w = rng.integers(1, 4, e).astype(float)
    else:
        w = rng.choice([0.5, 1.0, 1.5], e) * rng.uniform(0.5, 1.5, e)
    n_a = int(rng.integers(1, n + 1))
    in_a = (src < n_a) & (rng.random(e) < 0.5)
    csr = []
    for part, size in ((in_a, n_a), (~in_a, n)):
        csr.append((np.searchsorted(src[part], np.arange(size + 1)), dst[part], w[part]))
    merged = [[] for _ in range(n)]
    for part in (in_a, ~in_a):  # a state's index transitions before its overlay ones
        for a, b, x in zip(src[part], dst[part], w[part], strict=True):
            merged[int(a)].append((int(b), float(x)))
    order = np.lexsort((~in_a, src))
    truth = dijkstra(
        csr_matrix((w[order], dst[order], np.searchsorted(src, np.arange(n + 1))), shape=(n, n)),
        indices=0,
        min_only=True,
    )
    target = n - 1
    for kernel in (_shortest_kernel, python_twin(_shortest_kernel)):
        work = (np.empty(n), np.empty(n, dtype=np.int64), np.empty(e + 1))
        work += (np.empty(e + 1, dtype=np.int64),)
        found = kernel(*csr[0], *csr[1], 0, target, *work)
        assert found == bool(np.isfinite(truth[target]))
        reference = _reference_search(n, merged, 0, target)
        assert (reference is not None) == found
        if not found:
            continue
        pred = work[1]
        path = [target]
        while path[-1] != 0:
            assert pred[path[-1]] == reference[path[-1]]
            path.append(int(pred[path[-1]]))
        cost = 0.0
        for a, b in zip(path[::-1][:-1], path[::-1][1:], strict=True):
            cost += min(x for y, x in merged[a] if y == b)
        assert cost == pytest.approx(truth[target], rel=1e-12)


def test_overlay_arrays_number_and_order_transitions_as_documented():
    # a query's overlay on the index's transitions: new states and corridors numbered after
    # the base's in order of first appearance (source, then next state, then corridor, per
    # transition), each source's transitions in the order given, rows by source id, and every
    # (source, next) pair's (weight, corridor id) options, base or overlay
    terr, wg, _, _ = _example()
    base = routing_index(wg, terr, VEHICLE).line_arrays
    old = [base.state(i) for i in range(base.n_states)]
    items = [
        ("S", [(("start", 0), 1.0, None), (("start", 1), 2.0, None)]),
        (("start", 1), [(old[3], 0.5, (0, 1)), (("goal", 0, 2), 0.25, (0, 1))]),
        (old[1], [(("goal", 0, 2), 3.0, (7, 9)), ("G", 4.0, "new")]),
        (("start", 0), [("G", 0.75, None), (old[1], 1.5, (0, 1)), ("G", 0.5, None)]),
        (("goal", 0, 2), []),  # no transitions: not numbered
    ]
    over = candidates_module._LineArrays.of(items, base)
    assert over.states == ["S", ("start", 0), ("start", 1), ("goal", 0, 2), "G"]
    assert [over.state_id(x) for x in over.states] == list(range(base.n_states, base.n_states + 5))
    assert over.state_id(old[3]) == 3 and over.state_id("nowhere") == -1
    assert over.corridors == [(7, 9), "new"]
    assert over.corridor(None) == 0 and over.corridor("new") == base.n_corridors + 1
    rows = sorted(
        ((over.state_id(a), i, over.state_id(b), w, over.corridor(c))
         for i, (a, lst) in enumerate(items) for b, w, c in lst),
        key=lambda r: (r[0], r[1]),
    )  # fmt: skip
    assert over.dst.tolist() == [r[2] for r in rows]
    assert over.weight_s.tolist() == [r[3] for r in rows]
    assert over.corridor_id.tolist() == [r[4] for r in rows]
    counts = np.bincount([r[0] for r in rows], minlength=over.n_states)
    assert over.indptr.tolist() == [0, *np.cumsum(counts).tolist()]
    g = over.state_id("G")
    assert over.options(over.state_id(("start", 0)), g) == [(0.75, 0), (0.5, 0)]
    a, b = base.state_id(old[0]), int(base.dst[base.indptr[base.state_id(old[0])]])
    assert over.options(a, b) == base.options(a, b) != []


def test_compiled_search_gives_its_python_twins_candidates(monkeypatch):
    # the query's search compiled and run in the interpreter: the same routes
    terr, wg, start, goal = _example()
    index = routing_index(wg, terr, VEHICLE)
    found = [find_candidates(index, terr, start, goal, VEHICLE, k=5)]
    monkeypatch.setattr(candidates_module, "_shortest_kernel", python_twin(_shortest_kernel))
    found.append(find_candidates(index, terr, start, goal, VEHICLE, k=5))
    assert len(found[0]) == len(found[1]) >= 2
    for a, b in zip(*found, strict=True):
        assert a.weight_s == b.weight_s
        np.testing.assert_array_equal(a.points, b.points)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_attachments_are_the_first_visible_target_of_each_edge(seed):
    # the search tests only the targets its answer can depend on, both poses and the straight
    # segment between them in one batch; testing every one of a pose's 64 nearest targets on
    # its own (``_visible``) and taking each edge's first visible one, on the first n_attach
    # edges, gives the same attachments, and ``_visible`` says the same of the straight segment
    geom = _random_room(seed)
    index = routing_index(build_skeleton(geom, sample_spacing_m=0.1), geom, VEHICLE)
    bindex = geometry_boundary_index(index.geometry)
    rng = np.random.default_rng(seed)
    pts = rng.uniform((0.0, 0.0), (30.0, 16.0), (400, 2))
    pts = pts[shapely.contains_xy(geom, pts[:, 0], pts[:, 1])][:40].reshape(-1, 2, 2)
    for n_attach in (1, 4):
        for poses in pts:
            clear = exact_boundary_distance(bindex, poses)
            found, direct = candidates_module._attachments(index, poses, clear, n_attach, 0.1)
            for pose, atts in zip(poses, found, strict=True):
                truth: dict = {}
                k = 64  # more only if none of them is visible
                while not truth and k < 4 * len(index.points):
                    _, idx = index.tree.query(pose, k=min(k, len(index.points)))
                    vis = candidates_module._visible(index, pose, index.points[idx])
                    for i in idx[vis]:
                        edge = tuple(index.refs[i, :2].tolist())
                        if edge not in truth and len(truth) < n_attach:
                            truth[edge] = int(i)
                    k *= 4
                assert {(a.u, a.v): a.row for a in atts} == truth
                assert [a.distance_m for a in atts] == sorted(a.distance_m for a in atts)
            assert direct == bool(candidates_module._visible(index, *poses[:1], poses[1:], 0.1)[0])


def _graph_with_a_loop(loop: bool) -> tuple[nx.Graph, shapely.Polygon]:
    # a corridor 0 – 1 – 2 along y = 5 and, if asked, a round loop 1 – 1 above node 1
    geom = shapely.box(0, 0, 20, 10)
    index = geometry_boundary_index(geom)
    g = nx.Graph()
    for n, p in enumerate([(2.0, 5.0), (10.0, 5.0), (18.0, 5.0)]):
        c = float(exact_boundary_distance(index, np.array([p]))[0])
        g.add_node(n, pos=p, clearance_m=c, kind="junction")
    t = np.linspace(0, 2 * np.pi, 13)
    lines = {
        (0, 1): np.column_stack([np.linspace(2, 10, 5), np.full(5, 5.0)]),
        (1, 2): np.column_stack([np.linspace(10, 18, 5), np.full(5, 5.0)]),
    }
    if loop:
        lines[(1, 1)] = np.column_stack([10 + 2 * np.sin(t), 7 - 2 * np.cos(t)])
    for (u, v), xy in lines.items():
        c = exact_boundary_distance(index, xy)
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
        g.add_edge(
            u, v, polyline=xy, clearance_m=c, length_m=length, min_clearance_m=float(c.min())
        )
    return weight_graph(g, VEHICLE), geom


def test_a_self_loop_neither_breaks_the_index_nor_changes_routes_past_it():
    # review finding: the index priced turns into the loop, a turn weight_graph never stores
    wg, geom = _graph_with_a_loop(loop=True)
    index = routing_index(wg, geom, VEHICLE)
    assert index.arrivals[(1, 1)] == ()
    plain, _ = _graph_with_a_loop(loop=False)
    start, goal = Pose(3, 5), Pose(17, 5)
    (with_loop,) = find_candidates(index, geom, start, goal, VEHICLE, k=1, n_attach=1)
    (without,) = find_candidates(plain, geom, start, goal, VEHICLE, k=1, n_attach=1)
    assert with_loop.weight_s == without.weight_s
    np.testing.assert_array_equal(with_loop.points, without.points)
    # start and goal both nearest the loop (they failed before the index too): routes inside
    # the room from the start to the goal
    start, goal = Pose(11.7, 8), Pose(8.3, 8)
    routes = find_candidates(index, geom, start, goal, VEHICLE, k=3, n_attach=3)
    assert routes
    for r in routes:
        np.testing.assert_array_equal(r.points[[0, -1]], [(11.7, 8), (8.3, 8)])
        assert shapely.LineString(r.points).covered_by(geom)
