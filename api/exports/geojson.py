"""GeoJSON of a plan: the chosen path, start and goal, and every candidate route.

Coordinates are metres in the map frame (not WGS 84), as for the map GeoJSON of DESIGN §5; each
feature's ``properties.role`` says what it is (``path``, ``start``, ``goal``, ``candidate``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from api.exports.samples import ExportError, path_samples, plan_status, wrap_angle

_PLAN_FIGURES = ("status", "duration_s", "length_m", "min_vertical_force_n")


def plan_to_geojson(plan: Mapping) -> dict:
    """A FeatureCollection of the plan.

    A plan whose status is not ``ok`` has no path, start or goal features, only its candidates
    (so a ``no_safe_speed`` plan still shows the routes that were tried).

    Raises:
        ExportError: the dict is not a plan, or a path or candidate point is not a finite pair.
    """
    status = plan_status(plan)
    features: list[dict] = []
    if status == "ok":
        samples = path_samples(plan)
        props = {k: plan[k] for k in _PLAN_FIGURES if k in plan}
        props.update(
            role="path",
            t_s=samples.t_s.tolist(),
            v_mps=samples.v_mps.tolist(),
            yaw_rad=[wrap_angle(y) for y in samples.yaw_rad],
            s_m=samples.s_m.tolist(),
        )
        if "id" in plan:
            props["plan_id"] = plan["id"]
        features.append(_feature("LineString", samples.xy_m.tolist(), props))
        for role, i in (("start", 0), ("goal", -1)):
            x, y = samples.xy_m[i]
            props = {"role": role, "yaw_rad": wrap_angle(samples.yaw_rad[i])}
            features.append(_feature("Point", [float(x), float(y)], props))
    for rank, candidate in enumerate(plan.get("candidates") or []):
        if not isinstance(candidate, Mapping):
            raise ExportError(f"candidate {rank} is not an object")
        props = {k: v for k, v in candidate.items() if k != "points" and _is_scalar(v)}
        props.setdefault("rank", rank)
        props["role"] = "candidate"
        points = candidate.get("points")
        geometry_coords = _points(points, f"candidate {rank}") if points is not None else None
        if geometry_coords is not None and len(geometry_coords) >= 2:
            features.append(_feature("LineString", geometry_coords, props))
        else:
            features.append({"type": "Feature", "geometry": None, "properties": props})
    # Foreign members (RFC 7946 §6.1) say what the coordinates are, since they are not WGS 84.
    return {
        "type": "FeatureCollection",
        "coordinate_frame": "map",
        "units": "m",
        "features": features,
    }


def _feature(kind: str, coordinates: list, properties: dict) -> dict:
    return {
        "type": "Feature",
        "geometry": {"type": kind, "coordinates": coordinates},
        "properties": properties,
    }


def _is_scalar(value: object) -> bool:
    return value is None or isinstance(value, str | bool | int | float)


def _points(points: object, what: str) -> list[list[float]]:
    if not isinstance(points, list):
        raise ExportError(f"{what}: 'points' must be a list of [x, y] pairs")
    out = []
    for p in points:
        if not isinstance(p, list | tuple) or len(p) != 2:
            raise ExportError(f"{what}: every point must be an [x, y] pair")
        try:
            x, y = float(p[0]), float(p[1])
        except (TypeError, ValueError) as exc:
            raise ExportError(f"{what}: a point holds a non-numeric value") from exc
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ExportError(f"{what}: a point holds a non-finite number")
        out.append([x, y])
    return out


def round_coordinates(doc: dict, digits: int) -> dict:
    """A copy of a GeoJSON document with every coordinate rounded to ``digits`` decimals.

    Maps from occupancy grids carry vertices like ``1.2000000000000002`` (cell index × resolution);
    a reader wants millimetres, not the last bits of a double.
    """

    def walk(value: object) -> object:
        if isinstance(value, float):
            return round(value, digits)
        if isinstance(value, list):
            return [walk(v) for v in value]
        return value

    def feature(f: dict) -> dict:
        geometry = f.get("geometry")
        if isinstance(geometry, dict) and "coordinates" in geometry:
            geometry = {**geometry, "coordinates": walk(geometry["coordinates"])}
        return {**f, "geometry": geometry}

    return {**doc, "features": [feature(f) for f in doc.get("features", [])]}
