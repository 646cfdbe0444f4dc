"""``/v1/vehicles``: store, list and read vehicle profiles (``dynamics.profile``).

The body of ``POST /v1/vehicles`` is the profile object itself (the same keys as a profile file:
``name``, ``vehicle``, ``payload``, ``limits``); a profile that cannot be used is a 422 problem
naming the field. A plan or batch refers to a stored profile by its id (``"vehicle": "<id>"``).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Request, Response

from api.deps import off_loop, store
from api.problems import ProblemError, problem_responses
from api.schemas import VehicleList, VehicleOut
from api.store import VehicleRow

router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"])


def _out(row: VehicleRow) -> dict[str, Any]:
    from dynamics.profile import derived_figures, profile_from_mapping

    profile = profile_from_mapping(row.profile_json)
    return {
        "id": row.id,
        "name": row.name,
        "content_hash": row.content_hash,
        "created_at": row.created_at,
        "profile": row.profile_json,
        # inf (no traction limit) is not JSON: null says "unlimited".
        "figures": _finite(derived_figures(profile.vehicle)),
    }


def _finite(obj: Any) -> Any:
    import math

    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


@router.post(
    "",
    status_code=201,
    response_model=VehicleOut,
    summary="Store a vehicle profile",
    responses={
        201: {"headers": {"Location": {"schema": {"type": "string"}}}},
        **problem_responses(413, 422),
    },
)
async def create_vehicle(
    request: Request,
    response: Response,
    body: dict[str, Any] = Body(  # noqa: B008 - FastAPI's declaration idiom
        ...,
        description="A vehicle profile: {name, vehicle: {Vehicle fields}, payload: {mass_kg, "
        "offset_m, height_m}, limits: {max_speed_mps, max_accel_mps2, max_decel_mps2, "
        "max_yaw_rate_radps, traction_fraction, f_safe_n}}",
    ),
) -> dict[str, Any]:
    from dynamics.profile import ProfileError, profile_from_mapping

    try:
        profile = profile_from_mapping(body)
    except ProfileError as exc:
        raise ProblemError(422, str(exc), kind="invalid-vehicle", field=exc.field) from None
    row = await off_loop(
        store(request).add_vehicle, profile.name, profile.content_hash, profile.to_mapping()
    )
    response.headers["Location"] = f"/v1/vehicles/{row.id}"
    return _out(row)


@router.get("", response_model=VehicleList, summary="Stored vehicle profiles")
def list_vehicles(request: Request) -> dict[str, Any]:
    rows = store(request).list_vehicles()
    return {
        "items": [
            {"id": r.id, "name": r.name, "content_hash": r.content_hash, "created_at": r.created_at}
            for r in rows
        ]
    }


@router.get(
    "/{vehicle_id}",
    response_model=VehicleOut,
    summary="A stored vehicle profile with its derived figures",
    responses=problem_responses(404),
)
def get_vehicle(request: Request, vehicle_id: str) -> dict[str, Any]:
    row = store(request).get_vehicle(vehicle_id)
    if row is None:
        raise ProblemError(
            404, f"There is no vehicle with id {vehicle_id!r}.", kind="vehicle-not-found"
        )
    return _out(row)
