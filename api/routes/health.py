"""Probes and metrics: ``/livez`` (process up), ``/readyz`` (the database answers, its schema
is whole and every table reads), ``/metrics``."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from api.deps import service
from api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=Health, summary="Liveness: the process answers")
def livez() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Health,
    summary="Readiness: the database answers and every table of its schema reads",
    responses={503: {"model": Health, "description": "Not ready"}},
)
def readyz(request: Request) -> Response:
    checks: dict[str, str] = {}
    store = service(request).store
    try:
        checks["database"] = "ok" if store.ping() else "failed"
        # The schema is there and every table answers a read (a damaged page does not).
        checks["store"] = "ok" if not store.problems() else "failed"
    except Exception:
        checks["database"] = "failed"
        checks.setdefault("store", "failed")
    ok = all(v == "ok" for v in checks.values())
    body = Health(status="ok" if ok else "unavailable", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={
        200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}}}
    },
)
def metrics(request: Request) -> Response:
    return Response(
        generate_latest(service(request).metrics_registry), media_type=CONTENT_TYPE_LATEST
    )
