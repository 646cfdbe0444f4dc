"""``api.pool.Scheduler``: bounded (queued + running), fair per client, kills overrunning tasks,
survives a dead worker; and ``api.pool.process_pool`` workers die with their parent."""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from api.pool import BusyError, Scheduler, TaskTimeoutError, process_pool


def pool_pids(executor) -> list[int]:
    """Pids of a process pool's live workers (``ProcessPoolExecutor`` keeps them private)."""
    procs = getattr(executor, "_processes", None) or {}
    return [p.pid for p in list(procs.values()) if p.is_alive()]


def _threads(n: int):
    return lambda: ThreadPoolExecutor(max_workers=n)


def _wait(predicate, timeout_s: float = 30.0) -> None:
    ends = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < ends, "timed out"
        time.sleep(0.01)


def test_running_work_counts_against_the_limit_until_it_ends() -> None:
    gate = threading.Event()
    s = Scheduler("t", _threads(2), capacity=2, max_pending=3, client_share=1.0)
    try:
        held = [s.submit("a", gate.wait, 30) for _ in range(3)]  # 2 running, 1 queued
        _wait(lambda: sum(f.running() for f in held) == 2)
        with pytest.raises(BusyError) as busy:
            s.submit("b", lambda: 1)
        assert busy.value.retry_after_s >= 1 and "3" in busy.value.detail
        # The callers give up (their requests got a 504); the queued one leaves the queue, the
        # running ones still hold their places: the limit still refuses.
        for f in held:
            f.cancel()
        assert s.load == 2
        s.submit("b", gate.wait, 30)  # the place the queued task freed
        with pytest.raises(BusyError):  # the abandoned running ones still count
            s.submit("b", lambda: 1)
        gate.set()
        _wait(lambda: s.load == 0)
    finally:
        gate.set()
        s.stop()


def test_a_client_holds_at_most_its_share_of_the_workers() -> None:
    gate = threading.Event()
    running: list[str] = []
    lock = threading.Lock()

    def job(client: str) -> None:
        with lock:
            running.append(client)
        gate.wait(30)

    s = Scheduler("t", _threads(4), capacity=4, max_pending=40, client_share=0.5)
    try:
        hog = [s.submit("hog", job, "hog") for _ in range(10)]
        _wait(lambda: len(running) == 2)
        time.sleep(0.2)
        assert running == ["hog", "hog"]  # 2 of 4 workers, though 2 stand idle
        polite = s.submit("polite", job, "polite")
        _wait(lambda: "polite" in running)  # served at once, ahead of the hog's queue
        # The hog's queue share is half of max_pending: 20 queued or running at most.
        hog += [s.submit("hog", job, "hog") for _ in range(10)]
        with pytest.raises(BusyError) as busy:
            s.submit("hog", job, "hog")
        assert "share" in busy.value.detail
        gate.set()
        for f in [*hog, polite]:
            f.result(timeout=30)
    finally:
        gate.set()
        s.stop()


def test_clients_are_served_round_robin() -> None:
    order: list[str] = []
    gate = threading.Event()
    s = Scheduler("t", _threads(1), capacity=1, max_pending=100, client_share=1.0)
    try:
        first = s.submit("x", gate.wait, 30)  # holds the worker while the queue fills
        _wait(lambda: s.load == 1 and first.running())
        futures = [s.submit("a", order.append, "a") for _ in range(3)]
        futures += [s.submit("b", order.append, "b") for _ in range(3)]
        gate.set()
        for f in futures:
            f.result(timeout=30)
        assert order == ["a", "b", "a", "b", "a", "b"]
    finally:
        gate.set()
        s.stop()


def _sleep_pid(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


@pytest.mark.slow
def test_overrunning_task_is_killed_and_its_neighbours_rerun() -> None:
    import psutil

    s = Scheduler("t", lambda: process_pool(2), capacity=2, max_pending=10, client_share=1.0)
    try:
        s.submit("w", _sleep_pid, 0.0).result(timeout=120)  # spawn, import
        slow = s.submit("a", _sleep_pid, 600.0, kill_after_s=3.0)
        neighbour = s.submit("b", _sleep_pid, 4.0)
        _wait(lambda: len(pool_pids(s.executor)) == 2, 60)
        old_pids = pool_pids(s.executor)
        with pytest.raises(TaskTimeoutError):
            slow.result(timeout=60)
        # The innocent neighbour ran again on the new pool and finished.
        assert neighbour.result(timeout=120) not in old_pids
        _wait(lambda: not any(psutil.pid_exists(p) for p in old_pids), 30)
    finally:
        s.stop()


@pytest.mark.slow
def test_a_dead_worker_breaks_only_its_tasks_and_the_pool_is_replaced() -> None:
    import signal

    s = Scheduler("t", lambda: process_pool(1), capacity=1, max_pending=10, client_share=1.0)
    try:
        pid = s.submit("w", os.getpid).result(timeout=120)
        running = s.submit("a", _sleep_pid, 600.0)
        queued = [s.submit("b", os.getpid) for _ in range(3)]
        queued[1].cancel()  # a caller that gave up: must not trip the pool's bookkeeping
        _wait(running.running)
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(BrokenProcessPool):
            running.result(timeout=60)
        # The queued work runs on the replacement pool; nothing raised InvalidStateError.
        assert {queued[0].result(timeout=120), queued[2].result(timeout=120)} != {pid}
        assert queued[1].cancelled()
        assert s.load == 0
    finally:
        s.stop()


def test_stop_fails_queued_work() -> None:
    gate = threading.Event()
    s = Scheduler("t", _threads(1), capacity=1, max_pending=10)
    s.submit("a", gate.wait, 30)
    queued: Future = s.submit("a", lambda: 1)
    gate.set()
    s.stop()
    assert queued.done()
    with pytest.raises(BusyError):
        s.submit("a", lambda: 1)


def test_a_caller_that_can_wait_queues_past_its_share_in_order() -> None:
    gate = threading.Event()
    order: list[int] = []

    def job(i: int) -> int:
        gate.wait(30)
        order.append(i)
        return i

    # Share 0.5 of 4 places: 2 queued or running, and at most 2 more waiting for a place.
    s = Scheduler("t", _threads(2), capacity=2, max_pending=4, client_share=0.5)
    try:
        mine = [s.submit("fleet", job, i, wait_s=3600.0) for i in range(4)]
        assert s.load == 2  # the waiting two hold no place in the queue
        with pytest.raises(BusyError) as busy:
            s.submit("fleet", job, 9, wait_s=3600.0)
        assert busy.value.reason == "client" and "2 waiting" in busy.value.detail
        # Another client still finds room, and a worker: the waiting ones took neither.
        other = s.submit("other", lambda: "other")
        assert other.result(timeout=30) == "other"
        gate.set()
        assert [f.result(timeout=30) for f in mine] == [0, 1, 2, 3]
        assert order == [0, 1, 2, 3]  # one worker for the fleet (its share), in arrival order
        _wait(lambda: s.load == 0)
    finally:
        gate.set()
        s.stop()


def test_a_wait_past_what_the_caller_can_wait_is_refused_at_once() -> None:
    gate = threading.Event()
    s = Scheduler("t", _threads(2), capacity=2, max_pending=10, client_share=0.5)
    try:
        running = s.submit("fleet", gate.wait, 30, wait_s=3600.0)
        _wait(running.running)
        # Its one worker is taken: the next task waits about one run time (nothing of this
        # client's has ended yet: the pool's, 1 s to start with), more than 1 ms.
        with pytest.raises(BusyError) as busy:
            s.submit("fleet", lambda: 1, wait_s=1e-3)
        assert busy.value.reason == "wait" and busy.value.retry_after_s >= 1
        assert "can wait" in busy.value.detail
        assert s.load == 1  # the refused task holds nothing
        later = s.submit("fleet", lambda: 1, wait_s=3600.0)
        gate.set()
        assert later.result(timeout=30) == 1
    finally:
        gate.set()
        s.stop()


def test_the_expected_wait_is_the_clients_own_run_time_not_another_clients() -> None:
    """A light client's task within its share is not refused for a heavy client's long runs:
    its wait is its own work ahead, which ends as fast as its own tasks do. (This replaces the
    former design's assertion that the wait is one pool-wide mean run time.)"""
    gate = threading.Event()
    s = Scheduler("t", _threads(2), capacity=2, max_pending=10, client_share=0.5)
    try:
        for _ in range(3):  # the heavy client's runs of 0.4 s raise the pool-wide mean
            s.submit("heavy", time.sleep, 0.4).result(timeout=30)
        for _ in range(3):  # the light client's runs take next to nothing
            s.submit("light", lambda: None).result(timeout=30)
        held = {c: s.submit(c, gate.wait, 30, wait_s=3600.0) for c in ("heavy", "light")}
        _wait(lambda: all(f.running() for f in held.values()))
        # Each client's next task waits for its own running one: ~0 s for the light client,
        # ~0.4 s for the heavy one; each can wait 0.1 s.
        light = s.submit("light", lambda: "light", wait_s=0.1)
        with pytest.raises(BusyError) as busy:
            s.submit("heavy", lambda: "heavy", wait_s=0.1)
        assert busy.value.reason == "wait"
        gate.set()
        assert light.result(timeout=30) == "light"
    finally:
        gate.set()
        s.stop()


def test_a_waiting_task_whose_caller_gives_up_leaves_and_stop_fails_the_rest() -> None:
    gate = threading.Event()
    ran: list[int] = []
    s = Scheduler("t", _threads(1), capacity=1, max_pending=4, client_share=0.5)
    try:
        first = s.submit("a", gate.wait, 30, wait_s=3600.0)
        s.submit("a", ran.append, 0, wait_s=3600.0)  # its share: 2 places
        gone = s.submit("a", ran.append, 1, wait_s=3600.0)  # waits for a place
        kept = s.submit("a", ran.append, 2, wait_s=3600.0)
        with pytest.raises(BusyError):  # both waiting places (its share of 4) are taken
            s.submit("a", ran.append, 3, wait_s=3600.0)
        assert gone.cancel()
        s.submit("a", ran.append, 4, wait_s=3600.0)  # the place it left
        gate.set()
        first.result(timeout=30)
        kept.result(timeout=30)
        _wait(lambda: s.load == 0)
        assert ran == [0, 2, 4]
        gate.clear()
        s.submit("a", gate.wait, 30, wait_s=3600.0)
        waiting = s.submit("a", lambda: 1, wait_s=3600.0)
    finally:
        gate.set()
        s.stop()
    assert waiting.done()


def test_a_task_the_stopped_pool_refuses_fails_outside_the_schedulers_lock() -> None:
    """Its future's callbacks run without the scheduler's lock held: a callback that waits for a
    lock whose holder calls into the scheduler (FairGate, an event loop) cannot deadlock."""

    def shut() -> ThreadPoolExecutor:
        executor = ThreadPoolExecutor(max_workers=1)
        executor.shutdown()
        return executor

    s = Scheduler("t", shut, capacity=1, max_pending=2)
    free: list[bool] = []
    ran_on: list[str] = []

    def probe(_: Future) -> None:
        ran_on.append(threading.current_thread().name)
        # Another thread tries the lock, as a caller of ``submit`` would.
        got = threading.Event()

        def take() -> None:
            if s._cv.acquire(timeout=2.0):
                s._cv.release()
                got.set()

        t = threading.Thread(target=take)
        t.start()
        t.join()
        free.append(got.is_set())

    try:
        # the callback is attached before the dispatching thread can start the task (it needs
        # the scheduler's lock, held here; reentrant for ``submit``): it runs where the future
        # fails, not on this thread (where it would run, lock-free, had the future failed first)
        with s._cv:
            f = s.submit("a", lambda: 1)
            f.add_done_callback(probe)
        with pytest.raises(RuntimeError, match="shutdown"):
            f.result(timeout=10)
        _wait(lambda: free)
        assert ran_on == ["omniplan-t"]
        assert free == [True]
        assert s.load == 0
    finally:
        s.stop()


def test_a_pool_broken_again_after_its_replacement_fails_the_task_not_the_scheduler() -> None:
    """A broken pool is replaced once per task; a replacement that refuses too (the service
    stopping meanwhile) fails the task, and the dispatching thread goes on with the next."""
    made: list[ThreadPoolExecutor] = []

    class Broken(ThreadPoolExecutor):
        def submit(self, *args, **kwargs):
            raise BrokenProcessPool("a worker died")

    def factory() -> ThreadPoolExecutor:
        executor = Broken(max_workers=1) if not made else ThreadPoolExecutor(max_workers=1)
        if made:
            executor.shutdown()
        made.append(executor)
        return executor

    s = Scheduler("t", factory, capacity=1, max_pending=2)
    try:
        for _ in range(2):
            with pytest.raises(RuntimeError, match="shutdown"):
                s.submit("a", lambda: 1).result(timeout=10)
        assert len(made) == 2  # replaced once: the shut-down one is not broken
        assert s._thread.is_alive()
        _wait(lambda: s.load == 0)
    finally:
        s.stop()
