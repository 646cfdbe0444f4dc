"""``/v1/batches``: many maps × many queries, run in the background; status, results, cancel."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse

from api import worker
from api.deps import (
    ensure_prepared,
    off_loop,
    require_map,
    resolve_vehicle,
    run_with_deadline,
    service,
    store,
)
from api.problems import ProblemError, problem_responses
from api.schemas import (
    BatchCountsOut,
    BatchItemOut,
    BatchOut,
    BatchRequest,
    BatchResultsPage,
    set_options,
)
from api.store import BatchRow, dumps

router = APIRouter(prefix="/v1/batches", tags=["batches"])

NDJSON = "application/x-ndjson"


def _status(request: Request, row: BatchRow) -> BatchOut:
    counts = store(request).batch_counts(row.id)
    return BatchOut(
        id=row.id,
        kind=row.kind,
        status=row.status,  # type: ignore[arg-type]
        progress=counts.finished / counts.total if counts.total else 1.0,
        counts=BatchCountsOut(
            total=counts.total, pending=counts.pending, done=counts.done, failed=counts.failed
        ),
        created_at=row.created_at,
        updated_at=row.updated_at,
        aggregates=row.aggregates_json,
        error=row.error,
    )


def _require_batch(request: Request, batch_id: str) -> BatchRow:
    row = store(request).get_batch(batch_id)
    if row is None:
        raise ProblemError(404, f"There is no batch with id {batch_id!r}.", kind="batch-not-found")
    return row


def _territory_geometry(territory_geojson: dict[str, Any]) -> Any:
    import shapely.geometry

    for feat in territory_geojson.get("features", ()):
        if feat.get("properties", {}).get("role") == "territory":
            return shapely.geometry.shape(feat["geometry"])
    return None


async def _queries_for_map(
    request: Request, body: BatchRequest, map_id: str, vehicle: dict[str, Any] | None
) -> list[dict[str, Any]]:
    if body.queries is not None:
        return [
            {"start": q.start.model_dump(), "goal": q.goal.model_dump(), "label": f"query-{i}"}
            for i, q in enumerate(body.queries)
        ]
    if body.random is not None:
        from planner.batch import random_queries

        row = await off_loop(require_map, request, map_id)
        prep = await ensure_prepared(request, row, vehicle, geojson="territory")
        territory = prep.territory_geojson
        try:
            qs = random_queries(_territory_geometry(territory), body.random.n, body.random.seed)
        except ValueError as exc:
            raise ProblemError(422, f"map {map_id}: {exc}", kind="invalid-batch") from None
        return [q.to_dict() for q in qs]
    assert body.scenario is not None
    from planner.batch import scenario_queries

    try:
        rows = _parse_scenario(body.scenario.text, body.scenario.cell_size_m)
        qs = scenario_queries(rows, limit=body.scenario.limit)
    except ValueError as exc:
        raise ProblemError(
            422, f"the scenario is not usable: {exc}", kind="invalid-batch"
        ) from None
    return [q.to_dict() for q in qs]


async def _qualification_items(
    request: Request, map_id: str, vehicle: dict[str, Any] | None
) -> list[dict[str, Any]]:
    """The edges and turns of the map's skeleton for ``vehicle``'s footprint."""
    from api import worker

    row = await off_loop(require_map, request, map_id)
    prep = await ensure_prepared(request, row, vehicle, geojson=False)
    out = await run_with_deadline(
        request, worker.qualification_items_task, prep.token, row.map_json, prep.payload, vehicle
    )
    if "error" in out:
        raise ProblemError(422, out["error"]["detail"], kind="invalid-map")
    return out["items"]


def _parse_scenario(text: str, cell_size_m: float) -> list[Any]:
    """Moving AI scenario lines from uploaded text (the loader reads files: use a private one)."""
    import tempfile
    from pathlib import Path

    from planner.maps import load_scenarios

    with tempfile.TemporaryDirectory(prefix="omniplan-scen-") as tmp:
        path = Path(tmp) / "upload.scen"
        path.write_text(text)
        return load_scenarios(path, cell_size_m=cell_size_m)


@router.post(
    "",
    status_code=202,
    response_model=BatchOut,
    summary="Start a batch (plans over maps × queries, or graph qualification)",
    responses={
        202: {"headers": {"Location": {"schema": {"type": "string"}}}},
        **problem_responses(404, 413, 422, 429, 503, 504),
    },
)
async def create_batch(request: Request, response: Response, body: BatchRequest) -> BatchOut:
    settings = service(request).settings
    for map_id in body.maps:
        await off_loop(require_map, request, map_id)
    options = set_options(body.options)
    try:
        worker.plan_options(options)  # the core's own checks, before queueing
    except ValueError as exc:
        raise ProblemError(422, str(exc), kind="invalid-options") from None
    vehicle = await off_loop(resolve_vehicle, request, body.vehicle)
    items: list[tuple[str, dict[str, Any]]] = []
    sources = sum(x is not None for x in (body.queries, body.random, body.scenario))
    if body.kind == "qualify":
        if sources:
            raise ProblemError(
                422,
                "a qualification batch takes no queries; give only 'maps'",
                kind="invalid-batch",
            )
        for map_id in dict.fromkeys(body.maps):
            items.extend((map_id, q) for q in await _qualification_items(request, map_id, vehicle))
    elif sources != 1:
        raise ProblemError(
            422,
            "give exactly one query source: 'queries' (explicit), 'random' {n, seed} or "
            "'scenario' {text, cell_size_m}",
            kind="invalid-batch",
        )
    else:
        for map_id in dict.fromkeys(body.maps):
            items.extend(
                (map_id, q) for q in await _queries_for_map(request, body, map_id, vehicle)
            )
    if len(items) > settings.max_batch_queries:
        raise ProblemError(
            422,
            f"the batch expands to {len(items)} items, more than {settings.max_batch_queries} "
            "(OMNIPLAN_MAX_BATCH_QUERIES); split it",
            kind="batch-too-large",
        )
    spec = {**body.model_dump(mode="json"), "options": options}
    # The profile as resolved now: a batch resumed after a restart plans for the same vehicle.
    spec["vehicle_profile"] = vehicle
    if spec.get("scenario"):
        spec["scenario"]["text"] = f"<{len(body.scenario.text)} characters>"  # type: ignore[union-attr]
    row = await off_loop(store(request).add_batch, spec, items, kind=body.kind)
    service(request).batches.submit(row.id)
    response.headers["Location"] = f"/v1/batches/{row.id}"
    return await off_loop(_status, request, row)


@router.get(
    "/{batch_id}",
    response_model=BatchOut,
    summary="Batch status, progress and counts",
    responses=problem_responses(404),
)
def get_batch(request: Request, batch_id: str) -> BatchOut:
    return _status(request, _require_batch(request, batch_id))


def _item(row: Any) -> dict[str, Any]:
    return {
        "seq": row.seq,
        "map_id": row.map_id,
        "status": row.status,
        "query": row.query_json,
        "result": row.result_json,
    }


@router.get(
    "/{batch_id}/results",
    response_model=BatchResultsPage,
    summary="Finished batch items, in query order (paged, or NDJSON with Accept)",
    responses={
        200: {
            "content": {
                NDJSON: {"schema": {"type": "string", "description": "one BatchItemOut per line"}}
            }
        },
        **problem_responses(404),
    },
)
def get_results(
    request: Request,
    batch_id: str,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
    limit: Annotated[
        int | None,
        Query(ge=1, le=10_000, description="page size (100 by default); NDJSON: all by default"),
    ] = None,
    after: Annotated[
        int | None, Query(ge=-1, le=10_000_000, description="only items with seq > after")
    ] = None,
) -> Any:
    _require_batch(request, batch_id)
    st = store(request)
    if NDJSON in request.headers.get("accept", ""):

        def lines() -> Iterator[bytes]:
            for row in st.iter_batch_items(batch_id, offset=offset, limit=limit, after_seq=after):
                yield (dumps(_item(row)) + "\n").encode()

        return StreamingResponse(lines(), media_type=NDJSON)
    limit = min(limit or 100, service(request).settings.max_page_size)
    rows = st.batch_items(batch_id, offset=offset, limit=limit, after_seq=after)
    counts = st.batch_counts(batch_id)
    total = counts.finished
    nxt = offset + len(rows)
    more = len(rows) == limit or counts.pending > 0
    return BatchResultsPage(
        items=[BatchItemOut(**_item(r)) for r in rows],
        offset=offset,
        limit=limit,
        total=total,
        next_offset=nxt if after is None and nxt < total else None,
        next_after=rows[-1].seq if rows and more else None,
    )


@router.delete(
    "/{batch_id}",
    response_model=BatchOut,
    summary="Cancel a batch (finished items are kept)",
    responses=problem_responses(404),
)
def cancel_batch(request: Request, batch_id: str) -> BatchOut:
    _require_batch(request, batch_id)
    service(request).batches.cancel(batch_id)
    return _status(request, _require_batch(request, batch_id))
