"""omniplan's own JSON map format and GeoJSON FeatureCollections (both: metres in the map frame).

Own format (schema: ``planner/schemas/map.schema.json``, documented in ``docs/maps.md``)::

    {"format": "omniplan-map", "version": 1, "name": "...",
     "boundary": [[[x, y], ...], [hole...]],          # rings, GeoJSON Polygon order
     "obstacles": [[[[x, y], ...]], ...],             # one ring list per obstacle
     "markers": [{"id": "M1", "x_m": 1.0, "y_m": 2.0}],
     "sensor": {...}, "localisation": {...}, "metadata": {...}}

GeoJSON: a FeatureCollection whose features carry ``properties.role`` = ``boundary`` (one Polygon),
``obstacle`` (Polygon or MultiPolygon) or ``marker`` (Point); coordinates are metres in the map
frame, NOT longitude/latitude. Sensor, localisation and metadata travel in the collection's
top-level ``properties`` member.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, fields
from typing import Any

import shapely

from planner.maps.errors import MapError, MapFormatError, MapGeometryError, MapSizeError
from planner.maps.model import (
    LocalisationSettings,
    Map,
    MapLimits,
    Marker,
    SensorModel,
    SpeedZone,
)
from planner.maps.zones import ZONE_ROLES, parse_zone, parse_zones, zone_features

FORMAT_NAME = "omniplan-map"
FORMAT_VERSION = 1


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MapFormatError(f"{what} must be a number, got {value!r:.60}")
    try:
        value = float(value)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise MapGeometryError(f"{what} is NaN or infinite; give finite metres")
    return value


def _ring(obj: Any, what: str) -> list[tuple[float, float]]:
    if not isinstance(obj, list) or len(obj) < 3:
        raise MapFormatError(f"{what} must be a list of at least 3 [x, y] points")
    ring = []
    for i, point in enumerate(obj):
        if not isinstance(point, list | tuple) or len(point) not in (2, 3):
            raise MapFormatError(f"{what}[{i}] must be [x, y] in metres")
        ring.append((_number(point[0], f"{what}[{i}].x"), _number(point[1], f"{what}[{i}].y")))
    return ring


def polygon_from_rings(obj: Any, what: str) -> shapely.Polygon:
    """A polygon from GeoJSON-ordered rings ``[shell, hole, ...]`` of [x, y] metres."""
    if not isinstance(obj, list) or not obj:
        raise MapFormatError(f"{what} must be a non-empty list of rings [[x, y], ...]")
    rings = [_ring(r, f"{what} ring {i}") for i, r in enumerate(obj)]
    try:
        return shapely.Polygon(rings[0], rings[1:])
    except (shapely.errors.GEOSException, ValueError) as exc:
        raise MapGeometryError(f"{what} cannot form a polygon: {exc}") from None


def polygon_to_rings(poly: shapely.Polygon) -> list[list[list[float]]]:
    """GeoJSON-ordered rings of a polygon (shell counter-clockwise, holes clockwise)."""
    poly = shapely.orient_polygons(poly)
    rings = [poly.exterior, *poly.interiors]
    return [[[float(x), float(y)] for x, y in ring.coords] for ring in rings]


def _dataclass_from(cls: type, obj: Any, what: str) -> Any:
    if obj is None:
        return None
    if not isinstance(obj, Mapping):
        raise MapFormatError(f"{what} must be an object")
    names = {f.name for f in fields(cls)}
    unknown = set(obj) - names
    if unknown:
        raise MapFormatError(f"{what} has unknown keys {sorted(unknown)}; allowed: {sorted(names)}")
    kwargs = {}
    for key, value in obj.items():
        if key == "min_markers" or key == "clearance_levels":
            if isinstance(value, bool) or not isinstance(value, int):
                raise MapFormatError(f"{what}.{key} must be an integer")
            kwargs[key] = value
        elif value is None:
            kwargs[key] = None
        else:
            kwargs[key] = _number(value, f"{what}.{key}")
    try:
        return cls(**kwargs)
    except MapError:
        raise
    except (TypeError, ValueError) as exc:
        raise MapFormatError(f"{what}: {exc}") from None


def _marker(obj: Any, i: int) -> Marker:
    if not isinstance(obj, Mapping):
        raise MapFormatError(f"markers[{i}] must be an object with x_m, y_m")
    unknown = set(obj) - {"id", "x_m", "y_m", "range_sigma_m", "bearing_sigma_rad"}
    if unknown:
        raise MapFormatError(f"markers[{i}] has unknown keys {sorted(unknown)}")
    if "x_m" not in obj or "y_m" not in obj:
        raise MapFormatError(f"markers[{i}] needs x_m and y_m (metres)")
    sig = {
        k: (None if obj.get(k) is None else _number(obj[k], f"markers[{i}].{k}"))
        for k in ("range_sigma_m", "bearing_sigma_rad")
    }
    marker_id = str(obj.get("id", f"M{i}"))
    _check_text(marker_id, f"markers[{i}].id")
    return Marker(
        _number(obj["x_m"], f"markers[{i}].x_m"),
        _number(obj["y_m"], f"markers[{i}].y_m"),
        marker_id,
        **sig,
    )


def _check_text(text: str, where: str) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        bad = text[exc.start : exc.end].encode("unicode_escape").decode()
        raise MapFormatError(
            f"{where} holds {bad}, a lone surrogate: not valid Unicode text"
        ) from None


def _check_plain_json(value: Any, where: str) -> None:
    """Refuse what JSON cannot carry (NaN, ±Infinity, lone surrogates) anywhere in ``value``."""
    if isinstance(value, float) and not math.isfinite(value):
        raise MapFormatError(f"{where} is {value!r}: JSON numbers must be finite")
    if isinstance(value, str):
        _check_text(value, where)
    elif isinstance(value, Mapping):
        for key, item in value.items():
            _check_text(str(key), f"{where} key {str(key)[:40]!r}")
            _check_plain_json(item, f"{where}.{str(key)[:40]}")
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_plain_json(item, f"{where}[{i}]")


def _common(obj: Mapping[str, Any]) -> dict[str, Any]:
    metadata = obj.get("metadata", {})
    if not isinstance(metadata, Mapping):
        raise MapFormatError("metadata must be an object")
    name = obj.get("name", "map")
    if not isinstance(name, str):
        raise MapFormatError("name must be a string")
    _check_text(name, "name")
    _check_plain_json(metadata, "metadata")
    return {
        "name": name,
        "sensor": _dataclass_from(SensorModel, obj.get("sensor", {}), "sensor"),
        "localisation": _dataclass_from(
            LocalisationSettings, obj.get("localisation"), "localisation"
        ),
        "metadata": dict(metadata),
    }


def _count_points(obj: Any, depth: int = 0) -> int:
    """[x, y] points inside nested coordinate lists (a point: a list not holding lists)."""
    if not isinstance(obj, list) or depth > 6:
        return 0
    if not obj or not isinstance(obj[0], list):
        return 1
    return sum(_count_points(item, depth + 1) for item in obj)


def _check_vertex_budget(coordinate_lists: list[Any], limits: MapLimits) -> None:
    # Counted before any polygon is built, so an oversize upload fails fast and small.
    total = sum(_count_points(c) for c in coordinate_lists)
    if total > limits.max_vertices:
        raise MapSizeError(
            f"map has {total} polygon vertices, over the limit of {limits.max_vertices}; "
            "simplify it or raise MapLimits.max_vertices"
        )


def _own_from_dict(obj: Mapping[str, Any], limits: MapLimits) -> Map:
    if obj.get("version", FORMAT_VERSION) != FORMAT_VERSION:
        raise MapFormatError(f"unsupported omniplan-map version {obj.get('version')!r}; use 1")
    if "boundary" not in obj and "occupancy_grid" in obj:
        return _grid_from_dict(obj, limits)
    if "boundary" not in obj:
        raise MapFormatError(
            "omniplan-map needs a 'boundary' (rings of [x, y] metres) or an 'occupancy_grid'"
        )
    obstacles = obj.get("obstacles", [])
    markers = obj.get("markers", [])
    if not isinstance(obstacles, list) or not isinstance(markers, list):
        raise MapFormatError("'obstacles' and 'markers' must be lists")
    _check_vertex_budget([obj["boundary"], *obstacles, *_zone_coordinates(obj)], limits)
    keepouts, speed_zones = parse_zones(obj.get("zones"))
    return Map(
        boundary=polygon_from_rings(obj["boundary"], "boundary"),
        obstacles=tuple(polygon_from_rings(o, f"obstacle {i}") for i, o in enumerate(obstacles)),
        markers=tuple(_marker(m, i) for i, m in enumerate(markers)),
        limits=limits,
        keepouts=keepouts,
        speed_zones=speed_zones,
        **_common(obj),
    )


def _zone_coordinates(obj: Mapping[str, Any]) -> list[Any]:
    zones = obj.get("zones")
    if not isinstance(zones, list):
        return []
    return [
        z["geometry"].get("coordinates")
        for z in zones
        if isinstance(z, Mapping) and isinstance(z.get("geometry"), Mapping)
    ]


def _grid_from_dict(obj: Mapping[str, Any], limits: MapLimits) -> Map:
    from dataclasses import replace

    from planner.maps.grid import map_from_grid
    from planner.maps.occupancy import grid_from_occupancy_dict

    grid, yaw = grid_from_occupancy_dict(obj["occupancy_grid"], limits)
    common = _common(obj)
    base = map_from_grid(
        grid, name=common["name"], yaw_rad=yaw, limits=limits, metadata=common["metadata"]
    )
    markers = obj.get("markers", [])
    if not isinstance(markers, list):
        raise MapFormatError("'markers' must be a list")
    _check_vertex_budget(_zone_coordinates(obj), limits)
    keepouts, speed_zones = parse_zones(obj.get("zones"))
    return replace(
        base,
        keepouts=keepouts,
        speed_zones=speed_zones,
        markers=tuple(_marker(m, i) for i, m in enumerate(markers)),
        sensor=common["sensor"],
        localisation=common["localisation"],
    )


def _geojson_from_dict(obj: Mapping[str, Any], limits: MapLimits) -> Map:
    features = obj.get("features")
    if not isinstance(features, list):
        raise MapFormatError("FeatureCollection needs a 'features' list")
    _check_vertex_budget(
        [
            f["geometry"].get("coordinates")
            for f in features
            if isinstance(f, Mapping) and isinstance(f.get("geometry"), Mapping)
        ],
        limits,
    )
    boundary = None
    obstacles: list[shapely.Polygon] = []
    markers: list[Marker] = []
    keepouts: list[shapely.Polygon] = []
    speed_zones: list[SpeedZone] = []
    for i, feature in enumerate(features):
        if not isinstance(feature, Mapping) or not isinstance(feature.get("geometry"), Mapping):
            raise MapFormatError(f"features[{i}] must be a Feature with a geometry")
        props = feature.get("properties") or {}
        if not isinstance(props, Mapping):
            raise MapFormatError(f"features[{i}].properties must be an object")
        role = props.get("role")
        geom = feature["geometry"]
        kind, coords = geom.get("type"), geom.get("coordinates")
        what = f"features[{i}] ({role})"
        if role == "boundary":
            if kind != "Polygon" or boundary is not None:
                raise MapFormatError("exactly one boundary feature, a Polygon, is required")
            boundary = polygon_from_rings(coords, what)
        elif role == "obstacle":
            if kind == "Polygon":
                obstacles.append(polygon_from_rings(coords, what))
            elif kind == "MultiPolygon" and isinstance(coords, list):
                obstacles.extend(
                    polygon_from_rings(c, f"{what} part {j}") for j, c in enumerate(coords)
                )
            else:
                raise MapFormatError(f"{what}: obstacles must be Polygon or MultiPolygon")
        elif role == "marker":
            if kind != "Point" or not isinstance(coords, list) or len(coords) not in (2, 3):
                raise MapFormatError(f"{what}: markers must be Points [x, y] in metres")
            entry = {k: props[k] for k in ("range_sigma_m", "bearing_sigma_rad") if k in props}
            entry.update(id=str(props.get("id", f"M{len(markers)}")), x_m=coords[0], y_m=coords[1])
            markers.append(_marker(entry, len(markers)))
        elif role in ZONE_ROLES:
            k, z = parse_zone(feature, f"features[{i}]")
            keepouts += k
            speed_zones += z
        else:
            raise MapFormatError(
                f"features[{i}].properties.role must be boundary, obstacle, marker, keepout or "
                f"speed_limit, got {role!r}"
            )
    if boundary is None:
        raise MapFormatError("GeoJSON map needs one feature with properties.role = 'boundary'")
    common = obj.get("properties") or {}
    if not isinstance(common, Mapping):
        raise MapFormatError("FeatureCollection properties must be an object")
    return Map(
        boundary=boundary,
        obstacles=tuple(obstacles),
        markers=tuple(markers),
        limits=limits,
        keepouts=tuple(keepouts),
        speed_zones=tuple(speed_zones),
        **_common(common),
    )


def map_from_dict(obj: Any, limits: MapLimits | None = None) -> Map:
    """A ``Map`` from the own JSON format or a GeoJSON FeatureCollection (metres, map frame).

    Raises:
        MapError: a subclass saying what is wrong with the input.
    """
    limits = limits or MapLimits()
    if not isinstance(obj, Mapping):
        raise MapFormatError(
            "a map must be a JSON object (own format or GeoJSON FeatureCollection)"
        )
    try:
        if obj.get("type") == "FeatureCollection":
            return _geojson_from_dict(obj, limits)
        if obj.get("format") == FORMAT_NAME:
            return _own_from_dict(obj, limits)
    except RecursionError:
        raise MapFormatError("map JSON is nested too deeply") from None
    raise MapFormatError(
        f"unknown map JSON: expected {{'format': '{FORMAT_NAME}', ...}} or a GeoJSON "
        "FeatureCollection"
    )


def _settings_dict(value: Any) -> dict[str, Any] | None:
    return None if value is None else asdict(value)


def _marker_dict(m: Marker) -> dict[str, Any]:
    out: dict[str, Any] = {"id": m.id, "x_m": m.x_m, "y_m": m.y_m}
    for key in ("range_sigma_m", "bearing_sigma_rad"):
        if getattr(m, key) is not None:
            out[key] = getattr(m, key)
    return out


def map_to_json(m: Map) -> dict[str, Any]:
    """The own JSON format of a map (a JSON-ready dict; see ``planner/schemas/map.schema.json``)."""
    out: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": m.name,
        "units": "m",
        "boundary": polygon_to_rings(m.boundary),
        "obstacles": [polygon_to_rings(o) for o in m.obstacles],
        "markers": [_marker_dict(k) for k in m.markers],
        "sensor": asdict(m.sensor),
        "metadata": dict(m.metadata),
    }
    if m.keepouts or m.speed_zones:
        # Only when present, so the hashes of maps without site rules stay as they were.
        out["zones"] = zone_features(m)
    if m.localisation is not None:
        out["localisation"] = asdict(m.localisation)
    return out


def map_to_geojson(m: Map) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (``properties.role`` boundary/obstacle/marker; metres)."""
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "properties": {"role": "boundary", "name": m.name},
            "geometry": {"type": "Polygon", "coordinates": polygon_to_rings(m.boundary)},
        }
    ]
    features += [
        {
            "type": "Feature",
            "properties": {"role": "obstacle", "index": i},
            "geometry": {"type": "Polygon", "coordinates": polygon_to_rings(o)},
        }
        for i, o in enumerate(m.obstacles)
    ]
    features += zone_features(m)
    for k in m.markers:
        props = {"role": "marker", **_marker_dict(k)}
        del props["x_m"], props["y_m"]
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Point", "coordinates": [k.x_m, k.y_m]},
            }
        )
    properties: dict[str, Any] = {
        "name": m.name,
        "units": "m",
        "frame": "map frame, metres (not longitude/latitude)",
        "sensor": asdict(m.sensor),
        "metadata": dict(m.metadata),
    }
    if m.localisation is not None:
        properties["localisation"] = asdict(m.localisation)
    return {"type": "FeatureCollection", "properties": properties, "features": features}


def map_content_hash(m: Map) -> str:
    """SHA-256 (hex) of the map's canonical own-JSON form; equal maps give equal hashes."""
    canonical = json.dumps(map_to_json(m), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _json_error_context(exc: json.JSONDecodeError) -> str:
    return f"line {exc.lineno} column {exc.colno}: {exc.msg}"


def _parse_int(text: str) -> int | float:
    return int(text) if len(text) <= 100 else float(text)


def map_from_json_bytes(data: bytes, limits: MapLimits | None = None) -> Map:
    """Parse own-format or GeoJSON bytes (UTF-8) into a ``Map``."""
    try:
        # An integer too long for int() (over 4300 digits) becomes a float (±inf), which the
        # field's own check then refuses by name.
        obj = json.loads(data.decode("utf-8"), parse_int=_parse_int)
    except UnicodeDecodeError:
        raise MapFormatError("map JSON must be UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise MapFormatError(f"map JSON is malformed at {_json_error_context(exc)}") from None
    except RecursionError:
        raise MapFormatError("map JSON is nested too deeply") from None
    return map_from_dict(obj, limits)


def map_json_schema() -> dict[str, Any]:
    """The published JSON Schema (draft 2020-12) of the own format."""
    from importlib import resources

    text = resources.files("planner").joinpath("schemas/map.schema.json").read_text("utf-8")
    return json.loads(text)
