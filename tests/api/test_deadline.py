"""A request's compute deadline also frees the worker: a plan that waited in the pool queue past
its deadline is not computed, the planner holds to the request's absolute deadline, and a batch
item's budget counts from its own start and ends as a recorded timeout."""

from __future__ import annotations

import queue
import threading
import time
import types
from concurrent.futures import Future
from pathlib import Path

import api.worker as worker
import planner.pipeline as plan_mod
from api.problems import PROBLEM_MEDIA_TYPE
from planner.types import Outcome
from tests.api.conftest import make_client, square_map

START = {"x": 3.0, "y": 3.0, "yaw": 0.0}
GOAL = {"x": 17.0, "y": 17.0, "yaw": 1.0}
QUERIES = [
    {"start": START, "goal": GOAL},
    {"start": {"x": 3, "y": 17, "yaw": 0}, "goal": {"x": 17, "y": 3, "yaw": 0}},
    {"start": {"x": 17, "y": 3, "yaw": 0}, "goal": {"x": 3, "y": 17, "yaw": 0}},
]


def _forbid(*args, **kwargs):
    raise AssertionError("nothing may be computed for a request already past its deadline")


def test_plan_task_past_its_deadline_computes_nothing(monkeypatch) -> None:
    monkeypatch.setattr(plan_mod, "plan_prepared", _forbid)
    monkeypatch.setattr(worker, "_prepared", _forbid)
    # Not even the map is looked at: this one would be a map error if it were.
    out = worker.plan_task("k", {}, None, START, GOAL, {}, 30.0, time.time() - 0.01)
    assert out.outcome.kind == "timeout" and out.prepared is None
    assert "deadline" in out.outcome.detail


class _Seen:
    """A fake planner that records the options it was given and times out."""

    def __init__(self) -> None:
        self.options: list = []

    def __call__(self, prepared, start, goal, options, **kw):
        self.options.append(options)
        raise plan_mod.PlanTimeoutError("the time budget ran out (fake planner)")


def test_planner_gets_the_time_that_remains(monkeypatch) -> None:
    seen = _Seen()
    monkeypatch.setattr(plan_mod, "plan_prepared", seen)
    monkeypatch.setattr(worker, "_prepared", lambda key, m, p, v=None: (object(), False))
    before = time.time()
    ends_at = before + 5.0
    out = worker.plan_task("k", {}, b"", START, GOAL, {}, 30.0, ends_at)
    assert out == worker.PlanReply(
        Outcome("timeout", "the time budget ran out (fake planner)", "time_budget")
    )
    (opts,) = seen.options
    # The budget is what was left of the absolute deadline, not the 30 s of a fresh deadline.
    assert 0.0 < opts.time_budget_s <= ends_at - before
    assert opts.deadline() is False
    # The callback follows the absolute instant: past it, it says stop.
    monkeypatch.setattr(worker.time, "time", lambda: ends_at + 1e-3)
    assert opts.deadline() is True


def test_a_clients_own_smaller_budget_is_kept(monkeypatch) -> None:
    seen = _Seen()
    monkeypatch.setattr(plan_mod, "plan_prepared", seen)
    monkeypatch.setattr(worker, "_prepared", lambda key, m, p, v=None: (object(), False))
    worker.plan_task("k", {}, b"", START, GOAL, {"time_budget_s": 0.25}, 30.0, time.time() + 60)
    assert seen.options[0].time_budget_s == 0.25


def _problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)
    return r.json()


class _OneWorkerPool:
    """One worker thread whose queued tasks cannot be cancelled, like a process pool's: a
    ``ProcessPoolExecutor`` moves submitted work to its call queue at once, after which
    ``Future.cancel()`` fails, so only the task itself can decline late work."""

    def __init__(self) -> None:
        self._tasks: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (task := self._tasks.get()) is not None:
            fut, fn, args = task
            try:
                fut.set_result(fn(*args))
            except BaseException as exc:  # a task's own failure travels in its future
                fut.set_exception(exc)

    def submit(self, fn, *args) -> Future:
        fut: Future = Future()
        fut.set_running_or_notify_cancel()  # from now on cancel() is refused
        self._tasks.put((fut, fn, args))
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._tasks.put(None)
        if wait:
            self._thread.join(120)


def test_request_queued_past_its_deadline_frees_the_pool(tmp_path: Path, monkeypatch) -> None:
    real = plan_mod.plan_prepared
    calls: list[str] = []
    outcomes: list[str] = []
    entered, release = threading.Event(), threading.Event()

    def slow_first(prepared, start, goal, options, **kw):
        calls.append(f"{start.x_m},{start.y_m}")
        if len(calls) == 1:  # the slow request holds the only worker until released
            entered.set()
            assert release.wait(120)
        try:
            result = real(prepared, start, goal, options, **kw)
        except plan_mod.PlanTimeoutError as exc:
            outcomes.append(f"timeout: {exc}")
            raise
        outcomes.append(result.status)
        return result

    with make_client(tmp_path) as c:
        svc = c.app.state.service
        # One worker, so the second request queues behind the first.
        old, svc.plan_executor = svc.plan_executor, _OneWorkerPool()
        old.shutdown(wait=True)
        try:
            hall = c.post("/v1/maps", json=square_map()).json()["id"]
            assert c.get(f"/v1/maps/{hall}/territory").status_code == 200  # prepared now
            monkeypatch.setattr(plan_mod, "plan_prepared", slow_first)
            svc.settings.plan_deadline_s = 1.0
            url = f"/v1/maps/{hall}/plans"
            slow: dict = {}
            first = threading.Thread(
                target=lambda: slow.update(r=c.post(url, json={"start": START, "goal": GOAL}))
            )
            first.start()
            assert entered.wait(60)
            queued = c.post(url, json=QUERIES[1])
            assert _problem(queued, 504)["type"].endswith("deadline-exceeded")
            first.join(60)
            assert _problem(slow["r"], 504)["type"].endswith("deadline-exceeded")
            release.set()
            # Drain the pool: the slow plan stops at its first check (its deadline has passed)
            # and the queued one returns at once without planning.
            svc.plan_executor.submit(lambda: None).result(timeout=120)
            assert calls == ["3.0,3.0"]
            # The slow one held to its request's deadline: it stopped at the first check.
            assert outcomes == ["timeout: the time budget ran out after finding candidates"]
            # The pool is free: a normal request is planned and answered.
            svc.settings.plan_deadline_s = 300.0
            r = c.post(url, json=QUERIES[2])
            assert r.status_code == 200, r.text
            assert r.json()["status"] == "ok"
            assert calls == ["3.0,3.0", "17.0,3.0"] and outcomes[1:] == ["ok"]
        finally:
            release.set()
            svc.plan_executor.shutdown(wait=True)


class _QueueingExecutor:
    """Runs tasks inline, each after ``wait_s`` (as if queued behind others in a busy pool)."""

    def __init__(self, wait_s: float) -> None:
        self.wait_s = wait_s

    def submit(self, fn, *args, **kwargs) -> Future:
        fut: Future = Future()
        time.sleep(self.wait_s)
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # a task's own failure travels in its future
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        return None


def _wait_done(client, batch_id: str, timeout_s: float = 120.0) -> dict:
    ends = time.monotonic() + timeout_s
    while True:
        status = client.get(f"/v1/batches/{batch_id}").json()
        if status["status"] in ("done", "cancelled", "failed"):
            return status
        assert time.monotonic() < ends, f"batch {batch_id} did not finish"
        time.sleep(0.05)


def _run_batch(c, runner_wait_s: float, item_deadline_s: float) -> tuple[dict, dict[int, dict]]:
    runner = c.app.state.service.batches
    runner._factory = lambda: _QueueingExecutor(runner_wait_s)
    runner._executor = None
    runner._deadline_s = item_deadline_s
    hall = c.post("/v1/maps", json=square_map()).json()["id"]
    batch_id = c.post("/v1/batches", json={"maps": [hall], "queries": QUERIES}).json()["id"]
    status = _wait_done(c, batch_id)
    page = c.get(f"/v1/batches/{batch_id}/results", params={"limit": 1000}).json()
    return status, {i["seq"]: i for i in page["items"]}


def test_batch_item_budget_counts_from_the_items_start(tmp_path: Path, monkeypatch) -> None:
    budgets: list[float] = []

    def fake(prepared, start, goal, options, **kw):
        budgets.append(options.time_budget_s)
        return types.SimpleNamespace(
            to_dict=lambda: {"status": "no_path", "reason": "fake planner", "candidates": []}
        )

    monkeypatch.setattr(plan_mod, "plan_prepared", fake)
    with make_client(tmp_path) as c:
        # Each item waits 0.4 s before it starts, longer than its whole 0.3 s budget: charged
        # from submission, every item would have timed out before starting.
        status, items = _run_batch(c, runner_wait_s=0.4, item_deadline_s=0.3)
    assert status["status"] == "done", status
    assert status["counts"]["done"] == 3
    assert [items[i]["result"]["status"] for i in range(3)] == ["no_path"] * 3
    assert len(budgets) == 3 and all(0.0 < b <= 0.3 for b in budgets)


def test_batch_item_past_its_budget_is_recorded_as_a_timeout(tmp_path: Path, monkeypatch) -> None:
    real = plan_mod.plan_prepared

    def second_times_out(prepared, start, goal, options, **kw):
        if start.x_m == QUERIES[1]["start"]["x"] and start.y_m == QUERIES[1]["start"]["y"]:
            raise plan_mod.PlanTimeoutError("the time budget ran out (fake: this item)")
        return real(prepared, start, goal, options, **kw)

    monkeypatch.setattr(plan_mod, "plan_prepared", second_times_out)
    with make_client(tmp_path) as c:
        status, items = _run_batch(c, runner_wait_s=0.0, item_deadline_s=300.0)
    assert status["status"] == "done", status
    assert status["counts"] == {"total": 3, "pending": 0, "done": 2, "failed": 1}
    assert items[1]["status"] == "failed"
    assert items[1]["result"] == {
        "error": "the time budget ran out (fake: this item)",
        "kind": "timeout",
    }
    assert items[0]["result"]["status"] == items[2]["result"]["status"] == "ok"
    (agg,) = status["aggregates"].values()
    assert agg["n_failed"] == 1 and agg["n_queries"] == 2


def test_a_plan_request_has_one_deadline_from_its_arrival(tmp_path: Path, monkeypatch) -> None:
    """The wait for the map's preparation counts against the request's deadline: the plan gets
    what remains of it, not a fresh one (review finding: three fresh deadlines, one per wait,
    let a request take about 3x OMNIPLAN_PLAN_DEADLINE_S)."""
    real_prepare, real_plan = worker.prepare_task, worker.plan_task
    prepared_at: list[float] = []
    ends: list[float] = []

    def prepare(*args, **kwargs):
        out = real_prepare(*args, **kwargs)
        prepared_at.append(time.time())
        return out

    def plan(*args, **kwargs):
        ends.append(args[7])  # deadline_at_s: the absolute instant the worker holds to
        return real_plan(*args, **kwargs)

    monkeypatch.setattr(worker, "prepare_task", prepare)
    monkeypatch.setattr(worker, "plan_task", plan)
    deadline_s = 60.0
    with make_client(tmp_path, plan_deadline_s=deadline_s) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        sent = time.time()
        r = c.post(f"/v1/maps/{hall}/plans", json={"start": START, "goal": GOAL})
        assert r.status_code == 200, r.text
    # Prepared on the request's arrival, once; its plan's deadline counts from the arrival,
    # which came before the preparation ended.
    assert len(prepared_at) == 1 and len(ends) == 1
    assert sent + deadline_s <= ends[0] < prepared_at[0] + deadline_s
