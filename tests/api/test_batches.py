"""Batches over HTTP: creation from each query source, progress, paged and NDJSON results,
cancellation, bad requests; the same batch on a Dask LocalCluster gives the local pool's results.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from tests.api.conftest import make_client, square_map
from tests.api.test_app import assert_problem

QUERIES = [
    {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 1.0}},
    {"start": {"x": 3, "y": 17, "yaw": 0}, "goal": {"x": 17, "y": 3, "yaw": 0}},
    # Inside the pillar: an invalid query is a result of the batch, not a failure.
    {"start": {"x": 10, "y": 10, "yaw": 0}, "goal": {"x": 17, "y": 3, "yaw": 0}},
]


def wait_done(client, batch_id: str, timeout_s: float = 180.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = client.get(f"/v1/batches/{batch_id}").json()
        if status["status"] in ("done", "cancelled", "failed"):
            return status
        time.sleep(0.1)
    raise AssertionError(f"batch still {status['status']} after {timeout_s} s")


def results_by_seq(client, batch_id: str) -> dict[int, dict]:
    page = client.get(f"/v1/batches/{batch_id}/results", params={"limit": 1000}).json()
    return {item["seq"]: item for item in page["items"]}


@pytest.fixture
def hall(client) -> str:
    return client.post("/v1/maps", json=square_map()).json()["id"]


def test_explicit_batch_runs_to_done(client, hall) -> None:
    r = client.post("/v1/batches", json={"maps": [hall], "queries": QUERIES})
    assert r.status_code == 202, r.text
    batch_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/batches/{batch_id}"
    assert r.json()["counts"]["total"] == 3
    status = wait_done(client, batch_id)
    assert status["status"] == "done" and status["progress"] == 1.0
    assert status["counts"] == {"total": 3, "pending": 0, "done": 3, "failed": 0}
    items = results_by_seq(client, batch_id)
    assert [items[i]["query"]["start"] for i in range(3)] == [q["start"] for q in QUERIES]
    assert items[2]["result"]["status"] == "invalid_query"
    agg = status["aggregates"][hall]
    assert agg["n_queries"] == 3
    assert agg["status_counts"].get("invalid_query") == 1
    n_ok = sum(items[i]["result"]["status"] == "ok" for i in range(3))
    assert agg["success_rate"] == pytest.approx(n_ok / 3)
    # Paging: two pages of one and two items, in order, with next_offset linking them.
    p1 = client.get(f"/v1/batches/{batch_id}/results", params={"limit": 1}).json()
    assert [i["seq"] for i in p1["items"]] == [0] and p1["next_offset"] == 1
    p2 = client.get(f"/v1/batches/{batch_id}/results", params={"offset": 1, "limit": 5}).json()
    assert [i["seq"] for i in p2["items"]] == [1, 2] and p2["next_offset"] is None
    # Keyset cursor: after seq 0, the rest; a full page points on, the last page ends.
    c1 = client.get(f"/v1/batches/{batch_id}/results", params={"after": 0, "limit": 1}).json()
    assert [i["seq"] for i in c1["items"]] == [1] and c1["next_after"] == 1
    c2 = client.get(f"/v1/batches/{batch_id}/results", params={"after": 1, "limit": 5}).json()
    assert [i["seq"] for i in c2["items"]] == [2] and c2["next_after"] is None
    # NDJSON: one JSON document per line, the same items.
    r = client.get(f"/v1/batches/{batch_id}/results", headers={"Accept": "application/x-ndjson"})
    assert r.headers["content-type"].startswith("application/x-ndjson")
    lines = [json.loads(ln) for ln in r.text.splitlines() if ln]
    assert [ln["seq"] for ln in lines] == [0, 1, 2]
    assert lines[0]["result"] == items[0]["result"]


def test_random_batch_queries_lie_in_territory(client, hall) -> None:
    import shapely.geometry

    r = client.post("/v1/batches", json={"maps": [hall], "random": {"n": 3, "seed": 5}})
    assert r.status_code == 202, r.text
    batch_id = r.json()["id"]
    wait_done(client, batch_id)
    territory = client.get(f"/v1/maps/{hall}/territory").json()
    geom = next(
        shapely.geometry.shape(f["geometry"])
        for f in territory["features"]
        if f["properties"]["role"] == "territory"
    )
    items = results_by_seq(client, batch_id)
    assert len(items) == 3
    for item in items.values():
        for end in ("start", "goal"):
            p = item["query"][end]
            assert geom.contains(shapely.geometry.Point(p["x"], p["y"]))
        assert item["result"]["status"] != "invalid_query"


def test_scenario_batch(client) -> None:
    # A 10 × 6 cell Moving AI map, all free, at 3 m a cell: a 30 m × 18 m hall.
    grid = "type octile\nheight 6\nwidth 10\nmap\n" + "..........\n" * 6
    up = client.post(
        "/v1/maps", files={"file": ("hall.map", grid.encode())}, data={"cell_size_m": "3"}
    )
    assert up.status_code == 201, up.text
    scen = "version 1\n0\thall.map\t10\t6\t1\t1\t8\t4\t7.5\n0\thall.map\t10\t6\t8\t1\t1\t4\t7.5\n"
    body = {"maps": [up.json()["id"]], "scenario": {"text": scen, "cell_size_m": 3.0}}
    r = client.post("/v1/batches", json=body)
    assert r.status_code == 202, r.text
    assert r.json()["counts"]["total"] == 2
    status = wait_done(client, r.json()["id"])
    assert status["status"] == "done"
    items = results_by_seq(client, r.json()["id"])
    # Cell (column c, row r), row 0 at the top, is the point ((c + ½)·3, (6 − r − ½)·3) m.
    assert items[0]["query"]["start"] == {"x": 4.5, "y": 13.5, "yaw": 0.0}
    assert items[0]["query"]["goal"] == {"x": 25.5, "y": 4.5, "yaw": 0.0}
    assert items[1]["query"]["start"] == {"x": 25.5, "y": 13.5, "yaw": 0.0}
    assert all(items[i]["result"]["status"] == "ok" for i in (0, 1))


def test_cancel_keeps_finished_items(client, hall) -> None:
    r = client.post("/v1/batches", json={"maps": [hall], "queries": QUERIES * 4})
    batch_id = r.json()["id"]
    c = client.delete(f"/v1/batches/{batch_id}")
    assert c.status_code == 200 and c.json()["status"] == "cancelled"
    time.sleep(1.0)
    status = client.get(f"/v1/batches/{batch_id}").json()
    # Cancelled is final: the runner must not finish it as "done" afterwards.
    assert status["status"] == "cancelled"
    assert (
        status["counts"]["done"] + status["counts"]["pending"] + status["counts"]["failed"]
        == len(QUERIES) * 4
    )
    assert_problem(client.delete("/v1/batches/unknown"), 404)


@pytest.mark.parametrize(
    "body, status",
    [
        ({"maps": ["nope"], "queries": QUERIES}, 404),
        ({"maps": ["{hall}"]}, 422),  # no query source
        ({"maps": ["{hall}"], "queries": QUERIES, "random": {"n": 2}}, 422),  # two sources
        ({"maps": ["{hall}"], "random": {"n": 0}}, 422),
        ({"maps": ["{hall}"], "queries": QUERIES, "options": {"no_such_option": 1}}, 422),
        ({"maps": ["{hall}"], "queries": [{"start": {"x": "NaN", "y": 0}, "goal": {}}]}, 422),
        ({"maps": ["{hall}"], "scenario": {"text": "garbage", "cell_size_m": 3}}, 422),
        ({"maps": ["{hall}"], "queries": QUERIES, "extra": True}, 422),
    ],
)
def test_bad_batches(client, hall, body, status) -> None:
    raw = json.dumps(body).replace("{hall}", hall)
    r = client.post("/v1/batches", content=raw, headers={"content-type": "application/json"})
    assert_problem(r, status)


def test_batch_size_limit(tmp_path: Path) -> None:
    with make_client(tmp_path, max_batch_queries=5) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        body = assert_problem(
            c.post("/v1/batches", json={"maps": [hall], "queries": QUERIES * 2}), 422
        )
        assert "OMNIPLAN_MAX_BATCH_QUERIES" in body["detail"]


@pytest.mark.slow
def test_dask_cluster_matches_local_pool(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")

    def run(**settings) -> dict[int, dict]:
        with make_client(tmp_path / str(len(settings)), warm_up=False, **settings) as c:
            hall = c.post("/v1/maps", json=square_map()).json()["id"]
            batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": QUERIES}).json()["id"]
            assert wait_done(c, batch_id)["status"] == "done"
            return results_by_seq(c, batch_id)

    local = run(workers=1)  # a real local process pool
    # One in-process worker, but over TCP on loopback: tasks and results are serialised as on a
    # real cluster.
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        on_dask = run(workers=1, dask_address=cluster.scheduler_address)
        # The work really went through the cluster's scheduler, and the map's prepared payload
        # and JSON went to the workers once (scattered: keys named after their types), not
        # inside every item's task.
        prefixes = cluster.scheduler.task_prefixes
        assert "plan_task" in prefixes and {"bytes", "dict"} <= set(prefixes), set(prefixes)
    assert local.keys() == on_dask.keys()
    for seq in local:
        a, b = local[seq]["result"], on_dask[seq]["result"]
        assert a["status"] == b["status"]
        if a["status"] == "ok":
            assert a["duration_s"] == pytest.approx(b["duration_s"], rel=1e-9)
            assert a["min_vertical_force_n"] == pytest.approx(b["min_vertical_force_n"], rel=1e-9)


def edge_times(fc: dict) -> dict:
    """``{(u, v): time_s}`` of a graph GeoJSON's skeleton edges."""
    return {
        (f["properties"]["u"], f["properties"]["v"]): f["properties"]["time_s"]
        for f in fc["features"]
        if f["properties"]["role"] == "skeleton_edge"
    }


@pytest.mark.slow
def test_graph_qualification_updates_weights(client, hall) -> None:
    before = client.get(f"/v1/maps/{hall}/graph").json()
    assert client.get(f"/v1/maps/{hall}").json()["qualification"] is None
    q = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 1.0}}
    plan_before = client.post(f"/v1/maps/{hall}/plans", json=q).json()
    assert_problem(
        client.post("/v1/batches", json={"maps": [hall], "kind": "qualify", "queries": QUERIES}),
        422,
    )
    r = client.post("/v1/batches", json={"maps": [hall], "kind": "qualify"})
    assert r.status_code == 202, r.text
    n_edges = sum(f["properties"]["role"] == "skeleton_edge" for f in before["features"])
    total = r.json()["counts"]["total"]
    assert total >= n_edges  # one item per edge plus one per junction turn
    status = wait_done(client, r.json()["id"], timeout_s=600)
    assert status["status"] == "done"
    agg = status["aggregates"][hall]
    assert agg["n_items"] == total and agg["n_passed"] + agg["n_unsafe"] + agg["n_failed"] == total
    items = results_by_seq(client, r.json()["id"])
    for item in items.values():
        res = item["result"]
        if res["passed"] and res["safe_speed_mps"] is not None:
            # Qualified: the verified run is never faster than the quasi-static lower bound.
            assert res["verified_s"] >= res["lower_bound_s"] - 1e-9
    info = client.get(f"/v1/maps/{hall}").json()
    assert info["qualification"]["version"] == 1
    after = client.get(f"/v1/maps/{hall}/graph").json()
    t0, t1 = edge_times(before), edge_times(after)
    assert t0.keys() == t1.keys()
    assert all(t1[e] >= t0[e] - 1e-9 for e in t0)
    assert any(t1[e] > t0[e] for e in t0)
    # Later plans route on the dynamic weights: the chosen route's weight can only grow.
    plan_after = client.post(f"/v1/maps/{hall}/plans", json=q).json()
    assert plan_after["status"] == plan_before["status"]

    def chosen_weight(plan):
        return next(c["route_weight_s"] for c in plan["candidates"] if c["chosen"])

    if plan_before["status"] == "ok":
        assert chosen_weight(plan_after) >= chosen_weight(plan_before) - 1e-9


@pytest.mark.slow
def test_batch_survives_a_killed_worker(tmp_path: Path) -> None:
    import os
    import signal

    with make_client(tmp_path, workers=1) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        queries = QUERIES[:2] * 4
        batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": queries}).json()["id"]
        runner = c.app.state.service.batches
        deadline = time.monotonic() + 120
        while c.get(f"/v1/batches/{batch_id}").json()["counts"]["done"] < 1:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        pids = list(runner._executor._processes)
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        before = c.get(f"/v1/batches/{batch_id}").json()
        assert pids and before["counts"]["pending"] > 0, "killed too late to test anything"
        status = wait_done(c, batch_id)
        # The pool is rebuilt and the items still pending are run again: nothing lost.
        assert status["status"] == "done"
        assert status["counts"] == {"total": 8, "pending": 0, "done": 8, "failed": 0}
        assert sorted(results_by_seq(c, batch_id)) == list(range(8))


def test_cli_batch_json(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from api.cli import app

    path = tmp_path / "hall.geojson"
    path.write_text(json.dumps(square_map()))
    r = CliRunner().invoke(app, ["batch", str(path), "--random", "2", "--workers", "0", "--json"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.stdout.strip().splitlines()[-1])
    results = report["results"]["hall"]
    assert len(results) == 2
    agg = report["aggregates"]["hall"]
    assert agg["n_queries"] == 2
    assert agg["success_rate"] == pytest.approx(sum(x["status"] == "ok" for x in results) / 2)
    bad = CliRunner().invoke(app, ["batch", str(tmp_path / "missing.json")])
    assert bad.exit_code != 0


def test_example_map_stored_once(tmp_path: Path) -> None:
    for _ in range(2):  # a restart on the same data directory must not add a second copy
        with make_client(tmp_path, load_example=True) as c:
            listing = c.get("/v1/maps").json()
            assert listing["total"] == 1
            assert listing["items"][0]["name"] == "example-warehouse"
