"""planner.batch: query sources, aggregation, and the executor-agnostic batch run."""

from __future__ import annotations

import math
import pickle
from concurrent.futures import Executor, Future
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.batch import (
    BatchQuery,
    aggregate,
    candidate_rejection,
    random_queries,
    run_batch,
    scenario_queries,
)
from planner.types import Pose

# Two rooms not connected to each other, the first with a pillar (a hole).
ROOM_A = shapely.Polygon(
    [(0, 0), (10, 0), (10, 6), (0, 6)], holes=[[(4, 2), (6, 2), (6, 4), (4, 4)]]
)
ROOM_B = shapely.box(20, 0, 23, 3)
TERRITORY = shapely.MultiPolygon([ROOM_A, ROOM_B])


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    sep=st.sampled_from([0.0, 1.0, 3.0]),
)
def test_random_queries_are_valid_and_reproducible(seed: int, n: int, sep: float) -> None:
    qs = random_queries(TERRITORY, n, seed, min_separation_m=sep)
    assert len(qs) == n
    assert qs == random_queries(TERRITORY, n, seed, min_separation_m=sep)
    xy = np.array([[q.start.x_m, q.start.y_m, q.goal.x_m, q.goal.y_m] for q in qs])
    assert shapely.contains_xy(TERRITORY, xy[:, 0], xy[:, 1]).all()
    assert shapely.contains_xy(TERRITORY, xy[:, 2], xy[:, 3]).all()
    # Start and goal share a component: both in room A or both in room B.
    in_a_start = shapely.contains_xy(ROOM_A, xy[:, 0], xy[:, 1])
    in_a_goal = shapely.contains_xy(ROOM_A, xy[:, 2], xy[:, 3])
    assert (in_a_start == in_a_goal).all()
    assert (np.hypot(xy[:, 0] - xy[:, 2], xy[:, 1] - xy[:, 3]) >= sep).all()
    assert all(-math.pi <= q.start.yaw_rad < math.pi for q in qs)


def test_random_queries_cover_components_by_area() -> None:
    qs = random_queries(TERRITORY, 2000, seed=7)
    in_b = np.mean([shapely.contains_xy(ROOM_B, q.start.x_m, q.start.y_m) for q in qs])
    expected = ROOM_B.area / TERRITORY.area  # 9 / 65
    assert abs(in_b - expected) < 0.03


def test_random_queries_refuse_impossible_requests() -> None:
    with pytest.raises(ValueError, match="no useful territory"):
        random_queries(shapely.Polygon(), 3, 0)
    with pytest.raises(ValueError, match="valid random pairs"):
        random_queries(shapely.box(0, 0, 1, 1), 3, 0, min_separation_m=5.0, max_draws=2000)


def test_scenario_queries_land_on_free_cells(shared_dir: Path) -> None:
    from planner.maps import load_map, load_scenarios

    mai = shared_dir / "maps" / "movingai"
    cell = 3.0
    m = load_map(mai / "warehouse-10-20-10-2-1.map", cell_size_m=cell)
    rows = load_scenarios(mai / "warehouse-10-20-10-2-1-random-1.scen", cell_size_m=cell)
    qs = scenario_queries(rows, limit=200)
    assert len(qs) == 200
    # Independent truth: the raw grid character under each scenario cell is passable, and the
    # converted point lies in the loaded map's free space.
    grid = (mai / "warehouse-10-20-10-2-1.map").read_text().splitlines()
    start = next(i for i, ln in enumerate(grid) if ln.strip() == "map") + 1
    cells = grid[start:]
    obstacles = shapely.union_all(list(m.obstacles)) if m.obstacles else shapely.Polygon()
    for row, q in zip(rows[:200], qs, strict=True):
        for (col, r), pose in ((row.start_cell, q.start), (row.goal_cell, q.goal)):
            assert cells[r][col] == "."
            assert shapely.contains_xy(m.boundary, pose.x_m, pose.y_m)
            assert not shapely.contains_xy(obstacles, pose.x_m, pose.y_m)


def _result(status: str, duration: float | None = None, fz: float | None = None, cands=()):
    out = {"status": status, "candidates": list(cands)}
    if duration is not None:
        out["duration_s"] = duration
        out["min_vertical_force_n"] = fz
    return out


def test_aggregate_matches_hand_computation() -> None:
    results = [
        _result("ok", 10.0, 300.0, [{"chosen": True}, {"rejected_reason": "slower"}]),
        _result("ok", 20.0, 250.0, [{"rejected_reason": "rollover"}]),
        _result("ok", 30.0, 400.0),
        _result("no_path"),
        _result("invalid_query"),
    ]
    agg = aggregate(results, f_safe_n=78.48)
    assert agg.n_queries == 5 and agg.n_ok == 3
    assert agg.success_rate == pytest.approx(0.6)
    assert agg.status_counts == {"invalid_query": 1, "no_path": 1, "ok": 3}
    assert agg.mean_duration_s == pytest.approx(20.0)
    # numpy's linear percentile of (10, 20, 30): p50 = 20, p90 = 28, p95 = 29.
    assert agg.duration_percentiles_s == pytest.approx({"p50": 20.0, "p90": 28.0, "p95": 29.0})
    assert agg.min_vertical_force_n == pytest.approx(250.0)
    assert agg.min_fz_margin_n == pytest.approx(250.0 - 78.48)
    assert agg.rejected_by_reason == {"rollover": 1, "slower": 1}
    d = agg.to_dict()
    assert d["success_rate"] == pytest.approx(0.6)


def test_aggregate_of_nothing_successful() -> None:
    agg = aggregate([_result("no_path"), _result("no_safe_speed")], f_safe_n=50.0)
    assert agg.success_rate == 0.0
    assert agg.mean_duration_s is None and agg.min_fz_margin_n is None
    assert agg.duration_percentiles_s == {}
    assert aggregate([], 50.0).n_queries == 0


def test_candidate_rejection_ignores_winners() -> None:
    assert candidate_rejection({"chosen": True, "rejected_reason": "x"}) is None
    assert candidate_rejection({"status": "chosen"}) is None
    assert candidate_rejection({"status": "pruned", "rejected_reason": "long text"}) == "pruned"
    assert candidate_rejection({"rejected_reason": "tip_over"}) == "tip_over"
    assert candidate_rejection({}) is None


def _query_from_dict(obj: dict) -> BatchQuery:
    """A ``BatchQuery`` read back from ``to_dict``'s JSON form (what a client of the batch rows
    reads)."""
    s, g = obj["start"], obj["goal"]
    bucket, optimal = obj.get("bucket"), obj.get("optimal_length_m")
    return BatchQuery(
        Pose(float(s["x"]), float(s["y"]), float(s.get("yaw", 0.0))),
        Pose(float(g["x"]), float(g["y"]), float(g.get("yaw", 0.0))),
        str(obj.get("label", "")),
        None if bucket is None else int(bucket),
        None if optimal is None else float(optimal),
    )


def test_batch_query_dict_round_trip() -> None:
    q = BatchQuery(Pose(1.5, -2.0, 0.25), Pose(3.0, 4.0, -1.0), label="q")
    assert _query_from_dict(q.to_dict()) == q


@pytest.fixture(scope="module")
def hall_prepared():
    from planner.maps import Map
    from planner.pipeline import prepare_map

    hall = Map(
        boundary=shapely.box(0, 0, 20, 12),
        obstacles=(shapely.box(9, 5, 11, 7),),
        name="hall",
    )
    return prepare_map(hall)


@pytest.mark.slow
def test_run_batch_same_through_an_executor(hall_prepared) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from planner.pipeline import PlanOptions

    qs = [
        BatchQuery(Pose(3, 3, 0), Pose(17, 9, 0)),
        BatchQuery(Pose(3, 9, 0), Pose(17, 3, 1.0)),
        BatchQuery(Pose(10, 6, 0), Pose(17, 3, 0)),  # start inside the pillar
    ]
    options = PlanOptions(k=2)
    seen: list[tuple[str, int]] = []
    inline = run_batch({"h": hall_prepared}, {"h": qs}, options, 78.48)
    with ThreadPoolExecutor(2) as ex:
        pooled = run_batch(
            {"h": hall_prepared},
            {"h": qs},
            options,
            78.48,
            executor=ex,
            on_result=lambda key, i, _r: seen.append((key, i)),
        )
    assert sorted(seen) == [("h", 0), ("h", 1), ("h", 2)]
    a, b = inline.results["h"], pooled.results["h"]
    assert [r["status"] for r in a] == [r["status"] for r in b]
    assert a[2]["status"] == "invalid_query" and a[2]["reason"] == "in_obstacle"
    for ra, rb in zip(a, b, strict=True):
        if ra["status"] == "ok":
            assert ra["duration_s"] == pytest.approx(rb["duration_s"], rel=1e-12)
    assert pooled.aggregates["h"] == aggregate(b, 78.48)
    with pytest.raises(ValueError, match="not prepared"):
        run_batch({}, {"x": qs}, options, 78.48)


class _PicklingExecutor(Executor):
    """Runs tasks here, but hands them their arguments as a process pool would: pickled and
    unpickled, each task a fresh copy. Records what each task received."""

    def __init__(self) -> None:
        self.received: list[object] = []

    def submit(self, fn, /, *args, **kwargs) -> Future:
        args = pickle.loads(pickle.dumps(args))
        self.received.append(args[0])
        fut: Future = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut


@pytest.mark.slow
def test_run_batch_ships_each_map_once_per_process(hall_prepared) -> None:
    from planner.batch import SharedMap
    from planner.pipeline import PlanOptions

    qs = [
        BatchQuery(Pose(3, 3, 0), Pose(5, 9, 0)),  # the shortest: runs last
        BatchQuery(Pose(3, 9, 0), Pose(17, 3, 1.0)),
        BatchQuery(Pose(10, 6, 0), Pose(17, 3, 0)),  # start inside the pillar
    ]
    options = PlanOptions(k=2)
    ex = _PicklingExecutor()
    order: list[int] = []
    shipped = run_batch(
        {"h": hall_prepared}, {"h": qs}, options, 78.48, ex, lambda _k, i, _r: order.append(i)
    )
    inline = run_batch({"h": hall_prepared}, {"h": qs}, options, 78.48)
    # the tasks got one payload (the same token), and in this process one unpickled map
    assert all(isinstance(s, SharedMap) for s in ex.received)
    assert len({s.token for s in ex.received}) == 1
    maps = {id(s.get()) for s in ex.received}
    assert len(maps) == 1 and maps != {id(hall_prepared)}
    # longest straight-line query first, results still in query order and equal to inline
    assert order == [1, 2, 0]
    for a, b in zip(inline.results["h"], shipped.results["h"], strict=True):
        assert a["status"] == b["status"] and a.get("duration_s") == b.get("duration_s")
