"""Site rules as GeoJSON-shaped features: keep-outs and speed-limit zones (metres, map frame).

The same feature shape serves the GeoJSON map (a feature of the collection) and the own format
(its ``zones`` list)::

    {"type": "Feature", "properties": {"role": "keepout"}, "geometry": {"type": "Polygon", ...}}
    {"type": "Feature", "properties": {"role": "speed_limit", "max_speed_mps": 0.5, "name": "dock"},
     "geometry": {"type": "Polygon", ...}}

A MultiPolygon gives one zone per part. Validation (valid polygons inside the boundary, speeds
finite and > 0) is the ``Map``'s own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import shapely

from planner.maps.errors import MapFormatError, MapGeometryError
from planner.maps.model import Map, SpeedZone

#: ``properties.role`` values of site-rule features.
ZONE_ROLES = ("keepout", "speed_limit")


def _polygons(geometry: Any, what: str) -> list[shapely.Polygon]:
    from planner.maps.own_json import polygon_from_rings

    if not isinstance(geometry, Mapping):
        raise MapFormatError(f"{what} needs a geometry")
    kind, coords = geometry.get("type"), geometry.get("coordinates")
    if kind == "Polygon":
        return [polygon_from_rings(coords, what)]
    if kind == "MultiPolygon" and isinstance(coords, list):
        return [polygon_from_rings(c, f"{what} part {j}") for j, c in enumerate(coords)]
    raise MapFormatError(f"{what}: a zone must be a Polygon or MultiPolygon, got {kind!r}")


def _speed(props: Mapping[str, Any], what: str) -> float:
    value = props.get("max_speed_mps")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MapFormatError(f"{what}: properties.max_speed_mps must be a number of m/s")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise MapGeometryError(
            f"{what}: properties.max_speed_mps must be finite and > 0 m/s, got {value!r}"
        )
    return value


def parse_zone(feature: Any, what: str) -> tuple[list[shapely.Polygon], list[SpeedZone]]:
    """(keep-outs, speed zones) of one site-rule feature."""
    if not isinstance(feature, Mapping):
        raise MapFormatError(f"{what} must be a GeoJSON Feature")
    props = feature.get("properties") or {}
    if not isinstance(props, Mapping):
        raise MapFormatError(f"{what}.properties must be an object")
    role = props.get("role")
    polys = _polygons(feature.get("geometry"), f"{what} ({role})")
    if role == "keepout":
        return polys, []
    if role == "speed_limit":
        speed = _speed(props, what)
        name = str(props.get("name", ""))
        return [], [SpeedZone(p, speed, name) for p in polys]
    raise MapFormatError(f"{what}.properties.role must be one of {list(ZONE_ROLES)}, got {role!r}")


def parse_zones(features: Any, what: str = "zones") -> tuple[tuple, tuple]:
    """(keep-outs, speed zones) of a list of site-rule features."""
    if features is None:
        return (), ()
    if not isinstance(features, list):
        raise MapFormatError(f"'{what}' must be a list of GeoJSON features")
    keep: list[shapely.Polygon] = []
    speed: list[SpeedZone] = []
    for i, f in enumerate(features):
        k, s = parse_zone(f, f"{what}[{i}]")
        keep += k
        speed += s
    return tuple(keep), tuple(speed)


def zone_features(m: Map) -> list[dict[str, Any]]:
    """The map's site rules as GeoJSON features (keep-outs first)."""
    from planner.maps.own_json import polygon_to_rings

    out: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "properties": {"role": "keepout", "index": i},
            "geometry": {"type": "Polygon", "coordinates": polygon_to_rings(k)},
        }
        for i, k in enumerate(m.keepouts)
    ]
    out += [
        {
            "type": "Feature",
            "properties": {"role": "speed_limit", "max_speed_mps": z.max_speed_mps, "name": z.name},
            "geometry": {"type": "Polygon", "coordinates": polygon_to_rings(z.polygon)},
        }
        for z in m.speed_zones
    ]
    return out
