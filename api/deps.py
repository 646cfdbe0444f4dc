"""FastAPI dependencies shared by the routers: the service context, the store, map lookup."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from starlette.concurrency import run_in_threadpool

from api.app import Service
from api.problems import ProblemError
from api.store import MapRow, Store, cache_token

log = logging.getLogger("omniplan.api")


def service(request: Request) -> Service:
    return request.app.state.service


def store(request: Request) -> Store:
    return request.app.state.service.store


def require_map(request: Request, map_id: str) -> MapRow:
    """The stored map ``map_id`` or a 404 problem."""
    row = store(request).get_map(map_id)
    if row is None:
        raise ProblemError(
            404,
            f"There is no map with id {map_id!r}; create one with POST /v1/maps.",
            kind="map-not-found",
        )
    return row


async def off_loop(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run a blocking call (a store read or write) on the threadpool from an ``async`` handler.

    While another process holds the SQLite write lock a store write waits up to the busy
    timeout; on the event loop that wait would stall every request, ``/livez`` included.
    """
    return await run_in_threadpool(fn, *args, **kwargs)


def deadline_at(request: Request, deadline_s: float | None = None) -> float:
    """The absolute deadline (``time.time()`` epoch s) of a computation submitted now:
    ``deadline_s`` (default ``plan_deadline_s``) from this instant. Pass the same value to
    ``run_with_deadline(deadline_at_s=...)`` and to the worker task, so the worker stops when
    the client gets its 504, however long the task waited in the pool queue."""
    svc = service(request)
    return time.time() + (svc.settings.plan_deadline_s if deadline_s is None else deadline_s)


async def run_with_deadline(
    request: Request,
    fn: Callable[..., Any],
    *args: Any,
    deadline_s: float | None = None,
    deadline_at_s: float | None = None,
    on_late_result: Callable[[Any], None] | None = None,
) -> Any:
    """Run ``fn(*args)`` on the plan pool (off the event loop).

    503 when ``max_queued_plans`` computations are already waiting or running in this process;
    504 past the deadline: ``deadline_at_s`` (absolute, see ``deadline_at``) when given, else
    ``deadline_s`` (default ``plan_deadline_s``) from the submission of each attempt. With
    ``on_late_result``, work that misses the deadline is not abandoned: the callback receives
    its result when it arrives (so a retry finds it cached). A pool broken by a dead worker
    process is replaced and the call retried once (within the same absolute deadline).
    """
    svc = service(request)
    deadline = svc.settings.plan_deadline_s if deadline_s is None else deadline_s
    if svc.in_flight >= svc.settings.max_queued_plans:
        raise ProblemError(
            503,
            f"The service is computing {svc.in_flight} requests already "
            "(OMNIPLAN_MAX_QUEUED_PLANS); retry shortly.",
            kind="busy",
            headers={"Retry-After": "2"},
        )
    svc.in_flight += 1
    try:
        for attempt in (1, 2):
            future = svc.submit_plan(fn, *args)
            try:
                waiter = asyncio.wrap_future(future)
                if on_late_result is not None:
                    # Shielded: the timeout must not cancel work whose result is still wanted.
                    waiter = asyncio.shield(waiter)
                timeout = deadline if deadline_at_s is None else deadline_at_s - time.time()
                return await asyncio.wait_for(waiter, timeout=max(timeout, 0.0))
            except BrokenProcessPool:
                svc.replace_plan_executor()
                if attempt == 2:
                    raise ProblemError(
                        503,
                        "The planning worker stopped unexpectedly; retry the request.",
                        kind="worker-lost",
                        headers={"Retry-After": "2"},
                    ) from None
            except TimeoutError:
                if on_late_result is None:
                    future.cancel()
                else:
                    future.add_done_callback(_deliver_late(on_late_result))
                raise ProblemError(
                    504,
                    f"The computation did not finish within the deadline of {deadline:g} s "
                    "(OMNIPLAN_PLAN_DEADLINE_S); try a smaller map or fewer candidates.",
                    kind="deadline-exceeded",
                ) from None
    finally:
        svc.in_flight -= 1
    raise AssertionError("unreachable")


def _deliver_late(callback: Callable[[Any], None]) -> Callable[[Any], None]:
    def done(future: Any) -> None:
        if future.cancelled() or future.exception() is not None:
            return
        try:
            callback(future.result())
        except Exception:  # a late store write must never take the pool's thread down
            log.exception("storing a late result failed")

    return done


def map_problem(detail: str) -> ProblemError:
    return ProblemError(422, detail, kind="invalid-map")


@dataclass(frozen=True)
class Prepared:
    """A map's stored per-map work.

    Attributes:
        key: store key (hash of map + vehicle); token: the workers' cache key for ``payload``
            (differs once the graph has been qualified).
        territory_geojson, graph_geojson: ``None`` when asked for without them.
    """

    key: str
    token: str
    payload: bytes
    territory_geojson: dict[str, Any] | None
    graph_geojson: dict[str, Any] | None
    qualification: dict[str, Any] | None

    def __iter__(self) -> Iterator[Any]:
        # Unpacks as the earlier (key, payload, territory, graph) tuple other routers use.
        return iter((self.token, self.payload, self.territory_geojson, self.graph_geojson))


def resolve_vehicle(request: Request, value: str | dict[str, Any] | None) -> dict[str, Any] | None:
    """A plan's or batch's ``vehicle``: a stored profile's id or an inline profile object →
    the resolved profile mapping (``None`` = the seed vehicle); 404 / 422 problems else."""
    from dynamics.profile import ProfileError, profile_from_mapping

    if value is None:
        return None
    if isinstance(value, str):
        row = store(request).get_vehicle(value)
        if row is None:
            raise ProblemError(
                404,
                f"There is no vehicle with id {value!r}; store one with POST /v1/vehicles.",
                kind="vehicle-not-found",
            )
        return row.profile_json
    try:
        return profile_from_mapping(value).to_mapping()
    except ProfileError as exc:
        raise ProblemError(
            422, f"vehicle: {exc}", kind="invalid-vehicle", field=f"vehicle.{exc.field}"
        ) from None


async def ensure_prepared(
    request: Request, row: MapRow, vehicle: dict[str, Any] | None = None, geojson: bool = True
) -> Prepared:
    """The prepared territory and graph of a map for ``vehicle``'s footprint (a resolved
    profile mapping; ``None`` = the seed's), computed once (in the pool) if needed.

    ``geojson=False``: without the territory and graph GeoJSON (a plan needs only the payload;
    decoding them cost a plan request more than a cached plan does).
    """
    from api import worker

    st = store(request)
    key = worker.prepared_key(row.content_hash, vehicle)
    prep = await off_loop(st.get_prepared, key, geojson)
    if prep is None:

        def keep(out: dict[str, Any]) -> None:
            if "prepared" in out:
                rec = out["prepared"]
                st.put_prepared(
                    key, row.id, rec["payload"], rec["territory_geojson"], rec["graph_geojson"]
                )

        # A preparation that misses the deadline is still stored when it finishes.
        out = await run_with_deadline(
            request, worker.prepare_task, key, row.map_json, vehicle, on_late_result=keep
        )
        if "error" in out:
            raise map_problem(out["error"]["detail"])
        await off_loop(keep, out)
        prep = await off_loop(st.get_prepared, key, geojson)
        if prep is None:  # the map was deleted meanwhile
            raise ProblemError(404, f"map {row.id!r} was deleted", kind="map-not-found")
    return Prepared(
        key=key,
        token=cache_token(prep),
        payload=prep.payload,
        territory_geojson=prep.territory_geojson if geojson else None,
        graph_geojson=prep.graph_geojson if geojson else None,
        qualification=prep.qualification,
    )
