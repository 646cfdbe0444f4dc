"""FastAPI dependencies shared by the routers: the service context, the store, map lookup."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from fastapi import Request

from api.app import Service
from api.problems import ProblemError
from api.store import MapRow, Store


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


async def run_with_deadline(
    request: Request, fn: Callable[..., Any], *args: Any, deadline_s: float | None = None
) -> Any:
    """Run ``fn(*args)`` on the plan pool (off the event loop); 504 problem past the deadline."""
    svc = service(request)
    deadline = svc.settings.plan_deadline_s if deadline_s is None else deadline_s
    future = svc.plan_executor.submit(fn, *args)
    try:
        return await asyncio.wait_for(asyncio.wrap_future(future), timeout=deadline)
    except TimeoutError:
        future.cancel()
        raise ProblemError(
            504,
            f"The computation did not finish within the deadline of {deadline:g} s "
            "(OMNIPLAN_PLAN_DEADLINE_S); try a smaller map or fewer candidates.",
            kind="deadline-exceeded",
        ) from None


def map_problem(detail: str) -> ProblemError:
    return ProblemError(422, detail, kind="invalid-map")


async def ensure_prepared(request: Request, row: MapRow) -> tuple[str, bytes, dict, dict]:
    """(key, payload, territory GeoJSON, graph GeoJSON) of a map, computing it once if needed."""
    from api import worker

    st = store(request)
    key = worker.prepared_key(row.content_hash)
    prep = st.get_prepared(key)
    if prep is not None:
        return key, prep.payload, prep.territory_geojson, prep.graph_geojson
    out = await run_with_deadline(request, worker.prepare_task, key, row.map_json)
    if "error" in out:
        raise map_problem(out["error"]["detail"])
    rec = out["prepared"]
    st.put_prepared(key, row.id, rec["payload"], rec["territory_geojson"], rec["graph_geojson"])
    return key, rec["payload"], rec["territory_geojson"], rec["graph_geojson"]
