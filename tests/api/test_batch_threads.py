"""The CLI batch's local pool gets each worker its share of the cores for simulation lanes."""

from __future__ import annotations

import os

from api.cli.cmd_batch import _lane_threads
from api.jobs import local_executor, worker_threads
from api.pool import stop_pool


def test_worker_threads_share_the_cores() -> None:
    assert [worker_threads(w, cores=8) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]
    assert worker_threads(0, cores=2) == 2


def test_pool_workers_spawned_in_the_batch_see_their_share(monkeypatch) -> None:
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    pool = local_executor(2)
    try:
        with _lane_threads(2):
            seen = pool.submit(os.getenv, "NUMBA_NUM_THREADS").result(timeout=120)
        assert seen == str(worker_threads(2))
        assert "NUMBA_NUM_THREADS" not in os.environ  # restored after the batch
    finally:
        stop_pool(pool)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "3")
    with _lane_threads(2):
        assert os.environ["NUMBA_NUM_THREADS"] == "3"  # the caller's choice is kept
