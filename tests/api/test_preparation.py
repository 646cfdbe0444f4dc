"""One preparation per map at a time, shared by every request and the batch runner; a hard
budget whose failure is remembered; reads that would prepare need the API key."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from api import worker
from tests.api.conftest import make_client, square_map
from tests.api.test_app import assert_problem

QUERY = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}


@pytest.fixture
def counted(monkeypatch):
    """``worker.prepare_task`` counting its calls and holding each until ``release`` is set."""
    real = worker.prepare_task
    state = {"calls": 0, "release": threading.Event(), "entered": threading.Event()}

    def prepare(*args):
        state["calls"] += 1
        state["entered"].set()
        assert state["release"].wait(120)
        return real(*args)

    monkeypatch.setattr(worker, "prepare_task", prepare)
    yield state
    state["release"].set()


def test_concurrent_requests_share_one_preparation(tmp_path: Path, counted) -> None:
    with make_client(tmp_path) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        with ThreadPoolExecutor(5) as pool:
            reads = [
                pool.submit(c.get, f"/v1/maps/{hall}/{what}")
                for what in ("territory", "territory", "territory", "graph")
            ]
            plan = pool.submit(c.post, f"/v1/maps/{hall}/plans", json=QUERY)
            assert counted["entered"].wait(60)
            time.sleep(0.5)  # every request is waiting by now
            counted["release"].set()
            answers = [f.result(timeout=120) for f in [*reads, plan]]
        assert [r.status_code for r in answers] == [200] * 5, [r.text for r in answers]
        assert counted["calls"] == 1
        # A batch on the same map finds it prepared: still one preparation.
        batch = c.post("/v1/batches", json={"maps": [hall], "queries": [QUERY]}).json()
        ends = time.monotonic() + 120
        while c.get(f"/v1/batches/{batch['id']}").json()["status"] != "done":
            assert time.monotonic() < ends
            time.sleep(0.1)
        assert counted["calls"] == 1


def test_a_preparation_over_its_budget_fails_and_is_remembered(tmp_path: Path, counted) -> None:
    with make_client(tmp_path, prepare_budget_s=0.5) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        r = c.get(f"/v1/maps/{hall}/territory")
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["type"].endswith("preparation-budget")
        assert "0.5 s" in body["detail"] and "OMNIPLAN_PREPARE_BUDGET_S" in body["detail"]
        # Retries answer from memory: no second preparation is started.
        t0 = time.monotonic()
        assert c.get(f"/v1/maps/{hall}/graph").status_code == 422
        assert c.post(f"/v1/maps/{hall}/plans", json=QUERY).status_code == 422
        assert time.monotonic() - t0 < 5
        assert counted["calls"] == 1


def test_a_full_preparation_pool_answers_503(tmp_path: Path, counted) -> None:
    with make_client(tmp_path, max_queued_preparations=1) as c:
        a = c.post("/v1/maps", json=square_map(name="a")).json()["id"]
        b = c.post("/v1/maps", json=square_map(side_m=24.0, name="b")).json()["id"]
        with ThreadPoolExecutor(1) as pool:
            first = pool.submit(c.get, f"/v1/maps/{a}/territory")
            assert counted["entered"].wait(60)
            r = c.get(f"/v1/maps/{b}/territory")
            assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
            assert "OMNIPLAN_MAX_QUEUED_PREPARATIONS" in r.json()["detail"]
            counted["release"].set()
            assert first.result(timeout=120).status_code == 200


def test_a_client_over_its_share_of_preparations_waits_for_a_place_then_gets_429(
    tmp_path: Path, counted
) -> None:
    # 2 places, a client's share 1: 1 queued or running and 1 more waiting, as for plans.
    with make_client(tmp_path, max_queued_preparations=2, client_max_share=0.5) as c:
        scheduler = c.app.state.service.preparations.scheduler
        maps = [
            c.post("/v1/maps", json=square_map(side_m=20.0 + i, name=f"m{i}")).json()["id"]
            for i in range(3)
        ]
        with ThreadPoolExecutor(2) as pool:
            first = pool.submit(c.get, f"/v1/maps/{maps[0]}/territory")
            assert counted["entered"].wait(60)
            second = pool.submit(c.get, f"/v1/maps/{maps[1]}/territory")
            deadline = time.monotonic() + 30
            while scheduler.waiting < 1:  # over its share: it waits for a place, not refused
                assert time.monotonic() < deadline and not second.done(), second
                time.sleep(0.01)
            body = assert_problem(c.get(f"/v1/maps/{maps[2]}/territory"), 429)
            assert body["type"].endswith("client-busy")
            assert "OMNIPLAN_CLIENT_MAX_SHARE" in body["detail"]
            counted["release"].set()
            assert first.result(timeout=120).status_code == 200
            assert second.result(timeout=120).status_code == 200
        assert counted["calls"] == 2


def test_a_read_that_would_prepare_needs_the_key(tmp_path: Path) -> None:
    with make_client(tmp_path, api_key="sesame") as c:
        key = {"X-API-Key": "sesame"}
        hall = c.post("/v1/maps", json=square_map(), headers=key).json()["id"]
        assert c.get(f"/v1/maps/{hall}").status_code == 200  # plain reads stay open
        r = c.get(f"/v1/maps/{hall}/territory")
        assert r.status_code == 401 and "prepar" in r.json()["detail"]
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert c.get(f"/v1/maps/{hall}/territory", headers=key).status_code == 200
        # Prepared now: reading it costs nothing, so it is open again.
        assert c.get(f"/v1/maps/{hall}/territory").status_code == 200
