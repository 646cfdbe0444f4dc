"""``/v1/maps``: upload (JSON, GeoJSON, multipart ROS or Moving AI), read, territory, graph."""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import JSONResponse
from starlette.datastructures import UploadFile

from api import worker
from api.deps import (
    Prepared,
    ensure_prepared,
    etag_matches,
    map_problem,
    off_loop,
    require_map,
    resolve_vehicle,
    run_with_deadline,
    service,
    store,
)
from api.mask_upload import MASK_PARTS, MaskUpload
from api.preparation import stored_key
from api.problems import ProblemError, map_not_found, problem_responses
from api.schemas import FeatureCollection, MapCreated, MapInfo, MapList, MapSummary
from api.store import MapRow, cache_token

router = APIRouter(prefix="/v1/maps", tags=["maps"])

#: A prepared record's GeoJSON columns that have a read of their own.
GeoJSONColumn = Literal["territory", "graph"]

_JSON_TYPES = ("application/json", "application/geo+json")
_MAX_UPLOAD_FILES = 3 + len(MASK_PARTS)
_MAX_UPLOAD_FIELDS = 10

_MAP_BODY_DOC: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": (
            "A GeoJSON FeatureCollection (each feature's properties.role is boundary, obstacle "
            "or marker; coordinates in metres in the map frame) or the own JSON format; or a "
            "multipart upload: `file` (.json/.geojson, or a Moving AI .map with `cell_size_m`), "
            "or `yaml` + `image` (ROS map_server .yaml with its .pgm/.png), optionally with "
            "Nav2 costmap filter masks: `keepout_yaml` + `keepout_image`, `speed_yaml` + "
            "`speed_image`, `speed_filter` (the speed filter's params yaml; default type 1, "
            "base 100, multiplier -1) and `speed_max_mps` (the top speed a percent mask is "
            "read against; default the seed vehicle's)."
        ),
        "content": {
            "application/json": {"schema": {"type": "object"}},
            "application/geo+json": {"schema": {"type": "object"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        "file": {"type": "string", "format": "binary"},
                        "yaml": {"type": "string", "format": "binary"},
                        "image": {"type": "string", "format": "binary"},
                        "cell_size_m": {"type": "number", "exclusiveMinimum": 0},
                        "name": {"type": "string", "maxLength": 200},
                        "unknown_is_free": {"type": "boolean"},
                        **{p: {"type": "string", "format": "binary"} for p in MASK_PARTS},
                        "speed_max_mps": {"type": "number", "exclusiveMinimum": 0},
                    },
                }
            },
        },
    }
}


def _multipart_detail(exc: Exception) -> str:
    """What was wrong with a multipart body, naming the limit when one was exceeded."""
    text = str(getattr(exc, "detail", "") or exc)
    if "Too many files" in text:
        return (
            f"the multipart upload has too many files: at most {_MAX_UPLOAD_FILES} "
            "(file, or yaml + image, and the filter mask parts)"
        )
    if "Too many fields" in text:
        return f"the multipart upload has too many fields: at most {_MAX_UPLOAD_FIELDS}"
    if "exceeded maximum size" in text.lower() or "max part size" in text.lower():
        return f"a multipart field is too large: {text}"
    return (
        f"the multipart body could not be parsed: {text}"
        if text
        else ("the multipart body could not be parsed")
    )


def _suffix(upload: UploadFile, allowed: tuple[str, ...], field: str = "") -> str:
    # Only the suffix of a client's file name is used, and only from a fixed list.
    name = (upload.filename or "").lower()
    for suffix in allowed:
        if name.endswith(suffix):
            return suffix
    raise map_problem(
        f"{field + ': ' if field else ''}uploaded file {upload.filename!r} has an unsupported "
        "type; expected one of " + ", ".join(allowed)
    )


def _positive_number(form: Any, field: str, upper: float, unit: str) -> float | None:
    raw = form.get(field)
    if raw is None:
        return None
    try:
        value = float(str(raw))
    except ValueError:
        raise map_problem(f"{field} must be a number of {unit}") from None
    if not (math.isfinite(value) and 0 < value <= upper):
        raise map_problem(f"{field} must be a positive number of {unit} ≤ {upper:g}")
    return value


async def _read_masks(form: Any) -> MaskUpload:
    """The Nav2 filter mask parts of a multipart upload (``api.mask_upload``)."""
    parts: dict[str, tuple[str, bytes]] = {}
    for field, allowed in MASK_PARTS.items():
        value = form.get(field)
        if value is None:
            continue
        if not isinstance(value, UploadFile):
            raise map_problem(f"multipart field {field!r} must be a file")
        parts[field] = (_suffix(value, allowed, field), await value.read())
    return MaskUpload(parts, _positive_number(form, "speed_max_mps", 100.0, "m/s"))


async def _read_upload(
    form: Any,
) -> tuple[dict[str, bytes], float | None, str | None, bool, dict[str, str]]:
    files: dict[str, bytes] = {}
    stems: dict[str, str] = {}
    for field, allowed in (
        ("file", (".json", ".geojson", ".map")),
        ("yaml", (".yaml", ".yml")),
        ("image", (".pgm", ".png")),
    ):
        value = form.get(field)
        if value is None:
            continue
        if not isinstance(value, UploadFile):
            raise map_problem(f"multipart field {field!r} must be a file")
        suffix = _suffix(value, allowed)
        files[suffix] = await value.read()
        stems[".yaml" if suffix == ".yml" else suffix] = worker.safe_stem(value.filename)
    if not files:
        raise map_problem("the multipart upload has no 'file' or 'yaml' + 'image' part")
    cell_size_m = _positive_number(form, "cell_size_m", 100.0, "metres")
    name = form.get("name")
    if name is not None:
        name = str(name)[:200]
    unknown = str(form.get("unknown_is_free", "false")).lower() in ("1", "true", "yes", "on")
    return files, cell_size_m, name, unknown, stems


def _summary(row: MapRow) -> MapSummary:
    summary = row.summary
    if summary is None:  # rows written before summaries were stored
        from planner.maps import map_from_dict

        summary = worker.map_summary(map_from_dict(row.map_json))
    return MapSummary(
        id=row.id,
        name=row.name,
        content_hash=row.content_hash,
        source_format=row.source_format,
        created_at=row.created_at,
        **summary,
    )


#: Decimal places of the map GeoJSON's coordinates in ``GET /v1/maps/{id}`` (m): 1 mm.
MAP_COORDINATE_DIGITS = 3


def _info(
    row: MapRow, qualification: dict[str, Any] | None = None, geometry: bool = True
) -> MapInfo:
    from api.exports.geojson import round_coordinates
    from planner.maps import map_from_dict, map_to_geojson

    geojson = None
    if geometry:
        geojson = round_coordinates(
            map_to_geojson(map_from_dict(row.map_json)), MAP_COORDINATE_DIGITS
        )
    return MapInfo(**_summary(row).model_dump(), map=geojson, qualification=qualification)


@router.post(
    "",
    status_code=201,
    response_model=MapCreated,
    summary="Store a map",
    openapi_extra=_MAP_BODY_DOC,
    description=(
        "201 with a new id; an upload whose content (map_content_hash) is already stored "
        "answers 200 with the existing map's id and Location instead of storing a copy."
    ),
    responses={
        200: {
            "description": "This content is already stored: the existing map",
            "headers": {"Location": {"schema": {"type": "string"}}},
            "model": MapCreated,
        },
        201: {"headers": {"Location": {"schema": {"type": "string"}}}},
        **problem_responses(400, 413, 415, 422, 429, 503, 504),
    },
)
async def create_map(request: Request, response: Response) -> MapCreated:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype in _JSON_TYPES or ctype.endswith("+json"):
        body = await request.body()
        if not body:
            raise map_problem("the request body is empty; send a GeoJSON FeatureCollection")
        out = await run_with_deadline(request, worker.ingest_json, body)
    elif ctype == "multipart/form-data":
        try:
            form = await request.form(max_files=_MAX_UPLOAD_FILES, max_fields=_MAX_UPLOAD_FIELDS)
        except ProblemError:
            raise
        except Exception as exc:
            if getattr(exc, "status_code", None) == 413:
                raise
            raise ProblemError(400, _multipart_detail(exc), kind="bad-multipart") from None
        try:
            files, cell_size_m, name, unknown, stems = await _read_upload(form)
            masks = await _read_masks(form)
        finally:
            await form.close()
        out = await run_with_deadline(
            request, worker.ingest_upload, files, cell_size_m, name, unknown, stems, masks
        )
    else:
        raise ProblemError(
            415,
            f"unsupported content type {ctype or '(none)'!r}; send application/json, "
            "application/geo+json or multipart/form-data",
            kind="unsupported-media-type",
        )
    if "error" in out:
        raise map_problem(out["error"]["detail"])
    rec = out["map"]
    existing = await off_loop(store(request).find_map, rec["content_hash"])
    if existing is not None:
        # The same content again: its stored id, not a second copy.
        response.status_code = 200
        response.headers["Location"] = f"/v1/maps/{existing.id}"
        return MapCreated(id=existing.id, name=existing.name, content_hash=existing.content_hash)
    row = await off_loop(
        store(request).add_map,
        rec["name"],
        rec["content_hash"],
        rec["source_format"],
        rec["map_json"],
        rec["summary"],
    )
    response.headers["Location"] = f"/v1/maps/{row.id}"
    return MapCreated(id=row.id, name=row.name, content_hash=row.content_hash)


#: ``?vehicle=<id>``: the territory, graph, qualification and route graphs for a stored
#: vehicle's footprint (and, for the route graphs, its top speed).
VehicleQuery = Annotated[
    str | None,
    Query(
        max_length=64,
        description="a stored vehicle's id: its footprint's territory (default the seed's)",
    ),
]


@router.get("", response_model=MapList, summary="List stored maps (without their geometry)")
def list_maps(
    request: Request,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> MapList:
    st = store(request)
    return MapList(
        items=[_summary(r) for r in st.list_maps(limit=limit, offset=offset)],
        total=st.count_maps(),
    )


@router.get(
    "/{map_id}",
    response_model=MapInfo,
    summary="A stored map, with its GeoJSON (coordinates in metres rounded to 1 mm)",
    responses=problem_responses(404),
)
def get_map(
    request: Request,
    row: Annotated[MapRow, Depends(require_map)],
    geometry: Annotated[
        bool, Query(description="include the map's GeoJSON (false: the summary alone)")
    ] = True,
    vehicle: VehicleQuery = None,
) -> MapInfo:
    # The qualification shown is that of the vehicle's footprint (default the seed's).
    resolved = resolve_vehicle(request, vehicle)
    prep = store(request).get_prepared(stored_key(row, resolved), geojson=False)
    return _info(row, prep.qualification if prep is not None else None, geometry)


@router.get(
    "/{map_id}/geojson",
    summary="The stored map as GeoJSON at full precision (re-uploads to the same content hash)",
    responses={
        200: {"content": {"application/geo+json": {"schema": {"type": "object"}}}},
        **problem_responses(404),
    },
)
def get_map_geojson(row: Annotated[MapRow, Depends(require_map)]) -> JSONResponse:
    from planner.maps import map_from_dict, map_to_geojson

    return JSONResponse(
        map_to_geojson(map_from_dict(row.map_json)), media_type="application/geo+json"
    )


#: The territory and graph reads' answers: the GeoJSON with its ETag, or 304.
_GEOJSON_DOC = (
    "The answer carries an ETag (it changes when the map's preparation does, e.g. when its "
    "graph is qualified); a request whose If-None-Match names it gets 304 without a body."
)
_GEOJSON_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"headers": {"ETag": {"schema": {"type": "string"}}}},
    304: {
        "description": "Not Modified: the If-None-Match names the current ETag",
        "headers": {"ETag": {"schema": {"type": "string"}}},
    },
    **problem_responses(401, 404, 422, 429, 503),
}


async def _prepared_geojson(
    request: Request, row: MapRow, vehicle: str | None, column: GeoJSONColumn
) -> Response:
    """A prepared map's territory or graph GeoJSON for ``vehicle``'s footprint.

    Immutable for the preparation's cache token, so it is serialised once and kept as text
    (``Service.geojson``): a repeated read sends those bytes, where validating and serialising
    the document again (~7 ms of the service process's CPU for the example warehouse's 52 kB
    territory, more for a large hall's graph) took the event loop and the CPU from other
    clients' requests. Its ETag is the token and the column, so If-None-Match revalidates
    without a body (304)."""
    resolved = await off_loop(resolve_vehicle, request, vehicle)
    prep = await ensure_prepared(request, row, resolved, geojson=False)
    etag = f'"{prep.token}.{column}"'
    headers = {"ETag": etag, "Cache-Control": "no-cache"}
    if etag_matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)
    kept = service(request).geojson.get(etag)
    if kept is None:
        text = await off_loop(_geojson_text, request, row.id, prep, column, etag)
    else:
        text = kept.text
    return Response(text, media_type="application/json", headers=headers)


def _geojson_text(
    request: Request, map_id: str, prep: Prepared, column: GeoJSONColumn, etag: str
) -> str:
    """The JSON text of the prepared record's ``column``, kept under ``etag`` for the next read
    (blocking) if the record read is still the version ``prep`` names: a qualification
    committed in between would otherwise be kept under the older version's tag."""
    found = store(request).get_prepared(prep.key, geojson=column)
    if found is None:  # its map was deleted meanwhile
        raise map_not_found(map_id)
    doc = found.territory_geojson if column == "territory" else found.graph_geojson
    text = json.dumps(doc, separators=(",", ":"))
    if cache_token(found) == prep.token:
        service(request).geojson.put_text(etag, text)  # the text alone: the document is not kept
    return text


@router.get(
    "/{map_id}/territory",
    response_model=FeatureCollection,
    summary="Useful territory and E-zone as GeoJSON (metres, map frame)",
    description=_GEOJSON_DOC,
    responses=_GEOJSON_RESPONSES,
)
async def get_territory(
    request: Request,
    row: Annotated[MapRow, Depends(require_map)],
    vehicle: VehicleQuery = None,
) -> Response:
    return await _prepared_geojson(request, row, vehicle, "territory")


@router.get(
    "/{map_id}/graph",
    response_model=FeatureCollection,
    summary="Weighted skeleton graph as GeoJSON (metres, map frame)",
    description=_GEOJSON_DOC,
    responses=_GEOJSON_RESPONSES,
)
async def get_graph(
    request: Request,
    row: Annotated[MapRow, Depends(require_map)],
    vehicle: VehicleQuery = None,
) -> Response:
    return await _prepared_geojson(request, row, vehicle, "graph")


@router.delete(
    "/{map_id}",
    status_code=204,
    summary="Delete a map with its cached territory, graph and plans",
    responses=problem_responses(404),
)
def delete_map(request: Request, map_id: str) -> Response:
    if not store(request).delete_map(map_id):
        raise ProblemError(404, f"There is no map with id {map_id!r}.", kind="map-not-found")
    return Response(status_code=204)
