"""The FastAPI application: ``create_app(settings=None)``.

The lifespan opens the store, the local process pool that runs plans, and the batch runner
(which resumes batches a previous process left unfinished). Every router module found in
``api/routes/`` (each exposing ``router: fastapi.APIRouter``) is included, so route modules land
without editing this file. Errors of every kind are RFC 9457 problem documents (``api.problems``).
"""

from __future__ import annotations

import hmac
import importlib
import logging
import pkgutil
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from prometheus_client import CollectorRegistry
from prometheus_fastapi_instrumentator import Instrumentator
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api import routes
from api.answers import FairGate, KeptText, StoredAnswer, StoredAnswers
from api.jobs import BatchRunner, local_executor, make_executor
from api.pool import Scheduler
from api.preparation import Preparations
from api.problems import PROBLEM_MEDIA_TYPE, Problem, install_problem_handlers, problem_response
from api.settings import Settings
from api.store import Store, StoreUnusableError, open_store

log = logging.getLogger("omniplan.api")

#: Paths that stay open whatever the API key settings (probes and scraping).
OPEN_PATHS = frozenset({"/livez", "/readyz", "/metrics"})
MUTATING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: ``nice`` increment of the plan and batch workers over the service process: its requests
#: (stored answers, look-ups, store writes: milliseconds of CPU each) get a CPU before the
#: workers' seconds-long plans, instead of queueing behind them for the run queue's share.
PLAN_NICE = 5
#: ``nice`` increment of the preparation workers: plans win the CPU from a long preparation.
PREPARE_NICE = 10
#: Plan requests' own work (store reads, answers from stored plans, writes) the service process
#: does at once. It works on one interpreter (one GIL): more at once add no throughput, two let
#: two clients' requests interleave.
ANSWER_SLOTS = 2
#: JSON size of the territory and graph GeoJSON answers the service process keeps serialised
#: (bytes; their text is all it keeps of them): a 2 km hall's graph is ~2 MB.
GEOJSON_KEPT_BYTES = 16_000_000


class Service:
    """What the routes reach through ``request.app.state.service``.

    Attributes:
        plans: the plan pool's scheduler (plans, map parsing, plots: every request's compute).
        preparations: single-flight map preparation on its own pool.
        batches: the background batch runner (its own pool, or Dask).
        answers: the plans the workers answered from a map's stored plans, by query
            (``api.answers``).
        answering: the per-client fair share of the service process's own work for plan
            requests, answering them included (``api.answers.FairGate``).
        geojson: the territory and graph GeoJSON answers as JSON text, by ETag
            (``api.routes.maps``).
    """

    def __init__(
        self,
        settings: Settings,
        store: Store,
        plans: Scheduler,
        preparations: Preparations,
        batches: BatchRunner,
        metrics_registry: CollectorRegistry,
    ) -> None:
        self.settings = settings
        self.store = store
        self.plans = plans
        self.preparations = preparations
        self.batches = batches
        self.metrics_registry = metrics_registry
        self.answers = StoredAnswers[StoredAnswer](int(settings.stored_answers_mb * 1e6))
        self.geojson = StoredAnswers[KeptText](GEOJSON_KEPT_BYTES)
        # A client may hold as many requests in the gate as plans in the plan pool (its queue
        # share and as many waiting places), so a fleet behind one address is not refused
        # there what the plan pool would take.
        self.answering = FairGate(
            ANSWER_SLOTS,
            settings.client_max_share,
            client_places=2 * plans.client_pending_cap,
            max_waiting=2 * plans.max_pending,
        )

    @property
    def plan_executor(self) -> Any:
        """The pool the plan scheduler hands work to (replaced when a worker dies)."""
        return self.plans.executor

    @plan_executor.setter
    def plan_executor(self, executor: Any) -> None:
        self.plans.executor = executor

    def stop(self) -> None:
        """Stop every worker this service started (batches, plans, preparations)."""
        self.batches.stop()
        self.plans.stop()
        self.preparations.scheduler.stop()


class BodyLimitMiddleware:
    """413 for request bodies over ``max_bytes`` (declared by Content-Length or streamed)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")

        def too_big() -> Any:
            return problem_response(
                413, _BodyTooLarge(self.max_bytes).detail, kind="body-too-large"
            )

        if declared is not None:
            try:
                size = int(declared)
            except ValueError:
                size = -1
            if size < 0:
                await problem_response(400, "Invalid Content-Length header.")(scope, receive, send)
                return
            if size > self.max_bytes:
                await too_big()(scope, receive, send)
                return
        received = 0
        response_started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal response_started
            if message["type"] == "http.response.start":
                response_started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _BodyTooLarge:
            if not response_started:
                await too_big()(scope, receive, send)


class _BodyTooLarge(StarletteHTTPException):
    # An HTTPException, so that FastAPI's body parsing re-raises it rather than answering 400.
    def __init__(self, max_bytes: int) -> None:
        super().__init__(
            413,
            f"The request body exceeds the limit of {max_bytes} bytes "
            "(OMNIPLAN_MAX_BODY_BYTES); send a smaller map or split the batch.",
        )


def api_key_matches(headers: dict[bytes, bytes], key: bytes) -> bool:
    """Whether the request headers carry ``key`` (``Authorization: Bearer`` or ``X-API-Key``)."""
    given = headers.get(b"x-api-key")
    auth = headers.get(b"authorization", b"")
    if given is None and auth[:7].lower() == b"bearer ":
        given = auth[7:].strip()
    return given is not None and hmac.compare_digest(given, key)


class HeadMiddleware:
    """HEAD answers wherever GET does: the GET's status and headers, without the body.

    FastAPI routes declare GET only; RFC 9110 §9.3.2 asks a server to answer HEAD as GET.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if not message.get("more_body", False):
                    await send({"type": "http.response.body", "body": b""})
                return
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, headers_only)


class ApiKeyMiddleware:
    """With an API key configured, mutating requests (and reads unless open) must carry it.

    Accepted as ``Authorization: Bearer <key>`` or ``X-API-Key: <key>``; otherwise 401 with
    ``WWW-Authenticate: Bearer``.
    """

    def __init__(self, app: ASGIApp, api_key: str, read_open: bool) -> None:
        self.app = app
        self.key = api_key.encode()
        self.read_open = read_open

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] in OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        needs_key = scope["method"] in MUTATING_METHODS or not self.read_open
        if needs_key and not api_key_matches(dict(scope.get("headers") or []), self.key):
            await problem_response(
                401,
                "This request needs the service's API key: send 'Authorization: Bearer <key>' "
                "or 'X-API-Key: <key>'.",
                kind="unauthorised",
                headers={"WWW-Authenticate": 'Bearer realm="omniplan"'},
            )(scope, receive, send)
            return
        await self.app(scope, receive, send)


def _router_modules() -> list[Any]:
    mods = []
    for info in sorted(pkgutil.iter_modules(routes.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{routes.__name__}.{info.name}")
        if hasattr(mod, "router"):
            mods.append(mod)
    return mods


def _store_example_map(store: Store) -> None:
    """Put the bundled example warehouse in an empty database (first start of ``serve``)."""
    if store.count_maps() > 0:
        return
    from api.worker import map_summary
    from planner.maps import load_example, map_content_hash, map_to_json

    m = load_example()
    store.add_map(m.name, map_content_hash(m), "example", map_to_json(m), map_summary(m))


def _complete_openapi(app: FastAPI) -> dict[str, Any]:
    """OpenAPI with the problem responses every operation can give (400, 401, 413, 500). A
    busy service's 503 and a client's 429 are declared by the routes that reach a pool or the
    service process's share (``problem_responses``), not here: a probe or a delete never
    answers them."""
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(
        title=app.title,
        version=app.version,
        description=app.description,
        routes=app.routes,
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    components.setdefault("Problem", Problem.model_json_schema())
    ref = {"$ref": "#/components/schemas/Problem"}
    for path, ops in schema.get("paths", {}).items():
        for method, op in ops.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            extra = {500: "Internal Server Error"}
            if path not in OPEN_PATHS:
                extra[401] = "Unauthorized"
                if method.upper() in MUTATING_METHODS:
                    extra[400] = "Bad Request (the body could not be parsed)"
                    extra[413] = "Content Too Large"
            if op.get("parameters") or op.get("requestBody"):
                extra[422] = "Unprocessable Content"
            for status, text in extra.items():
                op["responses"].setdefault(str(status), {"description": text})
            # Every error is a problem document, whatever FastAPI's defaults declared.
            for status, resp in op["responses"].items():
                if str(status)[0] in "45":
                    resp["content"] = {PROBLEM_MEDIA_TYPE: {"schema": ref}}
    app.openapi_schema = schema
    return schema


def _start_service(settings: Settings, store: Store, registry: CollectorRegistry) -> Service:
    """The pools (plans; preparations, at a lower CPU priority) and the batch runner."""
    workers = settings.workers
    plans = Scheduler(
        "plan",
        lambda: local_executor(workers, nice=PLAN_NICE),
        capacity=workers if workers > 0 else 2,
        max_pending=settings.max_queued_plans,
        client_share=settings.client_max_share,
        limit_name="OMNIPLAN_MAX_QUEUED_PLANS",
    )
    prep_workers = settings.prepare_workers
    prep_pool = Scheduler(
        "preparation",
        lambda: local_executor(prep_workers if workers > 0 else 0, nice=PREPARE_NICE),
        capacity=prep_workers,
        max_pending=settings.max_queued_preparations,
        client_share=settings.client_max_share,
        limit_name="OMNIPLAN_MAX_QUEUED_PREPARATIONS",
    )
    preparations = Preparations(store, prep_pool, settings.prepare_budget_s)
    runner = BatchRunner(
        store,
        lambda: make_executor(settings.workers, settings.dask_address, nice=PLAN_NICE),
        window=max(2, 2 * settings.workers),
        deadline_s=settings.plan_deadline_s,
        preparations=preparations,
    )
    return Service(settings, store, plans, preparations, runner, registry)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service application (nothing starts until its lifespan runs)."""
    settings = settings or Settings()
    registry = CollectorRegistry()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        try:
            store = open_store(settings.resolved_database_url, new_store=settings.new_store)
        except StoreUnusableError as exc:
            log.critical("omniplan cannot start: %s", exc)
            raise
        if settings.load_example:
            _store_example_map(store)
        app.state.service = svc = _start_service(settings, store, registry)
        svc.batches.start()
        if settings.warm_up and settings.workers > 0:
            # Fire and forget: each worker loads the planner's kernels before real requests.
            from api import worker

            # One client name per worker, so the share cap lets them run at once and each
            # process of the pool is spawned and warmed (a pool spawns on demand).
            for i in range(settings.workers):
                svc.plans.submit(f"warm-up-{i}", worker.warm_up)
            for i in range(settings.prepare_workers):
                svc.preparations.scheduler.submit(f"warm-up-{i}", worker.warm_up)
        try:
            yield
        finally:
            svc.stop()
            store.close()

    app = FastAPI(
        title="omniplan",
        version="0.1.0",
        description=(
            "Fastest non-rollover paths for the triangular three-omni-wheel AGV, verified by "
            "closed-loop simulation. Coordinates are metres in the map frame; yaw in radians."
        ),
        lifespan=lifespan,
        # served by api.routes.docs from the service's own assets (no CDN)
        docs_url=None,
        redoc_url=None,
    )
    install_problem_handlers(app)
    for mod in _router_modules():
        app.include_router(mod.router)
    Instrumentator(registry=registry, excluded_handlers=["/metrics"]).instrument(app)
    if settings.api_key is not None:
        app.add_middleware(
            ApiKeyMiddleware,
            api_key=settings.api_key.get_secret_value(),
            read_open=settings.read_open,
        )
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(HeadMiddleware)
    app.openapi = lambda: _complete_openapi(app)  # type: ignore[method-assign]
    return app
