"""``GET /``: the viewer page (plain HTML + SVG + vanilla JS, served by the app, no CDN).

The assets live in ``api/viewer/``; only the files listed in ``_ASSETS`` are served, so a request
can never name another file on disk.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from fastapi import APIRouter, Response

from api.problems import ProblemError, problem_responses

router = APIRouter(tags=["viewer"])

_VIEWER_DIR = Path(__file__).resolve().parents[1] / "viewer"
_ASSETS = {
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}
# The page talks only to its own origin; no inline scripts, no third-party hosts.
_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)


@cache
def _read(name: str) -> bytes:
    return (_VIEWER_DIR / name).read_bytes()


@router.get(
    "/",
    summary="The viewer: pick or upload a map, click start and goal, see the plan",
    response_class=Response,
    responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}}},
)
def viewer_page() -> Response:
    return Response(
        _read("index.html"),
        media_type="text/html; charset=utf-8",
        headers={"Content-Security-Policy": _CSP, "Cache-Control": "no-cache"},
    )


@router.get(
    "/viewer/{name}",
    summary="A static asset of the viewer page",
    response_class=Response,
    responses={
        200: {"content": {"text/javascript": {}, "text/css": {}}},
        **problem_responses(404),
    },
)
def viewer_asset(name: str) -> Response:
    media_type = _ASSETS.get(name)
    if media_type is None:
        raise ProblemError(404, f"The viewer has no asset {name!r}.", kind="asset-not-found")
    return Response(_read(name), media_type=media_type, headers={"Cache-Control": "no-cache"})
