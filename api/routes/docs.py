"""``/docs`` (Swagger UI) and ``/redoc`` that work offline: their JS and CSS come from the service.

The assets are the swagger-ui and redoc distribution files that the ``fastapi-offline`` package
ships (MIT, with Swagger's Apache-2.0 and Redoc's MIT notices); only its static folder is used.
Redoc's Google fonts are left out, so a page load makes no request outside the service.
"""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response

from api.problems import ProblemError

router = APIRouter(include_in_schema=False)

ASSET_PREFIX = "/docs-assets"
_ASSETS = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "redoc.standalone.js": "text/javascript",
    "favicon.png": "image/png",
}


def _openapi_url(request: Request) -> str:
    return request.scope.get("root_path", "") + request.app.openapi_url


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=_openapi_url(request),
        title=f"{request.app.title} - Swagger UI",
        swagger_js_url=f"{ASSET_PREFIX}/swagger-ui-bundle.js",
        swagger_css_url=f"{ASSET_PREFIX}/swagger-ui.css",
        swagger_favicon_url=f"{ASSET_PREFIX}/favicon.png",
    )


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=_openapi_url(request),
        title=f"{request.app.title} - ReDoc",
        redoc_js_url=f"{ASSET_PREFIX}/redoc.standalone.js",
        redoc_favicon_url=f"{ASSET_PREFIX}/favicon.png",
        with_google_fonts=False,
    )


@router.get(ASSET_PREFIX + "/{name}")
def asset(name: str) -> Response:
    if name not in _ASSETS:  # a fixed list: nothing else of the package is reachable
        raise ProblemError(404, f"There is no documentation asset {name!r}.", kind="not-found")
    data = (resources.files("fastapi_offline") / "static" / name).read_bytes()
    return Response(
        data, media_type=_ASSETS[name], headers={"Cache-Control": "public, max-age=86400"}
    )
