"""RFC 9457 problem details (``application/problem+json``) for every error the service returns.

Also the framework's own errors (unknown route 404, wrong method 405, validation 422) and anything
unexpected (500) become problem documents. Bodies never carry stack traces or file paths: an
unexpected exception is logged server-side and answered with a generic detail.
"""

from __future__ import annotations

import logging
import re
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict
from starlette.exceptions import HTTPException as StarletteHTTPException

from api.store import MapGoneError

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_TYPE_BASE = "https://omniplan.dev/problems/"

log = logging.getLogger("omniplan.api")

# Absolute paths in messages of domain errors (e.g. a loader naming a temp file) must not leak.
_PATH_RE = re.compile(
    r"(?<![\w/])/(?:home|tmp|root|usr|var|work|etc|opt|srv|mnt|proc|private|Users|app)"
    r"(?:/[^\s'\"]*)?"
)


class Problem(BaseModel):
    """An RFC 9457 problem document (extension members allowed)."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None


class ProblemError(Exception):
    """Raise from a route to answer with a problem document.

    Args:
        status: HTTP status code.
        detail: what went wrong and what to do about it, for the user.
        kind: short slug appended to the problem type URI (e.g. ``"map-not-found"``).
        headers: extra response headers (e.g. ``WWW-Authenticate``).
        extensions: extra members of the problem document.
    """

    def __init__(
        self,
        status: int,
        detail: str,
        kind: str | None = None,
        headers: dict[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.kind = kind
        self.headers = headers or {}
        self.extensions = extensions


def map_not_found(map_id: str) -> ProblemError:
    """The 404 for a map that does not exist (or no longer)."""
    return ProblemError(
        404,
        f"There is no map with id {map_id!r}; create one with POST /v1/maps.",
        kind="map-not-found",
    )


def scrub(text: str) -> str:
    """Remove absolute file paths from a message meant for a client."""
    return _PATH_RE.sub("<file>", text)


def problem_response(
    status: int,
    detail: str | None = None,
    *,
    kind: str | None = None,
    instance: str | None = None,
    headers: dict[str, str] | None = None,
    **extensions: Any,
) -> JSONResponse:
    """A ``JSONResponse`` holding a problem document with the given status."""
    try:
        title = HTTPStatus(status).phrase
    except ValueError:
        title = "Error"
    body: dict[str, Any] = {
        "type": PROBLEM_TYPE_BASE + kind if kind else "about:blank",
        "title": title,
        "status": status,
    }
    if detail is not None:
        body["detail"] = scrub(detail)
    if instance is not None:
        body["instance"] = instance
    body.update(extensions)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def _jsonable_errors(errors: Any) -> list[dict[str, Any]]:
    """Validation errors without the echoed input or exception objects (they may be huge or odd)."""
    clean = []
    for err in errors:
        clean.append(
            {
                "loc": [str(part) for part in err.get("loc", ())],
                "msg": str(err.get("msg", "")),
                "type": str(err.get("type", "")),
            }
        )
    return clean


def _option_message(error: dict[str, Any]) -> str:
    """``<option>: <what is wrong>`` for an error inside a request's ``options`` (the option's
    own message alone when it is about the whole mapping, e.g. an unknown name)."""
    msg = error["msg"].removeprefix("Value error, ")
    # union members' labels in the location ("literal[...]", "tuple[Scenario, ...]") are
    # pydantic's, not the request's: the path keeps only field names and item indices
    where = ".".join(str(p) for p in error["loc"][2:] if str(p).isdigit() or str(p).isidentifier())
    return f"{where}: {msg}" if where else msg


def _allowed_methods(request: Request) -> list[str]:
    """Every method the OpenAPI document lists for this path (Starlette names only one route's)."""
    path = request.url.path
    methods: set[str] = set()
    for template, ops in request.app.openapi().get("paths", {}).items():
        pattern = "^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, path):
            methods |= {m.upper() for m in ops if m.lower() in _HTTP_METHODS}
    return sorted(methods)


_HTTP_METHODS = frozenset({"get", "put", "post", "delete", "options", "head", "patch", "trace"})


def install_problem_handlers(app: FastAPI) -> None:
    """Route every error of ``app`` through problem documents."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(
            exc.status,
            exc.detail,
            kind=exc.kind,
            instance=request.url.path,
            headers=exc.headers,
            **exc.extensions,
        )

    @app.exception_handler(MapGoneError)
    async def _map_gone(request: Request, exc: MapGoneError) -> JSONResponse:
        # a map deleted between a request's read and its write: as if it had gone before
        return await _problem(request, map_not_found(exc.map_id))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else None
        if exc.status_code == 404 and detail in (None, "Not Found"):
            detail = f"No resource at {request.url.path}."
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            allowed = _allowed_methods(request)
            if allowed:
                headers["Allow"] = ", ".join(allowed)
            if detail in (None, "Method Not Allowed"):
                detail = f"Method {request.method} is not allowed on {request.url.path}."
        return problem_response(
            exc.status_code, detail, instance=request.url.path, headers=headers or None
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _jsonable_errors(exc.errors())
        if errors and all(e["loc"][:2] == ["body", "options"] for e in errors):
            # Plan options keep their own problem type, and the detail starts with the option.
            detail = "; ".join(_option_message(e) for e in errors[:5])
            kind = "invalid-options"
        else:
            summary = "; ".join(
                f"{'.'.join(e['loc'][1:] or e['loc'])}: {e['msg']}" for e in errors[:5]
            )
            detail = "The request is not valid" + (f": {summary}" if summary else ".")
            kind = "validation"
        return problem_response(
            422, detail, kind=kind, instance=request.url.path, errors=errors[:50]
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        # The failure may have left the request half-read: the client must not reuse this
        # connection for its next request (its keep-alive pool would send into a dead socket).
        return problem_response(
            500,
            "The server failed to answer this request; the error has been logged.",
            instance=request.url.path,
            headers={"Connection": "close"},
        )


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries declaring problem documents for the given statuses."""
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        try:
            phrase = HTTPStatus(status).phrase
        except ValueError:
            phrase = "Error"
        # The app's OpenAPI hook rewrites the content to application/problem+json.
        out[status] = {"description": phrase, "model": Problem}
    return out
