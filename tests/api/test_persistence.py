"""Data survive kill -9: a real uvicorn subprocess, SIGKILLed and restarted on the same database.

Each test runs on SQLite (the data directory's file) and on PostgreSQL (``database`` fixture).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import pytest

from tests.api.conftest import square_map
from tests.api.databases import Database
from tests.api.server import Server

pytestmark = pytest.mark.slow


def _wait_batch(
    client, batch_id: str, until, timeout_s: float = 90.0, server: Server | None = None
) -> dict:
    """Poll the batch until ``until(status)``; fail at once when it settles otherwise.

    A batch with no pending item will not change any more: waiting the whole timeout for it
    only hides the failure (the item errors and the server log's tail are put in the message).
    """
    deadline = time.monotonic() + timeout_s
    status: dict = {}
    while time.monotonic() < deadline:
        status = client.get(f"/v1/batches/{batch_id}").json()
        if until(status):
            return status
        if status.get("counts", {}).get("pending") == 0 and status.get("status") != "running":
            break
        time.sleep(0.2)
    page = client.get(f"/v1/batches/{batch_id}/results", params={"limit": 5}).json()
    errors = [item.get("error") for item in page.get("items", [])]
    log = server.log.read_text(errors="replace")[-3000:] if server is not None else ""
    raise AssertionError(
        f"batch did not reach the state: {status}; first item errors: {errors}\n{log}"
    )


def test_map_and_plan_survive_kill(tmp_path: Path, database: Database) -> None:
    server = Server(tmp_path / "data", **database.server_env).start()
    try:
        with server.client() as c:
            map_id = c.post("/v1/maps", json=square_map(name="kept")).json()["id"]
            plan = c.post(
                f"/v1/maps/{map_id}/plans",
                json={"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}},
            )
            assert plan.status_code == 200, plan.text
            plan_id = plan.json()["id"]
    finally:
        server.kill()
    server = Server(tmp_path / "data", **database.server_env).start()
    try:
        with server.client() as c:
            assert c.get(f"/v1/maps/{map_id}").json()["name"] == "kept"
            again = c.get(f"/v1/plans/{plan_id}")
            assert again.status_code == 200
            assert again.json() == plan.json()
            # The first start of `serve` stores the example; the factory does not, so one map.
            assert c.get("/v1/maps").json()["total"] == 1
    finally:
        server.kill()


def test_batch_killed_midway_completes_exactly_once(tmp_path: Path, database: Database) -> None:
    n = 10
    server = Server(tmp_path / "data", **database.server_env).start()
    try:
        with server.client() as c:
            map_id = c.post("/v1/maps", json=square_map()).json()["id"]
            r = c.post("/v1/batches", json={"maps": [map_id], "random": {"n": n, "seed": 3}})
            assert r.status_code == 202, r.text
            batch_id = r.json()["id"]
            assert r.headers["location"] == f"/v1/batches/{batch_id}"
            mid = _wait_batch(c, batch_id, lambda s: s["counts"]["done"] >= 2, server=server)
    finally:
        server.kill()
    assert mid["counts"]["pending"] > 0, "the batch finished before the kill; make it longer"
    server = Server(tmp_path / "data", **database.server_env).start()
    try:
        with server.client() as c:
            final = _wait_batch(c, batch_id, lambda s: s["status"] == "done", server=server)
            assert final["counts"] == {"total": n, "pending": 0, "done": n, "failed": 0}
            page = c.get(f"/v1/batches/{batch_id}/results", params={"limit": 100}).json()
            assert sorted(item["seq"] for item in page["items"]) == list(range(n))
            assert page["total"] == n and page["next_offset"] is None
            agg = final["aggregates"][map_id]
            assert agg["n_queries"] == n
    finally:
        server.kill()


def test_kill_during_a_write_leaves_nothing_half_written(
    tmp_path: Path, database: Database
) -> None:
    import threading

    import httpx

    q = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}
    server = Server(tmp_path / "data", OMNIPLAN_WARM_UP="false", **database.server_env).start()
    try:
        with server.client() as c:
            map_id = c.post("/v1/maps", json=square_map()).json()["id"]
            body = {"maps": [map_id], "queries": [q] * 3000}
            # How long creating a 3000-item batch takes here, to aim the kill inside it.
            t0 = time.monotonic()
            assert c.post("/v1/batches", json=body).status_code == 202
            duration_s = time.monotonic() - t0
    finally:
        server.kill()
    server = Server(tmp_path / "data", OMNIPLAN_WARM_UP="false", **database.server_env).start()
    try:

        def post() -> None:
            with contextlib.suppress(httpx.HTTPError):
                httpx.post(server.url + "/v1/batches", json=body, timeout=60)

        sender = threading.Thread(target=post)
        sender.start()
        time.sleep(0.85 * duration_s)  # late in the request: validating or writing the items
    finally:
        server.kill()
    sender.join(timeout=60)
    # Read with the backend's own driver (SQLite recovers the WAL on open): every batch is
    # complete with all its items, whether or not the second one got in before the kill.
    rows = database.rows(
        "select b.total, count(i.id) from batches b left join batch_items i on i.batch_id = b.id "
        "group by b.id"
    )
    orphans = database.rows(
        "select count(*) from batch_items where batch_id not in (select id from batches)"
    )[0][0]
    assert len(rows) in (1, 2)
    assert all(total == n == 3000 for total, n in rows), rows
    assert orphans == 0


def test_server_stops_cleanly_with_its_workers(tmp_path: Path) -> None:
    # A graceful stop (SIGTERM) while the worker process warms up: no process of the service
    # left, and none of multiprocessing's "leaked semaphore objects" warnings.
    import os
    import signal

    server = Server(tmp_path / "data", workers=1).start()
    with server.client() as c:
        assert c.get("/readyz").status_code == 200
    group = server.proc.pid
    # uvicorn re-raises the signal once its shutdown has run.
    assert server.stop() in (0, -signal.SIGTERM)
    log = server.log.read_text(errors="replace")
    assert "leaked semaphore" not in log, log[-2000:]
    deadline = time.monotonic() + 10.0
    while True:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            break  # the group is empty: no worker outlived the server
        assert time.monotonic() < deadline, "a worker process outlived the server"
        time.sleep(0.1)
