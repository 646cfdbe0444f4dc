"""Plan exports over HTTP: VDA 5050 order, nav_msgs/Path JSON, GeoJSON and a PNG plot.

Each route reads the stored plan and hands it to a pure function of :mod:`api.exports`; a plan
without a path (``no_path``, ``no_safe_speed``) is a 409 problem, other export errors a 422.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse

from api.deps import ensure_prepared, off_loop, run_with_deadline, store
from api.exports import ExportError
from api.exports.forces import plan_vertical_forces
from api.exports.geojson import plan_to_geojson
from api.exports.nav_path import plan_to_nav_path
from api.exports.plot import layers_from_geojson, plan_to_png
from api.exports.samples import path_samples
from api.exports.vda5050 import Vda5050Options, plan_to_order
from api.problems import ProblemError, problem_responses
from api.store import PlanRow

router = APIRouter(prefix="/v1/plans", tags=["exports"])

_IDENT = r"^[A-Za-z0-9._\-]{1,64}$"


def _plan(request: Request, plan_id: str) -> tuple[PlanRow, dict[str, Any]]:
    row = store(request).get_plan(plan_id)
    if row is None:
        raise ProblemError(404, f"There is no plan with id {plan_id!r}.", kind="plan-not-found")
    return row, {**row.result_json, "id": row.id}


def _zone_limits(request: Request, row: PlanRow, plan: dict[str, Any]) -> Any:
    """The map's speed-zone limit at each path sample (footprint: the plan's vehicle's swept
    radius), or ``None`` for a map without zones."""
    from dynamics import Vehicle
    from planner.maps import map_from_dict
    from planner.speed.caps import SpeedZones

    map_row = store(request).get_map(row.map_id)
    if map_row is None or not map_row.map_json.get("zones"):
        return None
    zones = SpeedZones.of(map_from_dict(map_row.map_json).speed_zones)
    if zones is None:
        return None
    samples = path_samples(plan)
    radius = (plan.get("vehicle") or {}).get("swept_radius_m") or Vehicle().swept_radius_m
    return zones.limit_at(samples.xy_m, float(radius))


def _export_problem(plan: dict[str, Any], exc: ExportError) -> ProblemError:
    status = plan.get("status")
    if status != "ok":
        return ProblemError(
            409,
            f"Plan {plan.get('id')!r} has status {status!r} and so no path to export; "
            "plan again with other poses or options.",
            kind="plan-has-no-path",
        )
    return ProblemError(422, str(exc), kind="export-failed")


@router.get(
    "/{plan_id}/vda5050",
    summary="The plan as a VDA 5050 order (nodes, edges, NURBS trajectory per edge)",
    description=(
        "Edges are cut where the planned speed band changes; each carries its `maxSpeed` "
        "(`maximumSpeed` in 3.0) and a NURBS trajectory. Version 3.0 is offered only when the "
        "service runs with `OMNIPLAN_VDA5050_V3=true`."
    ),
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 409, 422),
    },
)
def get_vda5050(
    request: Request,
    plan_id: str,
    version: Annotated[Literal["2.0", "2.1", "3.0"], Query(description="protocol version")] = "2.1",
    manufacturer: Annotated[str, Query(pattern=_IDENT)] = "omniplan",
    serial_number: Annotated[str, Query(pattern=_IDENT)] = "omni-01",
    map_id: Annotated[str | None, Query(pattern=_IDENT, description="node mapId")] = None,
    header_id: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    order_update_id: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    base_nodes: Annotated[
        int | None, Query(ge=1, le=100_000, description="released nodes; the rest is horizon")
    ] = None,
    degree: Annotated[
        int | None,
        Query(
            ge=1,
            le=5,
            description="NURBS degree of the edges, e.g. 3 or 5 (default: the plan's own spline)",
        ),
    ] = None,
) -> JSONResponse:
    if version == "3.0" and not getattr(request.app.state.service.settings, "vda5050_v3", False):
        raise ProblemError(
            422,
            "VDA 5050 3.0 export is disabled on this service; ask for version 2.0 or 2.1, or "
            "start the service with OMNIPLAN_VDA5050_V3=true.",
            kind="vda5050-version-disabled",
        )
    row, plan = _plan(request, plan_id)
    options = Vda5050Options(
        version=version,
        manufacturer=manufacturer,
        serial_number=serial_number,
        map_id=map_id or row.map_id,
        header_id=header_id,
        order_update_id=order_update_id,
        base_nodes=base_nodes,
        degree=degree,
    )
    try:
        limits = _zone_limits(request, row, plan)
        order = plan_to_order(
            plan, timestamp=datetime.now(UTC), options=options, speed_limits_mps=limits
        )
    except ExportError as exc:
        raise _export_problem(plan, exc) from None
    return JSONResponse(order)


@router.get(
    "/{plan_id}/path",
    summary="The plan as nav_msgs/Path-shaped JSON, with the speed profile beside it",
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 409, 422),
    },
)
def get_nav_path(
    request: Request,
    plan_id: str,
    frame_id: Annotated[str, Query(pattern=r"^[A-Za-z0-9_/\-]{1,64}$")] = "map",
    stamp_s: Annotated[
        float, Query(ge=0, le=1e10, allow_inf_nan=False, description="start time (s)")
    ] = 0.0,
) -> JSONResponse:
    _, plan = _plan(request, plan_id)
    try:
        return JSONResponse(plan_to_nav_path(plan, frame_id=frame_id, stamp_s=stamp_s))
    except ExportError as exc:
        raise _export_problem(plan, exc) from None


@router.get(
    "/{plan_id}/geojson",
    summary="The plan's path, start, goal and candidates as GeoJSON (metres, map frame)",
    responses={
        200: {"content": {"application/geo+json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 422),
    },
)
def get_geojson(request: Request, plan_id: str) -> JSONResponse:
    _, plan = _plan(request, plan_id)
    try:
        return JSONResponse(plan_to_geojson(plan), media_type="application/geo+json")
    except ExportError as exc:
        raise ProblemError(422, str(exc), kind="export-failed") from None


@router.get(
    "/{plan_id}/forces",
    summary="Nominal vertical floor forces F_z(t) along the plan (eq. (1) of the planned motion)",
    description=(
        "Inverse dynamics of the planned motion for the nominal vehicle: per-wheel vertical "
        "forces and their minimum over time, with F_safe. The plan's own "
        "`min_vertical_force_n` comes from the closed-loop verification and is repeated here."
    ),
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **problem_responses(404, 409, 422),
    },
)
def get_forces(request: Request, plan_id: str) -> JSONResponse:
    _, plan = _plan(request, plan_id)
    try:
        return JSONResponse(plan_vertical_forces(plan))
    except ExportError as exc:
        raise _export_problem(plan, exc) from None


def _png_task(
    plan: dict[str, Any],
    territory: dict[str, Any] | None,
    map_json: dict[str, Any] | None,
    w: int,
    h: int,
) -> bytes:
    """Picklable entry point for the plan pool (matplotlib work stays off the event loop).

    The territory GeoJSON gives the territory and E-zone; the map's own GeoJSON its obstacles
    and boundary, drawn in their own tint."""
    from planner.maps import map_from_dict, map_to_geojson

    map_geojson = map_to_geojson(map_from_dict(map_json)) if map_json is not None else None
    layers = layers_from_geojson(territory, map_geojson)
    return plan_to_png(plan, layers=layers, width_px=w, height_px=h)


@router.get(
    "/{plan_id}/plot.png",
    summary="A PNG plot of the plan: territory, candidates, path coloured by speed, v(s)",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}},
        **problem_responses(404, 409, 422, 429, 503, 504),
    },
)
async def get_plot(
    request: Request,
    plan_id: str,
    width_px: Annotated[int, Query(ge=200, le=4000)] = 1200,
    height_px: Annotated[int, Query(ge=200, le=4000)] = 700,
) -> Response:
    row, plan = await off_loop(_plan, request, plan_id)
    if plan.get("status") != "ok":
        raise _export_problem(plan, ExportError("no path"))
    territory = map_json = None
    map_row = await off_loop(store(request).get_map, row.map_id)
    if map_row is not None:
        map_json = map_row.map_json
        try:
            prep = await ensure_prepared(request, map_row, geojson="territory")
            territory = prep.territory_geojson
        except ProblemError:
            territory = None  # the plot is still useful without the map beneath it
    try:
        png = await run_with_deadline(
            request, _png_task, plan, territory, map_json, width_px, height_px
        )
    except ExportError as exc:
        raise _export_problem(plan, exc) from None
    return Response(png, media_type="image/png")
