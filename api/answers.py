"""The service process's copy of the plans its workers answered from a map's stored plans.

A fleet repeats its station-to-station queries, and each plan worker keeps a map's verified plans
(``planner.plan_cache``), but a repeated query that goes to the pool waits behind fresh plans
(each takes a worker for a second or more) and ships the map to a worker for a few milliseconds
of work. ``StoredAnswers`` keeps, in the service process, the results the workers reported as
stored (``api.worker.PlanReply.stored``): what every later identical query gets from them. The
same query again is answered at once, without the queue.

The key is everything such a result depends on: the prepared map's cache token (map content,
footprint, localisation settings, qualification version: ``api.store.cache_token``), the poses,
the options as the client gave them and the resolved vehicle profile. It is stricter than the
workers' key (a ``time_budget_s`` is part of it), so it never answers what a worker would not.

Bounded by the JSON size of the kept results (least recently used dropped first); a result larger
than the whole budget is not kept. Results are shared between answers: callers copy before they
change a result's top level and never change its nested values. Each is kept with its JSON text
(serialised once, when stored): a repeated query's plan row and reply are that text with the
answer's own ``compute_time_s`` (and ids) spliced in, so a hit costs the service process no
serialisation (a long route's result is megabytes of JSON).

Answering takes the service process's own CPU, which the plan pool's per-client share does not
bound; ``FairGate`` shares it out per client (see there), with the rest of a plan request's work
in the service process.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from starlette.concurrency import run_in_threadpool

from api.pool import BusyError, ClientQueues, count_down
from api.store import JSONWithText

R = TypeVar("R")


def answer_key(
    token: str,
    start: Mapping[str, Any],
    goal: Mapping[str, Any],
    options: Mapping[str, Any],
    vehicle: Mapping[str, Any] | None,
) -> str:
    """The key of a plan query on a prepared map (``token``); equal for equal requests."""
    return json.dumps([token, start, goal, options, vehicle], sort_keys=True, allow_nan=False)


@dataclass(frozen=True)
class KeptText:
    """A kept document's whole JSON text, sent as it is (``StoredAnswers.put_text``)."""

    text: str


@dataclass(frozen=True)
class StoredAnswer(KeptText):
    """A kept plan result and the JSON text of its fields other than ``compute_time_s``."""

    result: Mapping[str, Any]

    def answered_in(self, compute_time_s: float) -> JSONWithText:
        """The plan result as answered now: its ``compute_time_s`` this answer's, with its
        JSON."""
        body = self.text[1:-1]
        text = f'{{{body}{"," if body else ""}"compute_time_s":{json.dumps(compute_time_s)}}}'
        return JSONWithText({**self.result, "compute_time_s": compute_time_s}, text)


def _text(result: Mapping[str, Any]) -> str:
    kept = {k: v for k, v in result.items() if k != "compute_time_s"}
    return json.dumps(kept, separators=(",", ":"), allow_nan=False)


#: What one ``StoredAnswers`` keeps: plan results (``StoredAnswer``) or texts (``KeptText``).
K = TypeVar("K", bound=KeptText)


class StoredAnswers(Generic[K]):
    """A thread-safe LRU of plan results by ``answer_key`` (``put``), at most ``max_bytes`` of
    JSON; or of documents' JSON texts (``put_text``: the service keeps its territory and graph
    GeoJSON answers in one, by ETag). One kind per LRU: ``K``.

    The budget counts JSON text: all a kept text is, but a kept plan result is also kept parsed
    (``answered_in`` makes the answer's mapping from it), ~5x its JSON in memory (the example
    warehouse's 173 kB plan: 0.90 MB parsed, tracemalloc).

    Attributes:
        max_bytes: the budget (bytes of the results' JSON); 0 keeps nothing.
        hits, misses: lookups answered and not answered so far.
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = max_bytes
        self.hits = 0
        self.misses = 0
        self._results: OrderedDict[str, K] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._results)

    def __contains__(self, key: object) -> bool:
        """Whether ``key`` is kept now (neither a use nor a lookup: ``get`` counts those)."""
        with self._lock:
            return key in self._results

    @property
    def bytes(self) -> int:
        """JSON size of the kept results (bytes)."""
        return self._bytes

    def get(self, key: str) -> K | None:
        """The kept answer for ``key`` (now the most recently used), or ``None``."""
        with self._lock:
            found = self._results.get(key)
            if found is None:
                self.misses += 1
                return None
            self._results.move_to_end(key)
            self.hits += 1
            return found

    def put(self, key: str, result: Mapping[str, Any]) -> StoredAnswer | None:
        """Keep the plan ``result`` under ``key``, dropping the least recently used past the
        budget: the kept answer (its JSON text made), or ``None`` when it is not kept."""
        try:
            text = _text(result)
        except ValueError:  # a non-finite number: not JSON; the normal reply path answers it
            return None
        return self._keep(key, StoredAnswer(text, result))

    def put_text(self, key: str, text: str) -> KeptText | None:
        """Keep the JSON ``text`` of a document sent as it is (all of it, nothing parsed kept
        beside it) under ``key``, as ``put`` does."""
        return self._keep(key, KeptText(text))

    def _keep(self, key: str, kept: K) -> K | None:
        if len(kept.text) > self.max_bytes:
            return None
        with self._lock:
            old = self._results.pop(key, None)
            if old is not None:
                self._bytes -= len(old.text)
            self._results[key] = kept
            self._bytes += len(kept.text)
            while self._bytes > self.max_bytes:
                _, dropped = self._results.popitem(last=False)
                self._bytes -= len(dropped.text)
        return kept


class FairGate:
    """A per-client fair share of the service process's own work for plan requests.

    The plan pool's per-client share bounds the workers, not the service process: a request's
    look-ups (its map, vehicle and prepared map in the store) and an answer from stored plans
    (which needs no worker) with its write take the service process's CPU (one
    interpreter: its event loop, its threads, the store's writes). A client repeating its
    queries back to back would take it from everyone else. The gate lets at most ``slots`` of
    that work run at once, at most ``client_share`` of them (at least one) for one client; a
    client's further work waits in arrival order and is let in round-robin over clients as
    places free up (``api.pool.ClientQueues``), so another client's work never waits behind a
    flooding client's. What waits for something else (a map's preparation, a worker) holds no
    place. At most ``client_places`` of a client's calls are in the gate (running or waiting), at
    most ``max_waiting`` wait in all; past that ``run`` raises ``BusyError`` (reason ``"client"``
    for a client past its own bound: 429 ``client-busy``; ``"service"`` else: 503), and a call
    still waiting at its ``until`` raises it with reason ``"wait"`` (503).

    For one event loop's coroutines (not thread-safe). ``refused``: calls refused so far.
    """

    def __init__(
        self, slots: int, client_share: float, client_places: int, max_waiting: int
    ) -> None:
        self.slots = max(1, slots)
        self.client_cap = max(1, math.floor(client_share * self.slots))
        self.client_places = max(self.client_cap, client_places)
        self.max_waiting = max(0, max_waiting)
        self.refused = 0
        self._running: dict[str, int] = {}
        self._n_running = 0
        self._waiting: ClientQueues[asyncio.Future[None]] = ClientQueues()

    def in_gate(self, client: str) -> int:
        """``client``'s calls running or waiting."""
        return self._running.get(client, 0) + self._waiting.count(client)

    async def run(
        self, client: str, fn: Callable[..., R], *args: Any, until: float | None = None
    ) -> R:
        """``fn(*args)`` on the threadpool in one of ``client``'s places, waiting for one until
        ``until`` (``time.time()`` epoch s; ``None``: as long as it takes). The place is held
        until ``fn`` returns, also when the caller is cancelled meanwhile (its client went
        away): the thread goes on, and its work still counts."""
        await self._enter(client, until)
        try:
            work = asyncio.ensure_future(run_in_threadpool(fn, *args))
        except BaseException:
            self._leave(client)
            raise
        work.add_done_callback(lambda done: self._ended(client, done))
        return await asyncio.shield(work)

    def _ended(self, client: str, work: asyncio.Future[Any]) -> None:
        if not work.cancelled():
            work.exception()  # retrieved: a caller that went away does not read it
        self._leave(client)

    def _has_room(self, client: str) -> bool:
        return self._running.get(client, 0) < self.client_cap

    def _take(self, client: str) -> None:
        self._running[client] = self._running.get(client, 0) + 1
        self._n_running += 1

    async def _enter(self, client: str, until: float | None) -> None:
        if (
            self._n_running < self.slots
            and not self._waiting.count(client)
            and self._has_room(client)
        ):
            self._take(client)
            return
        self._refuse_past_bounds(client)
        turn: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiting.push(client, turn)
        timeout = None if until is None else max(0.0, until - time.time())
        try:
            await asyncio.wait_for(turn, timeout)
        except (asyncio.CancelledError, TimeoutError) as exc:
            if turn.done() and not turn.cancelled():  # let in just as it stopped waiting
                self._leave(client)
            else:
                self._waiting.remove(client, turn)
            if isinstance(exc, TimeoutError):
                self.refused += 1
                raise BusyError(
                    f"this request waited {timeout:.1f} s, its deadline, for a place in its "
                    "client's share of the service process; retry in about 1 s",
                    1,
                    reason="wait",
                ) from None
            raise

    def _refuse_past_bounds(self, client: str) -> None:
        mine = self.in_gate(client)
        if mine < self.client_places and len(self._waiting) < self.max_waiting:
            return
        self.refused += 1
        if mine >= self.client_places:
            raise BusyError(
                f"this client has {mine} plan requests in the service process (look-ups, "
                f"answers from stored plans), its share ({self.client_places}, from "
                "OMNIPLAN_CLIENT_MAX_SHARE and OMNIPLAN_MAX_QUEUED_PLANS); retry in about 1 s",
                1,
                reason="client",
            )
        raise BusyError(
            f"{len(self._waiting)} plan requests are waiting for the service process, its "
            f"limit (OMNIPLAN_MAX_QUEUED_PLANS = {self.max_waiting}); retry in about 1 s",
            1,
        )

    def _leave(self, client: str) -> None:
        count_down(self._running, client)
        self._n_running -= 1
        self._promote()

    def _promote(self) -> None:
        """Give free places to waiting calls, round-robin over clients under their share."""
        while self._n_running < self.slots:
            picked = self._waiting.pop_next(self._has_room)
            if picked is None:
                return
            client, turn = picked
            if turn.cancelled():  # its caller went away (or its wait ended) meanwhile
                continue
            self._take(client)
            turn.set_result(None)
