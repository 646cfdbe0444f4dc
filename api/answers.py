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
change a result's top level and never change its nested values.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any


def answer_key(
    token: str,
    start: Mapping[str, Any],
    goal: Mapping[str, Any],
    options: Mapping[str, Any],
    vehicle: Mapping[str, Any] | None,
) -> str:
    """The key of a plan query on a prepared map (``token``); equal for equal requests."""
    return json.dumps([token, start, goal, options, vehicle], sort_keys=True, allow_nan=False)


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
        self._results: OrderedDict[str, tuple[Mapping[str, Any], int]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._results)

    @property
    def bytes(self) -> int:
        """JSON size of the kept results (bytes)."""
        return self._bytes

    def get(self, key: str) -> Mapping[str, Any] | None:
        """The kept result for ``key`` (now the most recently used), or ``None``."""
        with self._lock:
            found = self._results.get(key)
            if found is None:
                self.misses += 1
                return None
            self._results.move_to_end(key)
            self.hits += 1
            return found[0]

    def put(self, key: str, result: Mapping[str, Any]) -> None:
        """Keep ``result`` under ``key``, dropping the least recently used past the budget."""
        size = len(json.dumps(result))
        if size > self.max_bytes:
            return
        with self._lock:
            old = self._results.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            self._results[key] = (result, size)
            self._bytes += size
            while self._bytes > self.max_bytes:
                _, (_, dropped) = self._results.popitem(last=False)
                self._bytes -= dropped
