"""``POST /v1/maps/{id}/plans`` (plan a query on a stored map) and ``GET /v1/plans/{id}``."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Query, Request, Response

from api import outcomes, worker
from api.answers import answer_key
from api.deps import (
    Prepared,
    busy_problem,
    client_id,
    deadline_at,
    off_loop,
    prepared_now,
    require_map,
    require_map_head,
    resolve_vehicle,
    run_with_deadline,
    service,
    store,
    wait_prepared,
)
from api.pool import BusyError
from api.problems import ProblemError, problem_responses
from api.schemas import PlanList, PlanOut, PlanRequest, PlanSummary, set_options
from api.store import JSONWithText, MapRow, PlanRow

router = APIRouter(tags=["plans"])

R = TypeVar("R")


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
    ends_at: float,
) -> worker.PlanReply:
    """The plan pool's reply for a query with a result; the problem for one without.
    ``ends_at``: the request's deadline (``deadline_at`` at its arrival), one absolute instant
    for the 504 and the worker, so a plan that waited (for its map's preparation, in the queue)
    stops with its request instead of running a full deadline after it."""
    deadline = service(request).settings.plan_deadline_s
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


@dataclass(frozen=True)
class _Query:
    """A plan request as the service keeps it: ``stored`` is its request JSON (options with
    their defaults); ``t0``: ``time.perf_counter()`` when it arrived (an answer's
    ``compute_time_s`` counts from there)."""

    start: dict[str, Any]
    goal: dict[str, Any]
    options: dict[str, Any]
    stored: dict[str, Any]
    t0: float

    def key(self, token: str, vehicle: dict[str, Any] | None) -> str:
        """Its ``answer_key`` on the prepared map of cache token ``token``."""
        return answer_key(token, self.start, self.goal, self.options, vehicle)


@dataclass(frozen=True)
class _LookedUp:
    """What a plan request found in the store: its map, vehicle and prepared map (``None``: not
    prepared yet); for a query answered before only the new plan made from the stored answer
    (``answer``; then ``row`` is read without its map JSON and ``prep`` is ``None``)."""

    row: MapRow
    vehicle: dict[str, Any] | None
    prep: Prepared | None
    answer: tuple[PlanRow, JSONWithText] | None = None


def _from_answers(
    request: Request, map_id: str, key: str, query: _Query
) -> tuple[PlanRow, JSONWithText] | None:
    """The query's stored answer (``key``) written as a new plan, or ``None`` when the query
    was not answered before (blocking)."""
    found = service(request).answers.get(key)
    if found is None:
        return None
    result = found.answered_in(time.perf_counter() - query.t0)
    return store(request).add_plan(map_id, query.stored, result), result


def _look_up(
    request: Request, map_id: str, vehicle: str | dict[str, Any] | None, query: _Query
) -> _LookedUp:
    """A plan request's store reads, and its answer when the query was answered before: one
    blocking call (each hop between the event loop and a thread costs a busy process
    milliseconds)."""
    head = require_map_head(request, map_id)
    resolved = resolve_vehicle(request, vehicle)
    # A kept answer needs only the prepared map's cache token: neither the map's JSON nor the
    # payload is read for it (they were ~1.5 ms of a repeated plan's ~2.6 ms of CPU).
    token = service(request).preparations.known_token(head.content_hash, resolved)
    key = None if token is None else query.key(token, resolved)
    if key is not None and key in service(request).answers:
        answer = _from_answers(request, head.id, key, query)
        if answer is not None:  # None: dropped meanwhile, so it is looked up in full
            return _LookedUp(head, resolved, None, answer)
    row = require_map(request, map_id)
    prep = prepared_now(request, row, resolved, geojson=False)
    if prep is None:
        return _LookedUp(row, resolved, None)
    answer = _from_answers(request, row.id, query.key(prep.token, resolved), query)
    return _LookedUp(row, resolved, prep, answer)


def _keep(
    request: Request, key: str, map_id: str, reply: worker.PlanReply, query: _Query
) -> PlanRow:
    """A fresh plan's result written as a plan, and kept to answer the query again when its
    worker stored it (blocking). A kept result is written with the JSON text made to keep it,
    not serialised again."""
    result = reply.outcome.result
    kept = service(request).answers.put(key, result) if reply.stored else None
    if kept is None or "compute_time_s" not in result:
        return store(request).add_plan(map_id, query.stored, dict(result))
    return store(request).add_plan(map_id, query.stored, kept.answered_in(result["compute_time_s"]))


async def _in_share(request: Request, until: float, fn: Callable[..., R], *args: Any) -> R:
    """``fn(*args)`` off the event loop, within the client's share of the service process
    (``api.answers.FairGate``): 429 ``client-busy`` past the client's places, 503 ``busy`` when
    every place is taken or the wait reaches ``until`` (``time.time()`` epoch s)."""
    try:
        return await service(request).answering.run(client_id(request), fn, *args, until=until)
    except BusyError as exc:
        raise busy_problem(exc) from None


def _answered(answer: tuple[PlanRow, JSONWithText]) -> Response:
    """The reply of a plan made from a stored answer: its kept JSON text, not serialised
    again, with the new plan's ids."""
    plan, result = answer
    ids = f'{{"id":{json.dumps(plan.id)},"map_id":{json.dumps(plan.map_id)},'
    return Response(
        (ids + result.text[1:]).encode(),
        media_type="application/json",
        headers={"Location": f"/v1/plans/{plan.id}"},
    )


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
    request: Request, response: Response, body: PlanRequest, map_id: str
) -> dict[str, Any] | Response:
    """The service process's own work (store reads, an answer from stored plans and its write)
    runs within the client's share of it (``api.answers.FairGate``); what waits for others (the
    map's preparation, the plan pool) holds no place there, so a client flooding the service
    cannot take the places another client's requests need. A fresh plan's write takes no place:
    the client paid a worker for it, so it is never refused."""
    options = set_options(body.options)
    try:
        worker.plan_options(options)  # the core's own checks, before queueing
    except ValueError as exc:
        raise ProblemError(422, str(exc), kind="invalid-options") from None
    query = _Query(
        body.start.model_dump(),
        body.goal.model_dump(),
        options,
        {**body.model_dump(), "options": options},
        time.perf_counter(),
    )
    ends_at = deadline_at(request)  # one deadline for all the request's waits and its plan
    found = await _in_share(request, ends_at, _look_up, request, map_id, body.vehicle, query)
    if found.answer is not None:  # a repeated query: no worker, no queue behind fresh plans
        return _answered(found.answer)
    row, vehicle, prep = found.row, found.vehicle, found.prep
    if prep is None:
        prep = await wait_prepared(request, row, vehicle, geojson=False, until=ends_at)
        key = query.key(prep.token, vehicle)
        if key in service(request).answers:  # only an answer to write takes a place
            answer = await _in_share(request, ends_at, _from_answers, request, row.id, key, query)
            if answer is not None:  # None: dropped meanwhile, so it is planned
                return _answered(answer)
    reply = await _plan(request, row, prep, query.start, query.goal, options, vehicle, ends_at)
    # Outside the gate: a finished plan is never refused or cut short at its write (the plan
    # pool's share already bounds a client's fresh plans, one write each).
    plan = await off_loop(_keep, request, query.key(prep.token, vehicle), row.id, reply, query)
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return _out(plan)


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
