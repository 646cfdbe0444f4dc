"""``POST /v1/maps/{id}/plans`` (plan a query on a stored map) and ``GET /v1/plans/{id}``."""

from __future__ import annotations

import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response

from api import outcomes, worker
from api.answers import StoredAnswer, answer_key
from api.deps import (
    Prepared,
    busy_problem,
    client_id,
    deadline_at,
    ensure_prepared,
    off_loop,
    require_map,
    resolve_vehicle,
    run_with_deadline,
    service,
    store,
)
from api.pool import BusyError
from api.problems import ProblemError, problem_responses
from api.schemas import PlanList, PlanOut, PlanRequest, PlanSummary, set_options
from api.store import MapRow, PlanRow

router = APIRouter(tags=["plans"])


def _timeout_detail(options: dict[str, Any], deadline_s: float, why: str) -> str:
    """The budget the plan actually had: the client's ``time_budget_s`` when it is the smaller."""
    own = options.get("time_budget_s")
    if isinstance(own, int | float) and not isinstance(own, bool) and own < deadline_s:
        return (
            f"The plan did not finish within its time budget of {own:g} s (options."
            f"time_budget_s; the service allows up to {deadline_s:g} s): {why}"
        )
    return (
        f"The plan did not finish within the deadline of {deadline_s:g} s "
        f"(OMNIPLAN_PLAN_DEADLINE_S): {why}"
    )


async def _plan(
    request: Request,
    row: MapRow,
    prep: Prepared,
    start: dict[str, Any],
    goal: dict[str, Any],
    options: dict[str, Any],
    vehicle: dict[str, Any] | None,
) -> worker.PlanReply:
    """The plan pool's reply for a query with a result; the problem for one without."""
    deadline = service(request).settings.plan_deadline_s
    # One absolute instant for the 504 and the worker, so a plan that waited in the queue
    # stops with its request instead of running a full deadline after it.
    ends_at = deadline_at(request, deadline)
    out = await run_with_deadline(
        request,
        worker.plan_task,
        prep.token,
        row.map_json,
        prep.payload,
        start,
        goal,
        options,
        deadline,
        ends_at,
        vehicle,
        deadline_s=deadline,
        deadline_at_s=ends_at,
    )
    if not out.outcome.planned:
        if out.outcome.kind == "timeout":  # say which budget it had: the client's or ours
            raise ProblemError(
                504,
                _timeout_detail(options, deadline, out.outcome.detail),
                kind="deadline-exceeded",
            )
        raise outcomes.problem(out.outcome, deadline)
    return out


def _out(row: PlanRow) -> dict[str, Any]:
    return {**row.result_json, "id": row.id, "map_id": row.map_id}


@router.post(
    "/v1/maps/{map_id}/plans",
    response_model=PlanOut,
    summary="Plan the fastest safe path between two poses",
    description=(
        "Answers 200 with the PlanResult also when no path exists (`no_path`) or no speed is "
        "safe (`no_safe_speed`); a start or goal outside the useful territory is a 422 problem "
        "naming the reason and the nearest valid point."
    ),
    responses={
        200: {"headers": {"Location": {"schema": {"type": "string"}}}},
        **problem_responses(404, 413, 422, 429, 503, 504),
    },
)
async def create_plan(
    request: Request,
    response: Response,
    body: PlanRequest,
    row: Annotated[MapRow, Depends(require_map)],
) -> dict[str, Any]:
    options = set_options(body.options)
    try:
        worker.plan_options(options)  # the core's own checks, before queueing
    except ValueError as exc:
        raise ProblemError(422, str(exc), kind="invalid-options") from None
    vehicle = await off_loop(resolve_vehicle, request, body.vehicle)
    prep = await ensure_prepared(request, row, vehicle, geojson=False)
    start, goal = body.start.model_dump(), body.goal.model_dump()
    t0 = time.perf_counter()
    svc = service(request)
    key = answer_key(prep.token, start, goal, options, vehicle)
    stored = {**body.model_dump(), "options": options}
    found = svc.answers.get(key)
    if found is not None:  # a repeated query: no worker, no queue behind fresh plans
        return await _answer(request, row, found, stored, t0)
    reply = await _plan(request, row, prep, start, goal, options, vehicle)
    if reply.stored:
        await off_loop(svc.answers.put, key, reply.outcome.result)
    plan = await off_loop(store(request).add_plan, row.id, stored, dict(reply.outcome.result))
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return _out(plan)


async def _answer(
    request: Request, row: MapRow, found: StoredAnswer, stored: dict[str, Any], t0: float
) -> Response:
    """A stored answer as a new plan: within the client's share of the service process
    (``api.answers.FairGate``; 429 ``client-busy`` past it), its JSON text written and sent as
    kept, not serialised again."""
    try:
        async with service(request).answering.place(client_id(request)):
            result = found.answered_in(time.perf_counter() - t0)
            plan = await off_loop(store(request).add_plan, row.id, stored, result)
    except BusyError as exc:
        raise busy_problem(exc) from None
    ids = f'{{"id":{json.dumps(plan.id)},"map_id":{json.dumps(row.id)},'
    return Response(
        (ids + result.text[1:]).encode(),
        media_type="application/json",
        headers={"Location": f"/v1/plans/{plan.id}"},
    )


@router.get(
    "/v1/plans",
    response_model=PlanList,
    summary="List stored plans (oldest first), optionally of one map and/or one status",
)
def list_plans(
    request: Request,
    map_id: Annotated[
        str | None, Query(alias="map", pattern=r"^[A-Za-z0-9_\-]{1,64}$", description="map id")
    ] = None,
    status: Annotated[
        str | None, Query(pattern=r"^[a-z_]{1,32}$", description="e.g. ok, no_path")
    ] = None,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> PlanList:
    st = store(request)
    limit = min(limit, service(request).settings.max_page_size)
    rows = st.list_plans(limit=limit, offset=offset, map_id=map_id, status=status)
    total = st.count_plans(map_id=map_id, status=status)
    nxt = offset + len(rows)
    return PlanList(
        items=[
            PlanSummary(
                id=r.id,
                map_id=r.map_id,
                status=r.status,
                created_at=r.created_at,
                duration_s=r.result_json.get("duration_s"),
                length_m=r.result_json.get("length_m"),
            )
            for r in rows
        ],
        total=total,
        offset=offset,
        limit=limit,
        next_offset=nxt if nxt < total else None,
    )


@router.get(
    "/v1/plans/{plan_id}",
    response_model=PlanOut,
    summary="A stored plan result",
    responses=problem_responses(404),
)
def get_plan(request: Request, plan_id: str) -> dict[str, Any]:
    row = store(request).get_plan(plan_id)
    if row is None:
        raise ProblemError(404, f"There is no plan with id {plan_id!r}.", kind="plan-not-found")
    return _out(row)
