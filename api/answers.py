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
bound; ``FairGate`` shares it out per client (see there).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import threading
from collections import OrderedDict, deque
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass
from typing import Any

from api.pool import BusyError
from api.store import JSONWithText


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
class StoredAnswer:
    """A kept result and the JSON text of its fields other than ``compute_time_s``."""

    result: Mapping[str, Any]
    text: str

    def answered_in(self, compute_time_s: float) -> JSONWithText:
        """The result as answered now: its ``compute_time_s`` this answer's, with its JSON."""
        body = self.text[1:-1]
        text = f'{{{body}{"," if body else ""}"compute_time_s":{json.dumps(compute_time_s)}}}'
        return JSONWithText({**self.result, "compute_time_s": compute_time_s}, text)


def _text(result: Mapping[str, Any]) -> str:
    kept = {k: v for k, v in result.items() if k != "compute_time_s"}
    return json.dumps(kept, separators=(",", ":"), allow_nan=False)


class StoredAnswers:
    """A thread-safe LRU of plan results by ``answer_key``, at most ``max_bytes`` of JSON.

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
        self._results: OrderedDict[str, StoredAnswer] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._results)

    @property
    def bytes(self) -> int:
        """JSON size of the kept results (bytes)."""
        return self._bytes

    def get(self, key: str) -> StoredAnswer | None:
        """The kept answer for ``key`` (now the most recently used), or ``None``."""
        with self._lock:
            found = self._results.get(key)
            if found is None:
                self.misses += 1
                return None
            self._results.move_to_end(key)
            self.hits += 1
            return found

    def put(self, key: str, result: Mapping[str, Any]) -> None:
        """Keep ``result`` under ``key``, dropping the least recently used past the budget."""
        try:
            text = _text(result)
        except ValueError:  # a non-finite number: not JSON; the normal reply path answers it
            return
        if len(text) > self.max_bytes:
            return
        with self._lock:
            old = self._results.pop(key, None)
            if old is not None:
                self._bytes -= len(old.text)
            self._results[key] = StoredAnswer(result, text)
            self._bytes += len(text)
            while self._bytes > self.max_bytes:
                _, dropped = self._results.popitem(last=False)
                self._bytes -= len(dropped.text)


class FairGate:
    """A per-client fair share of the service process's own work (answering stored answers).

    A stored answer needs no worker, so the plan pool's per-client share does not limit it: a
    client repeating its queries back to back would take the service process's CPU (its event
    loop, its threads, the store's writes) from everyone else. The gate lets at most ``slots``
    answers run at once, at most ``client_share`` of them (at least one) for one client; a
    client's further answers wait in arrival order and are let in round-robin over clients as
    places free up, so another client's answer never waits behind a flooding client's. At most
    ``client_places`` of a client's answers are in the gate (running or waiting), at most
    ``max_waiting`` wait in all; past that ``place`` raises ``BusyError`` (reason ``"client"``
    for a client past its own bound: 429 ``client-busy``; ``"service"`` else: 503).

    For one event loop's coroutines (not thread-safe). ``refused``: answers refused so far.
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
        self._waiting: OrderedDict[str, deque[asyncio.Future[None]]] = OrderedDict()
        self._n_waiting = 0

    def in_gate(self, client: str) -> int:
        """``client``'s answers running or waiting."""
        return self._running.get(client, 0) + len(self._waiting.get(client, ()))

    @contextlib.asynccontextmanager
    async def place(self, client: str) -> AsyncIterator[None]:
        """Hold one of ``client``'s places while its answer is made (waiting for it if need be)."""
        if (
            self._n_running < self.slots
            and not self._waiting.get(client)
            and self._has_room(client)
        ):
            self._take(client)
        else:
            await self._wait(client)
        try:
            yield
        finally:
            self._leave(client)

    def _has_room(self, client: str) -> bool:
        return self._running.get(client, 0) < self.client_cap

    def _take(self, client: str) -> None:
        self._running[client] = self._running.get(client, 0) + 1
        self._n_running += 1

    async def _wait(self, client: str) -> None:
        mine = self.in_gate(client)
        if mine >= self.client_places or self._n_waiting >= self.max_waiting:
            self.refused += 1
            if mine >= self.client_places:
                raise BusyError(
                    f"this client has {mine} answers from stored plans in progress, its share of "
                    f"the service process ({self.client_places}, from OMNIPLAN_CLIENT_MAX_SHARE "
                    "and OMNIPLAN_MAX_QUEUED_PLANS); retry in about 1 s",
                    1,
                    reason="client",
                )
            raise BusyError(
                f"{self._n_waiting} answers from stored plans are waiting for the service "
                f"process, its limit (OMNIPLAN_MAX_QUEUED_PLANS = {self.max_waiting}); retry in "
                "about 1 s",
                1,
            )
        turn: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiting.setdefault(client, deque()).append(turn)
        self._n_waiting += 1
        try:
            await turn
        except asyncio.CancelledError:  # the caller went away: its place is freed or given on
            if turn.done() and not turn.cancelled():
                self._leave(client)
            else:
                self._drop_waiter(client, turn)
            raise

    def _drop_waiter(self, client: str, turn: asyncio.Future[None]) -> None:
        queue = self._waiting.get(client)
        if queue is not None and turn in queue:
            queue.remove(turn)
            self._n_waiting -= 1
            if not queue:
                del self._waiting[client]

    def _leave(self, client: str) -> None:
        left = self._running.get(client, 0) - 1
        if left > 0:
            self._running[client] = left
        else:
            self._running.pop(client, None)
        self._n_running -= 1
        self._promote()

    def _promote(self) -> None:
        """Give free places to waiting answers, round-robin over clients under their share."""
        moved = True
        while moved and self._n_running < self.slots and self._waiting:
            moved = False
            for client in list(self._waiting):
                if self._n_running >= self.slots:
                    break
                if not self._has_room(client):
                    continue
                queue = self._waiting[client]
                turn = queue.popleft()
                self._n_waiting -= 1
                if not queue:
                    del self._waiting[client]
                else:
                    self._waiting.move_to_end(client)
                moved = True
                if turn.cancelled():  # its caller went away; it leaves the gate by itself
                    continue
                self._take(client)
                turn.set_result(None)
