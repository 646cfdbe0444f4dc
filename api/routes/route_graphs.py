"""``GET /v1/maps/{id}/lif`` and ``/nav2-route``: the skeleton graph as a fleet's layout.

The work (unpickling the prepared map, fitting each edge's NURBS) runs in the plan pool; the
documents come from :mod:`api.exports.route_graph`.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

from api import worker
from api.deps import (
    ensure_prepared,
    map_problem,
    off_loop,
    require_map,
    resolve_vehicle,
    run_with_deadline,
)
from api.problems import ProblemError, problem_responses
from api.routes.maps import VehicleQuery
from api.store import MapRow

router = APIRouter(prefix="/v1/maps", tags=["maps"])


async def _route_graph(
    request: Request, row: MapRow, fmt: str, vehicle_id: str | None
) -> dict[str, Any]:
    """The route graph of the vehicle's footprint, capped by its top speed (404 unknown id)."""
    vehicle = await off_loop(resolve_vehicle, request, vehicle_id)
    prep = await ensure_prepared(request, row, vehicle, geojson=False)
    out = await run_with_deadline(
        request, worker.route_graph_task, prep.token, row.map_json, prep.payload, fmt, vehicle
    )
    if "error" in out:
        if out["error"]["kind"] == "export":
            raise ProblemError(422, out["error"]["detail"], kind="export-failed")
        raise map_problem(out["error"]["detail"])
    return out["graph"]


@router.get(
    "/{map_id}/lif",
    summary="The skeleton graph as a VDA 5050 LIF 1.0.0 layout",
    description=(
        "Nodes, directed edges (two per aisle) with the vehicle type's `maxSpeed` (m/s: the "
        "verified safe speed once the graph is qualified, else the curvature-limited maximum) "
        "and a NURBS `trajectory` (weights 1.0, clamped knots), and stations at the map's named "
        "poses (`metadata.stations`, the example query's start and goal). `?vehicle=<id>`: "
        "the skeleton of that vehicle's footprint, every `maxSpeed` capped by its top speed "
        "and its name as the `vehicleTypeId`."
    ),
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 422, 429, 503, 504),
    },
)
async def get_lif(
    request: Request,
    row: Annotated[MapRow, Depends(require_map)],
    vehicle: VehicleQuery = None,
) -> JSONResponse:
    return JSONResponse(await _route_graph(request, row, "lif", vehicle))


@router.get(
    "/{map_id}/nav2-route",
    summary="The skeleton graph as a Nav2 Route Server GeoJSON graph",
    description=(
        "Point features are nodes, LineString features directed edges (`startid` → `endid`, "
        "two per aisle); ids are unique unsigned integers across both; `cost` is the driving "
        "time (s); `metadata.speed_limit` is percent of the vehicle's top speed and "
        "`metadata.abs_speed_limit_mps` the limit itself. Coordinates: metres, frame `map`. "
        "`?vehicle=<id>`: that vehicle's footprint and top speed."
    ),
    responses={
        200: {"content": {"application/geo+json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 422, 429, 503, 504),
    },
)
async def get_nav2_route(
    request: Request,
    row: Annotated[MapRow, Depends(require_map)],
    vehicle: VehicleQuery = None,
) -> JSONResponse:
    doc = await _route_graph(request, row, "nav2-route", vehicle)
    return JSONResponse(doc, media_type="application/geo+json")
