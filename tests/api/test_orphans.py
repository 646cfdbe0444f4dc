"""No process outlives the service: a killed worker is replaced and its pool's other workers
end; SIGTERM stops every worker; kill -9 of the server takes its workers down too. Checked by
pid with psutil, on a real uvicorn server on loopback."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from api.app import PLAN_NICE
from tests.api.conftest import square_map
from tests.api.server import Server

psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.slow

QUERY = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}


def _children(pid: int) -> set[int]:
    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        with contextlib.suppress(psutil.NoSuchProcess):
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.add(pid)
    return alive


def _wait_gone(pids: set[int], timeout_s: float) -> set[int]:
    ends = time.monotonic() + timeout_s
    while _alive(pids) and time.monotonic() < ends:
        time.sleep(0.1)
    return _alive(pids)


def _start_busy_server(tmp_path: Path, name: str) -> tuple[Server, set[int]]:
    """A server with 2 plan workers that has planned once (so its pools have processes)."""
    server = Server(tmp_path / name, workers=2, OMNIPLAN_WARM_UP="true").start(timeout_s=120)
    with server.client() as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        r = c.post(f"/v1/maps/{hall}/plans", json=QUERY)
        assert r.status_code == 200, r.text
    ends = time.monotonic() + 60
    while len(_children(server.proc.pid)) < 3 and time.monotonic() < ends:  # 2 plan + 1 prep
        time.sleep(0.1)
    return server, _children(server.proc.pid)


def _plan_worker_pids(server: Server, workers: set[int]) -> list[int]:
    """The plan workers: the children niced ``PLAN_NICE`` below the server (preparation workers
    further; the server itself may run niced, e.g. under ``nice bash .ci/run``)."""
    own = psutil.Process(server.proc.pid).nice()
    out = []
    for pid in workers:
        with contextlib.suppress(psutil.NoSuchProcess):
            p = psutil.Process(pid)
            plan_nice = min(19, own + PLAN_NICE)
            if p.nice() == plan_nice and "resource_tracker" not in " ".join(p.cmdline()):
                out.append(pid)
    return out


def test_killed_worker_is_replaced_and_sigterm_stops_every_worker(tmp_path: Path) -> None:
    server, started = _start_busy_server(tmp_path, "term")
    try:
        with server.client() as c:
            hall = c.get("/v1/maps").json()["items"][0]["id"]
            plan_workers = _plan_worker_pids(server, started)
            assert len(plan_workers) == 2, started
            # kill -9 one plan worker while a plan runs: the request is still answered, by a
            # fresh pool, and the old pool's other worker does not run on.
            answer: dict = {}
            t = threading.Thread(
                target=lambda: answer.update(r=c.post(f"/v1/maps/{hall}/plans", json=QUERY))
            )
            t.start()
            time.sleep(0.3)
            os.kill(plan_workers[0], signal.SIGKILL)
            t.join(120)
            assert answer["r"].status_code in (200, 503), answer["r"].text
            assert _wait_gone(set(plan_workers), 30) == set()
            r = c.post(f"/v1/maps/{hall}/plans", json=QUERY)
            assert r.status_code == 200, r.text
        everything = started | _children(server.proc.pid)
        server.proc.send_signal(signal.SIGTERM)
        server.proc.wait(timeout=60)
        server.proc = None
        assert _wait_gone(everything, 30) == set()
    finally:
        server.kill()


def test_kill_9_of_the_server_takes_its_workers_down(tmp_path: Path) -> None:
    server, started = _start_busy_server(tmp_path, "kill")
    try:
        assert len(started) >= 3
        os.kill(server.proc.pid, signal.SIGKILL)  # the server alone, not its process group
        server.proc.wait(timeout=30)
        assert _wait_gone(started, 30) == set()
    finally:
        server.kill()
