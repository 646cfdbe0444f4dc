"""FastAPI dependencies shared by the routers: the service context, the store, map lookup."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from starlette.concurrency import run_in_threadpool

from api.app import Service, api_key_matches
from api.pool import BusyError
from api.preparation import PreparationError, stored_key
from api.problems import ProblemError, map_not_found
from api.store import GeoJSONColumns, MapRow, PreparedRow, Store, cache_token

log = logging.getLogger("omniplan.api")


def service(request: Request) -> Service:
    return request.app.state.service


def store(request: Request) -> Store:
    return request.app.state.service.store


def require_map(request: Request, map_id: str) -> MapRow:
    """The stored map ``map_id`` or a 404 problem."""
    return _found(store(request).get_map(map_id), map_id)


def require_map_head(request: Request, map_id: str) -> MapRow:
    """The stored map ``map_id`` without its map JSON and summary (``Store.get_map``), or a
    404 problem."""
    return _found(store(request).get_map(map_id, geometry=False), map_id)


def _found(row: MapRow | None, map_id: str) -> MapRow:
    if row is None:
        raise map_not_found(map_id)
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


def client_id(request: Request) -> str:
    """Who a request counts against for fairness: the ``client_header`` value when the service
    is configured to trust one (set by its reverse proxy), else the peer's IP address."""
    header = service(request).settings.client_header
    if header:
        value = request.headers.get(header, "").split(",")[0].strip()
        if value:
            return "h:" + value[:200]
    return "ip:" + (request.client.host if request.client else "unknown")


def busy_problem(exc: BusyError) -> ProblemError:
    """``Retry-After`` problems: 429 ``client-busy`` for a client over its share whose waiting
    places are taken too, else 503 ``busy`` (a full queue, or a wait past the deadline)."""
    if exc.reason == "client":
        return ProblemError(
            429,
            f"Too many requests from this client at once: {exc.detail}.",
            kind="client-busy",
            headers={"Retry-After": str(exc.retry_after_s)},
        )
    return ProblemError(
        503,
        f"The service is busy: {exc.detail}.",
        kind="busy",
        headers={"Retry-After": str(exc.retry_after_s)},
    )


async def run_with_deadline(
    request: Request,
    fn: Callable[..., Any],
    *args: Any,
    deadline_s: float | None = None,
    deadline_at_s: float | None = None,
) -> Any:
    """Run ``fn(*args)`` on the plan pool (off the event loop), fairly among clients.

    503 (``busy``) when the pool's queue is full or the wait would outlast the deadline; queued
    and running work both count, a running task until it ends. Over its client's share of the
    queue the task waits for a place within the deadline (429 ``client-busy`` once the client's
    waiting places are taken too; ``api.pool.Scheduler``). 504 past the deadline:
    ``deadline_at_s`` (absolute, see ``deadline_at``) when given, else ``deadline_s`` (default
    ``plan_deadline_s``) from now; a task still queued then leaves the queue, a running one
    stops at its own deadline. A worker process that died is replaced and the call retried once
    (within the same deadline).
    """
    svc = service(request)
    deadline = svc.settings.plan_deadline_s if deadline_s is None else deadline_s
    ends_at = time.time() + deadline if deadline_at_s is None else deadline_at_s
    client = client_id(request)
    for attempt in (1, 2):
        try:
            future = svc.plans.submit(client, fn, *args, wait_s=ends_at - time.time())
        except BusyError as exc:
            raise busy_problem(exc) from None
        try:
            return await asyncio.wait_for(
                asyncio.shield(asyncio.wrap_future(future)), timeout=max(ends_at - time.time(), 0)
            )
        except BrokenProcessPool:
            if attempt == 2:
                raise ProblemError(
                    503,
                    "The planning worker stopped unexpectedly; retry the request.",
                    kind="worker-lost",
                    headers={"Retry-After": "2"},
                ) from None
        except TimeoutError:
            future.cancel()
            raise ProblemError(
                504,
                f"The computation did not finish within the deadline of {deadline:g} s "
                "(OMNIPLAN_PLAN_DEADLINE_S); try a smaller map or fewer candidates.",
                kind="deadline-exceeded",
            ) from None
        except asyncio.CancelledError:  # the client went away: free its place in the queue
            future.cancel()
            raise
    raise AssertionError("unreachable")


def map_problem(detail: str) -> ProblemError:
    return ProblemError(422, detail, kind="invalid-map")


@dataclass(frozen=True)
class Prepared:
    """A map's stored per-map work.

    Attributes:
        key: store key (``api.preparation.stored_key``); token: the workers' cache key for
            ``payload`` (differs once the graph has been qualified).
        territory_geojson, graph_geojson: ``None`` when asked for without them.
    """

    key: str
    token: str
    payload: bytes
    territory_geojson: dict[str, Any] | None
    graph_geojson: dict[str, Any] | None
    qualification: dict[str, Any] | None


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


def _check_preparing_read(request: Request) -> None:
    """A read that would start a preparation is an expensive request: with an API key set it
    needs the key too (``key_for_preparing_reads``), even while reads are open."""
    settings = service(request).settings
    if (
        settings.api_key is None
        or request.method not in ("GET", "HEAD")
        or not settings.key_for_preparing_reads
    ):
        return
    headers = {k.lower(): v for k, v in request.headers.raw}
    if not api_key_matches(headers, settings.api_key.get_secret_value().encode()):
        raise ProblemError(
            401,
            "This map is not prepared yet, and preparing it (territory and skeleton) is "
            "expensive: this read needs the service's API key ('Authorization: Bearer <key>' "
            "or 'X-API-Key: <key>') until the map is prepared.",
            kind="unauthorised",
            headers={"WWW-Authenticate": 'Bearer realm="omniplan"'},
        )


def etag_matches(if_none_match: str | None, etag: str) -> bool:
    """Whether an ``If-None-Match`` header value names ``etag`` (RFC 9110 §13.1.2): ``*``, or a
    comma-separated list of entity tags compared weakly (``W/"x"`` names ``"x"``). Anything
    else, malformed values included, names nothing: the full answer is sent."""
    if not if_none_match:
        return False
    value = if_none_match.strip()
    if value == "*":
        return True
    opaque = etag.removeprefix("W/")
    return any(tag.strip().removeprefix("W/") == opaque for tag in value.split(","))


_PREPARATION_STATUS = {"map": 422, "budget": 422, "gone": 404}


def prepared_now(
    request: Request,
    row: MapRow,
    vehicle: dict[str, Any] | None = None,
    geojson: GeoJSONColumns = True,
) -> Prepared | None:
    """The map's stored preparation for ``vehicle``'s footprint, or ``None`` when it is not
    stored yet (a blocking store read: call it off the event loop). ``geojson`` as for
    ``ensure_prepared``."""
    prep = service(request).preparations.stored(row, vehicle, geojson)
    return None if prep is None else _prepared(prep, geojson)


async def ensure_prepared(
    request: Request,
    row: MapRow,
    vehicle: dict[str, Any] | None = None,
    geojson: GeoJSONColumns = True,
) -> Prepared:
    """The prepared territory and graph of a map for ``vehicle``'s footprint (a resolved
    profile mapping; ``None`` = the seed's): ``api.preparation``, once, shared.

    ``geojson``: which of the territory and graph GeoJSON to read (``Store.get_prepared``; a
    plan needs only the payload, decoding them cost a plan request more than a cached plan
    does); the others are ``None``. Not stored yet: ``wait_prepared``.
    """
    prep = await off_loop(prepared_now, request, row, vehicle, geojson)
    return prep if prep is not None else await wait_prepared(request, row, vehicle, geojson)


async def wait_prepared(
    request: Request,
    row: MapRow,
    vehicle: dict[str, Any] | None = None,
    geojson: GeoJSONColumns = True,
    until: float | None = None,
) -> Prepared:
    """Start the map's preparation (or join the one under way) and wait for it, until the
    request's deadline ``until`` (``time.time()`` epoch s; ``None``: ``deadline_at`` now).

    Over its client's share of the preparation queue the preparation waits for a place within
    the request's deadline, as a plan does (429 ``client-busy`` once the client's waiting places
    are taken too; 503 ``busy`` when the pool is full or its expected start lies past the
    deadline). A preparation that outlasts this request's deadline goes on into the store; the
    request gets 503 ``map-preparing`` with a ``Retry-After``.
    """
    svc = service(request)
    preps = svc.preparations
    _check_preparing_read(request)
    deadline_s = max(0.0, (deadline_at(request) if until is None else until) - time.time())
    try:
        shared = await off_loop(preps.start, row, client_id(request), vehicle, deadline_s)
    except BusyError as exc:
        raise busy_problem(exc) from None
    try:
        prep = await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(shared)), deadline_s)
    except TimeoutError:
        raise _still_preparing(request, row, vehicle) from None
    except PreparationError as exc:
        status = _PREPARATION_STATUS.get(exc.kind, 503)
        kind = {"map": "invalid-map", "budget": "preparation-budget"}.get(exc.kind, exc.kind)
        headers = {"Retry-After": "5"} if status == 503 else None
        raise ProblemError(status, exc.detail, kind=kind, headers=headers) from None
    return _prepared(prep, geojson)


def _prepared(prep: PreparedRow, geojson: GeoJSONColumns) -> Prepared:
    return Prepared(
        key=prep.key,
        token=cache_token(prep),
        payload=prep.payload,
        territory_geojson=prep.territory_geojson if geojson in (True, "territory") else None,
        graph_geojson=prep.graph_geojson if geojson in (True, "graph") else None,
        qualification=prep.qualification,
    )


def _still_preparing(request: Request, row: MapRow, vehicle: dict[str, Any] | None) -> ProblemError:
    preps = service(request).preparations
    started = preps.started_at(stored_key(row, vehicle))
    elapsed = 0.0 if started is None else time.monotonic() - started
    retry = int(max(1, min(60, preps.budget_s - elapsed)))
    return ProblemError(
        503,
        f"Map {row.id!r} is being prepared (territory and skeleton; running for {elapsed:.0f} s "
        f"of its budget of {preps.budget_s:g} s, OMNIPLAN_PREPARE_BUDGET_S). It is stored when "
        "done: retry this request later.",
        kind="map-preparing",
        headers={"Retry-After": str(retry)},
    )
