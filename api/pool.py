"""Worker processes that cannot outlive the service, and a fair, bounded queue in front of them.

``process_pool`` builds the service's process pools. Each worker dies with the process that
started it: on Linux the kernel sends it SIGKILL when its parent goes (``PR_SET_PDEATHSIG``,
delivered even while the worker is deep in a C call that holds the GIL), and everywhere a
watchdog thread exits it once its parent pid changes (the parent died, the worker was
re-parented). ``stop_pool`` kills a pool's processes outright instead of waiting for their tasks.

Linux ties the parent-death signal to the *thread* that spawned the child, and a
``ProcessPoolExecutor`` spawns its workers on the thread that submits. ``Scheduler`` therefore
submits from one thread of its own, which lives exactly as long as the scheduler, so its
workers die with it (and with the process), never with some short-lived request thread.

``Scheduler`` is what requests submit to. It holds queued work itself and hands the pool at
most ``capacity`` tasks at once, so

- queued *and* running work count against ``max_pending``: a task whose client got its answer
  (a 504) but that still runs keeps its place until it ends; past the limit ``submit`` raises
  ``BusyError`` (the service answers 503 with ``Retry-After``);
- a client holds at most ``client_share`` of the workers (and of the queue): its other tasks
  wait while other clients' run, taken round-robin;
- a caller that can wait (``submit(..., wait_s=...)``, a request with its deadline) is not
  refused for being over its client's share of the queue: its task waits outside the queue, in
  arrival order, and joins it as the client's earlier tasks end. Waiting tasks are bounded
  apart (each client at most its share of ``max_pending``, all together ``max_pending``), and a
  task whose expected start (its client's work ahead, from that client's own recent run
  times: another client's long tasks do not make a light client's wait look long) lies past
  ``wait_s`` is refused at once, with the wait in ``retry_after_s``, rather than left to time
  out;
- a queued task whose caller gave up (``Future.cancel()``) simply leaves the queue; a pool's
  futures are never cancelled, so a worker's death cannot trip the pool's own bookkeeping
  (``InvalidStateError: CANCELLED``, which killed ``ProcessPoolExecutor``'s management thread
  and left the other workers running);
- ``kill_after_s`` bounds a task's run time: past it the pool is killed and replaced, the task
  fails with ``TaskTimeoutError``, and the other tasks that were running in that pool go back to the
  head of the queue (they did nothing wrong);
- a worker that died (killed, out of memory) breaks its pool: the pool is replaced and the
  tasks running in it fail with ``BrokenProcessPool`` (callers retry once).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

log = logging.getLogger("omniplan.pool")

T = TypeVar("T")

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_WATCHDOG_PERIOD_S = 0.5
#: Clients whose own recent run time a scheduler keeps (the least recent are forgotten).
MAX_CLIENTS_TIMED = 4096


def die_with_parent(parent_pid: int, nice: int = 0) -> None:
    """Pool initializer: end this worker when ``parent_pid`` ends; lower its priority by
    ``nice``."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="omniplan-parent-watch", daemon=True
    ).start()
    if nice > 0:
        with contextlib.suppress(OSError):
            os.nice(nice)


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(_WATCHDOG_PERIOD_S)
        if os.getppid() != parent_pid:
            os._exit(1)


def process_pool(workers: int, nice: int = 0) -> ProcessPoolExecutor:
    """``workers`` spawned processes (the server's threads must not be forked) that die with
    this process; ``nice`` > 0 runs them at a lower CPU priority than this process."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=die_with_parent,
        initargs=(os.getpid(), nice),
    )


def stop_pool(executor: Executor) -> None:
    """Shut ``executor`` down now: a process pool's workers are killed, not waited for.

    ``ProcessPoolExecutor`` has no public way to end running tasks, hence its ``_processes``.
    """
    procs = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=False)
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.kill()
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AssertionError, AttributeError):
            p.join(5.0)
    if procs:
        # With its workers dead the pool closes its queues now, so no semaphore is left for
        # multiprocessing's resource tracker to report as leaked at exit.
        executor.shutdown(wait=True)


class BusyError(Exception):
    """The scheduler's limits are reached; retry after ``retry_after_s``.

    ``reason``: ``"service"`` (the queue is full, or the service is stopping), ``"client"``
    (this client is at its share and its waiting places are taken too), ``"wait"`` (the
    expected wait exceeds what the caller can wait).
    """

    def __init__(self, detail: str, retry_after_s: int, reason: str = "service") -> None:
        super().__init__(detail)
        self.detail = detail
        self.retry_after_s = retry_after_s
        self.reason = reason


class TaskTimeoutError(TimeoutError):
    """A task ran past its ``kill_after_s`` and its worker was killed."""

    def __init__(self, limit_s: float) -> None:
        super().__init__(f"stopped after {limit_s:g} s")
        self.limit_s = limit_s


@dataclass(eq=False)
class _Task:
    client: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    future: Future
    kill_after_s: float | None
    generation: int = -1
    started: float = 0.0
    requeue: bool = False  # the pool was killed for another task: run this one again
    killed: bool = False
    timer: threading.Timer | None = field(default=None, repr=False)


def count_down(counts: dict[str, int], client: str) -> None:
    """One fewer for ``client`` in ``counts``; at zero the client leaves it, so that the keys
    are exactly the clients with some (``len(counts)`` counts clients)."""
    left = counts.get(client, 0) - 1
    if left > 0:
        counts[client] = left
    else:
        counts.pop(client, None)


class ClientQueues(Generic[T]):
    """Items waiting per client, each client's in arrival order, taken round-robin over clients:
    the one fair order of the plan and preparation queues (``Scheduler``) and of the service
    process's own share (``api.answers.FairGate``). Not thread-safe: callers hold their lock
    (or stay on one event loop)."""

    def __init__(self) -> None:
        self._queues: OrderedDict[str, deque[T]] = OrderedDict()
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def count(self, client: str) -> int:
        """``client``'s items waiting."""
        return len(self._queues.get(client, ()))

    def push(self, client: str, item: T, front: bool = False) -> None:
        """Add ``item`` last of ``client``'s (first with ``front``: a requeued task)."""
        queue = self._queues.setdefault(client, deque())
        if front:
            queue.appendleft(item)
        else:
            queue.append(item)
        self._n += 1

    def remove(self, client: str, item: T) -> bool:
        """Take ``item`` out (its caller gave up); whether it was waiting."""
        queue = self._queues.get(client)
        if queue is None or item not in queue:
            return False
        queue.remove(item)
        self._n -= 1
        if not queue:
            del self._queues[client]
        return True

    def pop_next(self, eligible: Callable[[str], bool]) -> tuple[str, T] | None:
        """The first waiting item of the first ``eligible`` client, in round-robin order (that
        client goes last); ``None`` when no eligible client has one."""
        for client in self._queues:
            if not eligible(client):
                continue
            queue = self._queues[client]
            item = queue.popleft()
            self._n -= 1
            if queue:
                self._queues.move_to_end(client)
            else:
                del self._queues[client]
            return client, item
        return None

    def drain(self) -> list[T]:
        """Every waiting item, taken out."""
        items = [item for queue in self._queues.values() for item in queue]
        self._queues.clear()
        self._n = 0
        return items


class Scheduler:
    """A bounded, per-client fair queue in front of an executor (see the module docstring).

    Args:
        name: for logs and messages ("plan", "preparation").
        executor_factory: builds the pool (again after a death or a kill).
        capacity: tasks handed to the pool at once (its number of workers).
        max_pending: queued + running tasks accepted; more → ``BusyError``.
        client_share: largest fraction of the workers (and of ``max_pending``) one client holds.
        limit_name: the setting that sets ``max_pending``, named in ``BusyError`` messages.
    """

    def __init__(
        self,
        name: str,
        executor_factory: Callable[[], Executor],
        capacity: int,
        max_pending: int,
        client_share: float = 1.0,
        limit_name: str = "",
    ) -> None:
        self.name = name
        self._factory = executor_factory
        self.capacity = max(1, capacity)
        self.max_pending = max(1, max_pending)
        self.client_running_cap = max(1, math.floor(client_share * self.capacity))
        self.client_pending_cap = max(1, math.ceil(client_share * self.max_pending))
        self._limit_name = limit_name
        self._cv = threading.Condition()
        self._queues: ClientQueues[_Task] = ClientQueues()
        self._running: dict[_Task, None] = {}
        self._per_client: dict[str, int] = {}  # queued + running, by client
        self._waiting: ClientQueues[_Task] = ClientQueues()  # over the share
        self._running_by_client: dict[str, int] = {}
        self._mean_run_s = 1.0  # every client's tasks: how fast the queue drains
        self._client_run_s: OrderedDict[str, float] = OrderedDict()  # recent clients' own
        self._generation = 0
        self._stopping = False
        self.executor: Executor = executor_factory()
        self._thread = threading.Thread(target=self._loop, name=f"omniplan-{name}", daemon=True)
        self._thread.start()

    # the callers' side ------------------------------------------------------------------------

    @property
    def load(self) -> int:
        """Tasks queued or running (running ones include those whose caller has given up)."""
        with self._cv:
            return self._load()

    @property
    def waiting(self) -> int:
        """Tasks waiting outside the queue for a place in their client's share."""
        with self._cv:
            return len(self._waiting)

    def _load(self) -> int:
        return sum(self._per_client.values())

    def submit(
        self,
        client: str,
        fn: Callable[..., Any],
        *args: Any,
        kill_after_s: float | None = None,
        wait_s: float = 0.0,
    ) -> Future:
        """Queue ``fn(*args)`` for ``client``; its future (``cancel()`` it to leave the queue).

        ``wait_s`` > 0: how long the caller can wait for the task to start (s); over its
        client's share the task then waits for a place instead of being refused (see the module
        docstring).

        Raises ``BusyError`` when the service or this client is at its limit.
        """
        with self._cv:
            if self._stopping:
                raise BusyError("the service is shutting down", 5)
            waits = self._admit(client, wait_s)
            task = _Task(client, fn, args, Future(), kill_after_s)
            if waits:
                self._waiting.push(client, task)
            else:
                self._enqueue(task)
        task.future.add_done_callback(lambda _f: self._forget_if_cancelled(task))
        return task.future

    def _enqueue(self, task: _Task) -> None:
        self._queues.push(task.client, task)
        self._per_client[task.client] = self._per_client.get(task.client, 0) + 1
        self._cv.notify_all()

    def _admit(self, client: str, wait_s: float) -> bool:
        """Whether ``client``'s new task must wait outside the queue; ``BusyError`` if it may
        neither enter nor wait."""
        load = self._load()
        retry = self._retry_after_s(load)
        if load >= self.max_pending:
            raise BusyError(
                f"the service has {load} {self.name} computations queued or running, its limit"
                f" ({self._limit_name} = {self.max_pending}); retry in about {retry} s",
                retry,
            )
        mine = self._per_client.get(client, 0)
        waiting = self._waiting.count(client)
        over = waiting > 0 or mine >= self.client_pending_cap
        if over and (
            wait_s <= 0.0
            or waiting >= self.client_pending_cap
            or len(self._waiting) >= self.max_pending
        ):
            more = f" and {waiting} waiting for a place" if waiting else ""
            raise BusyError(
                f"this client has {mine} {self.name} computations queued or running{more}, its "
                f"share of the service ({self.client_pending_cap} of {self.max_pending}, "
                f"OMNIPLAN_CLIENT_MAX_SHARE); retry in about {retry} s",
                retry,
                reason="client",
            )
        expected = self._expected_wait_s(client, mine + waiting)
        if wait_s > 0.0 and expected > wait_s:
            retry = int(min(60, max(1, math.ceil(expected - wait_s))))
            raise BusyError(
                f"this client's {mine + waiting} {self.name} computations ahead would take about "
                f"{expected:.1f} s, more than the {wait_s:.1f} s this request can wait; retry in "
                f"about {retry} s",
                retry,
                reason="wait",
            )
        return over

    def _expected_wait_s(self, client: str, ahead: int) -> float:
        """When ``client``'s next task would start, with ``ahead`` of its tasks before it (s):
        they run at most ``client_running_cap`` at a time, and fewer when other clients share
        the workers (round-robin), each taking the client's own recent run time (every
        client's until one of its tasks has ended): another client's long tasks say nothing of
        how soon this client's own work ahead ends."""
        clients = len(self._per_client) + (0 if ahead else 1)
        lanes = max(1.0, min(self.client_running_cap, self.capacity / max(1, clients)))
        run_s = self._client_run_s.get(client, self._mean_run_s)
        return run_s * math.floor(ahead / lanes)

    def _ran(self, client: str, run_s: float) -> None:
        """Record a finished task's run time (s) in the recent means, the whole pool's and its
        client's (the ``MAX_CLIENTS_TIMED`` most recent clients are kept)."""
        self._mean_run_s = 0.8 * self._mean_run_s + 0.2 * run_s
        own = self._client_run_s.pop(client, None)
        self._client_run_s[client] = run_s if own is None else 0.8 * own + 0.2 * run_s
        while len(self._client_run_s) > MAX_CLIENTS_TIMED:
            self._client_run_s.popitem(last=False)

    def _retry_after_s(self, load: int) -> int:
        # The time for the work ahead to drain through the workers, from recent run times.
        return int(min(60, max(1, math.ceil(self._mean_run_s * (load + 1) / self.capacity))))

    def _forget_if_cancelled(self, task: _Task) -> None:
        if not task.future.cancelled():
            return
        with self._cv:
            if self._waiting.remove(task.client, task):
                return
            if self._queues.remove(task.client, task):
                self._release(task.client)

    def _release(self, client: str) -> None:
        count_down(self._per_client, client)
        self._promote()

    def _promote(self) -> None:
        """Move waiting tasks into the queue while there is room, round-robin over clients,
        each client's in arrival order and within its share."""
        while self._load() < self.max_pending:
            picked = self._waiting.pop_next(
                lambda c: self._per_client.get(c, 0) < self.client_pending_cap
            )
            if picked is None:
                return
            self._enqueue(picked[1])

    # the dispatching thread --------------------------------------------------------------------

    def _next(self) -> _Task | None:
        """The next task to run: round-robin over clients under their share of the workers."""
        if len(self._running) >= self.capacity:
            return None
        picked = self._queues.pop_next(
            lambda c: self._running_by_client.get(c, 0) < self.client_running_cap
        )
        return None if picked is None else picked[1]

    def _loop(self) -> None:
        while True:
            with self._cv:
                task = self._next()
                while task is None and not self._stopping:
                    self._cv.wait()
                    task = self._next()
                if self._stopping:
                    return
                # A requeued task's future is running already; a fresh one may be cancelled.
                if not task.future.running() and not task.future.set_running_or_notify_cancel():
                    self._release(task.client)  # cancelled while it was being picked
                    continue
                refused = self._start(task)
            if refused is not None:
                # Outside the lock: the future's callbacks may take their own locks (FairGate's,
                # an event loop's), and those holders call into this scheduler.
                task.future.set_exception(refused)

    def _start(self, task: _Task) -> RuntimeError | None:
        """Hand ``task`` to the pool (with the lock held, on the dispatching thread); the error
        to fail its future with if the pool was shut down under us (the service stopping) or is
        broken again after one replacement."""
        self._running[task] = None
        self._running_by_client[task.client] = self._running_by_client.get(task.client, 0) + 1
        task.started, task.requeue = time.monotonic(), False
        try:
            try:
                inner = self.executor.submit(task.fn, *task.args)
            except BrokenProcessPool:  # a worker died since the last task: a fresh pool, once
                self._replace(self._generation)
                inner = self.executor.submit(task.fn, *task.args)
        except RuntimeError as exc:  # shut down under us (service stopping), or broken again
            self._finished(task)
            self._release(task.client)  # its place in the client's count is free again
            return exc
        # (the pool it runs on: a retried task's is the fresh one, which its breaking replaces)
        task.generation = self._generation
        if task.kill_after_s is not None:
            task.timer = threading.Timer(task.kill_after_s, self._kill, args=(task,))
            task.timer.daemon = True
            task.timer.start()
        inner.add_done_callback(lambda f: self._done(task, f))
        return None

    def _finished(self, task: _Task) -> None:
        self._running.pop(task, None)
        count_down(self._running_by_client, task.client)
        if task.timer is not None:
            task.timer.cancel()

    def _done(self, task: _Task, inner: Future) -> None:
        with self._cv:
            if task not in self._running:
                return
            self._finished(task)
            if task.requeue and not self._stopping:
                self._queues.push(task.client, task, front=True)
                self._cv.notify_all()
                return
            self._release(task.client)
            self._ran(task.client, time.monotonic() - task.started)
            exc = inner.exception()
            if isinstance(exc, BrokenProcessPool) and not task.killed:
                self._replace(task.generation)
            self._cv.notify_all()
        if task.killed:
            return  # its future already holds the TaskTimeoutError
        if exc is None:
            task.future.set_result(inner.result())
        else:
            task.future.set_exception(exc)

    def _kill(self, task: _Task) -> None:
        """``task`` overran ``kill_after_s``: kill its pool, requeue the others running there."""
        with self._cv:
            if task not in self._running or self._stopping:
                return
            task.killed = True
            for other in self._running:
                if other is not task and other.generation == task.generation:
                    other.requeue = True
            self._replace(task.generation)
        log.warning("%s task stopped after %g s, its worker killed", self.name, task.kill_after_s)
        task.future.set_exception(TaskTimeoutError(float(task.kill_after_s or 0.0)))

    def _replace(self, generation: int) -> None:
        """A fresh pool if ``generation`` is still the current one (with the lock held). The old
        one is killed on a thread of its own: a broken pool's other workers may still run, and
        this may be the old pool's own management thread."""
        if generation != self._generation or self._stopping:
            return
        old, self.executor = self.executor, self._factory()
        self._generation += 1
        log.warning("%s pool replaced (a worker died or was killed)", self.name)
        threading.Thread(target=stop_pool, args=(old,), daemon=True).start()

    # lifecycle ----------------------------------------------------------------------------------

    def stop(self) -> None:
        """Fail queued tasks, kill the workers, end the dispatching thread."""
        with self._cv:
            self._stopping = True
            queued = self._waiting.drain() + self._queues.drain()
            running = list(self._running)
            self._cv.notify_all()
        for task in queued:
            if not task.future.cancel() and not task.future.done():
                task.future.set_exception(RuntimeError("the service is shutting down"))
        for task in running:
            if task.timer is not None:
                task.timer.cancel()
        stop_pool(self.executor)
        self._thread.join(10)
