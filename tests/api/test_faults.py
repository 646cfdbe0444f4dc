"""Faults: a worker process killed mid-batch, the database briefly locked, the server killed
during writes, a Dask worker lost mid-batch. Each must end with every result present exactly
once and a database that passes SQLite's own integrity check.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from tests.api.conftest import make_client, square_map
from tests.api.databases import Database
from tests.api.server import Server

QUERIES = [
    {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 1.0}},
    {"start": {"x": 3, "y": 17, "yaw": 0}, "goal": {"x": 17, "y": 3, "yaw": 0}},
    {"start": {"x": 17, "y": 3, "yaw": 0}, "goal": {"x": 3, "y": 17, "yaw": 0}},
]


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def wait_done(client, batch_id: str, timeout_s: float = 240.0) -> dict:
    status: dict = {}

    def finished() -> bool:
        nonlocal status
        status = client.get(f"/v1/batches/{batch_id}").json()
        return status["status"] in ("done", "cancelled", "failed")

    wait_until(finished, timeout_s, f"batch {batch_id}")
    return status


def results(client, batch_id: str) -> list[dict]:
    page = client.get(f"/v1/batches/{batch_id}/results", params={"limit": 1000}).json()
    return page["items"]


def integrity(db: Path) -> str:
    with sqlite3.connect(db) as conn:
        return conn.execute("PRAGMA integrity_check").fetchone()[0]


def test_killed_worker_item_is_retried_once_and_recorded(
    tmp_path: Path, database: Database
) -> None:
    with make_client(tmp_path, workers=1, **database.settings) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        n = 9
        batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": QUERIES * 3}).json()["id"]
        runner = c.app.state.service.batches

        def one_done() -> bool:
            return c.get(f"/v1/batches/{batch_id}").json()["counts"]["done"] >= 1

        wait_until(one_done, 180, "the first item")
        pids = list(runner._executor._processes)
        counts = c.get(f"/v1/batches/{batch_id}").json()["counts"]
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        assert pids and counts["pending"] > 0, "killed too late to test anything"
        status = wait_done(c, batch_id)
        assert status["status"] == "done"
        assert status["counts"] == {"total": n, "pending": 0, "done": n, "failed": 0}
        items = results(c, batch_id)
        assert sorted(i["seq"] for i in items) == list(range(n))  # each exactly once
        retried = [i for i in items if i["result"].get("attempts") == 2]
        # The item(s) in flight at the kill ran again and say so; the others ran once.
        assert 1 <= len(retried) <= 2, [i["result"].get("attempts") for i in items]
        assert all(i["result"]["status"] == "ok" for i in retried)


def test_database_briefly_locked_writes_wait_and_nothing_is_corrupted(tmp_path: Path) -> None:
    with make_client(tmp_path) as c:
        db = tmp_path / "data" / "omniplan.sqlite3"
        assert c.post("/v1/maps", json=square_map(name="before")).status_code == 201
        locker = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
        locker.execute("BEGIN EXCLUSIVE")  # another process holding the write lock
        locker.execute("INSERT INTO maps SELECT * FROM maps WHERE 0")  # really take it
        released = threading.Event()

        def release() -> None:
            time.sleep(1.5)
            locker.execute("ROLLBACK")
            released.set()

        threading.Thread(target=release, daemon=True).start()
        t0 = time.monotonic()
        with ThreadPoolExecutor(4) as pool:
            names = [f"during-{i}" for i in range(4)]
            codes = list(pool.map(lambda n: c.post("/v1/maps", json=square_map(name=n)), names))
        waited = time.monotonic() - t0
        assert released.is_set() or waited >= 1.0  # the writes did wait for the lock
        assert [r.status_code for r in codes] == [201] * 4, [r.text for r in codes]
        locker.close()
        listed = c.get("/v1/maps").json()
        assert listed["total"] == 5
        assert sorted(m["name"] for m in listed["items"]) == ["before", *sorted(names)]
    assert integrity(db) == "ok"


def test_livez_answers_while_a_write_waits_for_the_sqlite_lock(tmp_path: Path) -> None:
    # A store write blocked on another connection's write lock must wait on the threadpool,
    # not on the event loop: meanwhile /livez (and every other request) is served.
    with make_client(tmp_path) as c:
        db = tmp_path / "data" / "omniplan.sqlite3"
        assert c.post("/v1/maps", json=square_map(name="before")).status_code == 201
        locker = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
        locker.execute("BEGIN EXCLUSIVE")
        locker.execute("INSERT INTO maps SELECT * FROM maps WHERE 0")  # really take it
        # Safety net well inside the 10 s busy timeout, so a regression fails instead of hanging.
        safety = threading.Timer(6.0, lambda: locker.execute("ROLLBACK"))
        safety.start()
        try:
            with ThreadPoolExecutor(1) as pool:
                write = pool.submit(c.post, "/v1/maps", json=square_map(name="during"))
                time.sleep(1.0)  # ingestion of the small map is done; the write waits on the lock
                for _ in range(3):
                    assert c.get("/livez").status_code == 200
                assert c.get("/v1/batches/none").status_code == 404  # a store read, too
                # All answered while the write still waited: the lock is still held.
                assert not write.done(), write.result().text
                safety.cancel()
                locker.execute("ROLLBACK")
                assert write.result(timeout=30).status_code == 201
        finally:
            safety.cancel()
            locker.close()
        names = sorted(m["name"] for m in c.get("/v1/maps").json()["items"])
        assert names == ["before", "during"]
    assert integrity(db) == "ok"


def test_server_killed_during_writes_leaves_nothing_half_written(
    tmp_path: Path, database: Database
) -> None:
    from planner.maps import map_content_hash, map_from_dict

    data = tmp_path / "data"
    server = Server(data, workers=1, OMNIPLAN_WARM_UP="false", **database.server_env).start()
    acknowledged: list[str] = []
    stop = threading.Event()

    def writer(k: int) -> None:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            i = 0
            while not stop.is_set():
                try:
                    r = http.post("/v1/maps", json=square_map(10.0 + k + 0.01 * i, f"w{k}-{i}"))
                except httpx.HTTPError:
                    return  # the server is gone
                if r.status_code == 201:
                    acknowledged.append(r.json()["id"])
                i += 1

    try:
        threads = [threading.Thread(target=writer, args=(k,), daemon=True) for k in range(4)]
        for t in threads:
            t.start()
        wait_until(lambda: len(acknowledged) >= 12, 120, "a dozen acknowledged writes")
        server.kill()  # SIGKILL in the middle of the stream of writes
        stop.set()
        for t in threads:
            t.join(timeout=30)
        if database.backend == "sqlite":
            assert integrity(data / "omniplan.sqlite3") == "ok"
        server.start()
        with server.client() as http:
            listed = http.get("/v1/maps", params={"limit": 500}).json()
            ids = {m["id"] for m in listed["items"]}
            # Every write the client was told succeeded is there (durability) ...
            assert set(acknowledged) <= ids
            # ... and every row that is there is whole: it parses, and its hash matches.
            for item in listed["items"]:
                # Listings carry summaries only; the exact geometry (GET /v1/maps/{id} rounds
                # it to 1 mm) has its own endpoint.
                r = http.get(f"/v1/maps/{item['id']}/geojson")
                assert r.status_code == 200
                m = map_from_dict(r.json())
                assert map_content_hash(m) == item["content_hash"], item["name"]
            assert len(ids) == listed["total"]
    finally:
        stop.set()
        server.kill()


@pytest.mark.slow
def test_dask_worker_lost_mid_batch(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        make_client(tmp_path, workers=1, dask_address=cluster.scheduler_address) as c,
    ):
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        n = 12
        batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": QUERIES * 4}).json()["id"]

        def one_done() -> bool:
            return c.get(f"/v1/batches/{batch_id}").json()["counts"]["done"] >= 1

        wait_until(one_done, 240, "the first item on the cluster")
        with distributed.Client(cluster.scheduler_address, set_as_default=False) as dc:
            pids = dc.run(os.getpid)  # {worker address: pid}
            assert len(pids) == 2
            victim = pids[sorted(pids)[0]]
        counts = c.get(f"/v1/batches/{batch_id}").json()["counts"]
        os.kill(victim, signal.SIGKILL)
        assert counts["pending"] > 0, "killed too late to test anything"
        status = wait_done(c, batch_id)
        assert status["status"] == "done", status
        assert status["counts"] == {"total": n, "pending": 0, "done": n, "failed": 0}
        items = results(c, batch_id)
        assert sorted(i["seq"] for i in items) == list(range(n))
        assert all(i["result"]["status"] == "ok" for i in items)


class _PoisonExecutor:
    """Runs tasks inline; any task whose query starts at x = ``poison_x`` "kills its worker"."""

    def __init__(self, poison_x: float) -> None:
        self.poison_x = poison_x

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        fut: Future = Future()
        start = next((a for a in args if isinstance(a, dict) and "x" in a), None)
        if start is not None and start["x"] == self.poison_x:
            fut.set_exception(BrokenProcessPool("a worker died"))
        else:
            fut.set_result(fn(*args, **kwargs))
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        return None


def test_an_item_that_kills_its_worker_twice_is_recorded_failed(tmp_path: Path) -> None:
    # A poison item (e.g. one that runs the worker out of memory) must not fail the batch: it is
    # retried once, then recorded failed; every other item is done exactly once.
    with make_client(tmp_path) as c:
        runner = c.app.state.service.batches
        runner._factory = lambda: _PoisonExecutor(poison_x=5.5)
        runner._executor = None
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        poison = {"start": {"x": 5.5, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}
        queries = [QUERIES[0], poison, QUERIES[1]]
        batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": queries}).json()["id"]
        status = wait_done(c, batch_id)
        assert status["status"] == "done", status
        assert status["counts"] == {"total": 3, "pending": 0, "done": 2, "failed": 1}
        by_seq = {i["seq"]: i for i in results(c, batch_id)}
        assert sorted(by_seq) == [0, 1, 2]
        assert by_seq[1]["status"] == "failed"
        assert by_seq[1]["result"]["attempts"] == 2
        assert "died twice" in by_seq[1]["result"]["error"]
        assert by_seq[0]["result"]["status"] == by_seq[2]["result"]["status"] == "ok"
