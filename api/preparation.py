"""Preparing a stored map (territory + weighted skeleton): once, shared, bounded.

The one "prepare the map if it is missing" path of the service, used by every route that needs a
prepared map and by the batch runner. ``Preparations.start`` answers the stored record when there
is one; otherwise it starts ONE preparation per prepared key (map content + vehicle + localisation
settings) and hands every caller that needs that key the same future (single-flight). The work
runs on a pool of its own (``OMNIPLAN_PREPARE_WORKERS`` processes, at a lower CPU priority than
the plan workers), so preparations cannot take the workers that plans run on. A caller that stops
waiting does not stop the preparation: it finishes into the store, so the retry finds it. Its
budget (``OMNIPLAN_PREPARE_BUDGET_S``) is hard: past it the worker is killed, and the failure is
remembered for ``failure_ttl_s`` so that retries of a map too large to prepare answer at once
instead of starting it again.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from api import worker
from api.pool import Scheduler, TaskTimeoutError
from api.store import GeoJSONColumns, MapRow, PreparedRow, Store

log = logging.getLogger("omniplan.api")


class PreparationError(Exception):
    """A map could not be prepared.

    Attributes:
        kind: ``map`` (the map itself is unusable), ``budget`` (it took longer than the budget),
            ``worker-lost`` (the worker died; retrying may work), ``gone`` (the map was deleted).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


def stored_key(row: MapRow, vehicle: dict[str, Any] | None = None) -> str:
    """The prepared key of a stored map for ``vehicle``'s footprint (a resolved profile mapping;
    ``None`` = the seed's), with the map's own localisation settings."""
    from planner.maps import LocalisationSettings
    from planner.pipeline import footprint_vehicle
    from planner.prepared_key import prepared_key

    loc = row.map_json.get("localisation") if isinstance(row.map_json, dict) else None
    settings = LocalisationSettings(**loc) if isinstance(loc, dict) else None
    profile = worker.vehicle_profile(vehicle)
    footprint = footprint_vehicle(profile.vehicle if profile is not None else None)
    return prepared_key(row.content_hash, footprint, settings)


#: How many (map content, vehicle) pairs' prepared keys ``Preparations`` remembers.
_KNOWN_KEYS = 4096


class Preparations:
    """Single-flight preparation of stored maps (see the module docstring).

    Args:
        store: where prepared records are read and written.
        scheduler: the preparation pool.
        budget_s: wall time one preparation may take (s) before its worker is killed.
        failure_ttl_s: how long a failed preparation is answered from memory (s).
    """

    def __init__(
        self, store: Store, scheduler: Scheduler, budget_s: float, failure_ttl_s: float = 600.0
    ) -> None:
        self.store = store
        self.scheduler = scheduler
        self.budget_s = budget_s
        self.failure_ttl_s = failure_ttl_s
        self._lock = threading.Lock()
        self._in_flight: dict[str, tuple[Future, float]] = {}
        self._failed: dict[str, tuple[float, PreparationError]] = {}
        # (content hash, vehicle JSON) -> stored_key: a pure function of the map's content (its
        # hash covers its localisation settings), so it never goes stale; least recent dropped.
        self._keys: OrderedDict[tuple[str, str], str] = OrderedDict()

    def key_of(self, row: MapRow, vehicle: dict[str, Any] | None = None) -> str:
        """``stored_key(row, vehicle)``, remembered for ``known_token``."""
        key = stored_key(row, vehicle)
        known = (row.content_hash, _vehicle_text(vehicle))
        with self._lock:
            self._keys[known] = key
            self._keys.move_to_end(known)
            while len(self._keys) > _KNOWN_KEYS:
                self._keys.popitem(last=False)
        return key

    def known_token(self, content_hash: str, vehicle: dict[str, Any] | None) -> str | None:
        """The cache token of the stored preparation of a map with ``content_hash`` for
        ``vehicle``, read without the map's JSON or the payload; ``None`` when it is not stored
        or its key is not known here yet (``key_of`` has not run for them: read the map)."""
        pair = (content_hash, _vehicle_text(vehicle))
        with self._lock:
            key = self._keys.get(pair)
            if key is not None:
                self._keys.move_to_end(pair)  # used: the least recently used are dropped
        return None if key is None else self.store.prepared_token(key)

    def started_at(self, key: str) -> float | None:
        """``time.monotonic()`` when the preparation of ``key`` started, if one runs."""
        with self._lock:
            entry = self._in_flight.get(key)
            return entry[1] if entry else None

    def stored(
        self, row: MapRow, vehicle: dict[str, Any] | None = None, geojson: GeoJSONColumns = True
    ) -> PreparedRow | None:
        """The stored record, with the GeoJSON columns ``geojson`` names read
        (``Store.get_prepared``)."""
        return self.store.get_prepared(self.key_of(row, vehicle), geojson)

    def start(
        self,
        row: MapRow,
        client: str,
        vehicle: dict[str, Any] | None = None,
        wait_s: float = 0.0,
    ) -> Future:
        """A future of the map's ``PreparedRow`` for ``vehicle``'s footprint (done at once when
        it is stored already).

        ``wait_s`` > 0: how long the caller can wait for a new preparation to start (s); over
        ``client``'s share of the preparation queue it then waits for a place
        (``Scheduler.submit``), and once started it goes on whether the caller still waits.

        The future fails with ``PreparationError``. Raises ``pool.BusyError`` when the preparation
        pool is full, or ``client`` is over its share and cannot wait (a preparation already
        under way is joined whatever the load).
        """
        key = self.key_of(row, vehicle)
        prep = self.store.get_prepared(key)
        if prep is not None:
            return _done(prep)
        with self._lock:
            entry = self._in_flight.get(key)
            if entry is not None:
                return entry[0]
            failed = self._failed.get(key)
            if failed is not None and failed[0] > time.monotonic():
                return _failed(failed[1])
            shared: Future = Future()
            shared.set_running_or_notify_cancel()  # nobody may cancel work others share
            inner = self.scheduler.submit(
                client,
                worker.prepare_task,
                key,
                row.map_json,
                vehicle,
                kill_after_s=self.budget_s,
                wait_s=wait_s,
            )
            self._in_flight[key] = (shared, time.monotonic())
        inner.add_done_callback(lambda f: self._finish(key, row.id, f, shared))
        return shared

    def _finish(self, key: str, map_id: str, inner: Future, shared: Future) -> None:
        outcome: Any
        try:
            outcome = self._outcome(key, map_id, inner)
        except Exception as exc:  # a store failure must still release the waiters
            log.exception("storing the preparation of map %s failed", map_id)
            outcome = PreparationError("internal", f"storing the prepared map failed: {exc}")
        with self._lock:
            self._in_flight.pop(key, None)
            if isinstance(outcome, PreparationError) and outcome.kind in ("map", "budget"):
                self._failed[key] = (time.monotonic() + self.failure_ttl_s, outcome)
                self._expire_failures()
        if isinstance(outcome, PreparationError):
            shared.set_exception(outcome)
        else:
            shared.set_result(outcome)

    def _outcome(self, key: str, map_id: str, inner: Future) -> PreparedRow | PreparationError:
        exc = inner.exception()
        if isinstance(exc, TaskTimeoutError):
            return PreparationError(
                "budget",
                f"preparing this map (territory and skeleton) took longer than its budget of "
                f"{self.budget_s:g} s (OMNIPLAN_PREPARE_BUDGET_S) and was stopped; simplify the "
                "map (a smaller area, fewer obstacles, a coarser localisation.grid_resolution_m) "
                "or raise the budget",
            )
        if isinstance(exc, BrokenProcessPool):
            return PreparationError(
                "worker-lost",
                "the worker preparing this map stopped unexpectedly (killed or out of memory)",
            )
        if exc is not None:
            log.error("preparing map %s failed: %r", map_id, exc)
            return PreparationError("internal", "internal error while preparing the map")
        out = inner.result()
        if "error" in out:
            return PreparationError("map", str(out["error"]["detail"]))
        rec = out["prepared"]
        self.store.put_prepared(
            key, map_id, rec["payload"], rec["territory_geojson"], rec["graph_geojson"]
        )
        prep = self.store.get_prepared(key)
        if prep is None:
            return PreparationError("gone", f"map {map_id!r} was deleted while it was prepared")
        return prep

    def _expire_failures(self) -> None:
        now = time.monotonic()
        for key in [k for k, (until, _) in self._failed.items() if until <= now]:
            del self._failed[key]


def _vehicle_text(vehicle: dict[str, Any] | None) -> str:
    return json.dumps(vehicle, sort_keys=True)


def _done(value: Any) -> Future:
    fut: Future = Future()
    fut.set_result(value)
    return fut


def _failed(exc: BaseException) -> Future:
    fut: Future = Future()
    fut.set_exception(exc)
    return fut
