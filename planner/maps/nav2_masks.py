"""Nav2 costmap filter masks (keepout and speed) loaded beside a ROS map as site rules.

A mask is an ordinary map_server map (yaml + image). Its pixels become OccupancyGrid values as
Nav2's current loader makes them (``nav2_map_server`` ``map_io``; ``../shared/FORMATS.md``):
p = 1 − pixel/255 (p = pixel/255 with ``negate: 1``); ``trinary``: p >= occupied_thresh → 100,
p <= free_thresh → 0, else −1; ``scale``: the same two ends and round(100 (p − free) /
(occ − free)) in between; ``raw``: the pixel value itself; a transparent pixel (alpha < 1) is −1
in ``scale`` mode. (Older releases used strict comparisons and a factor 99; we follow the
current rule.)

The filter's meaning is the costmap filter info server's parameters: ``type`` 0 = keepout
(cells of value 100 are forbidden), 1 = speed limit in percent of the robot's maximum speed,
2 = speed limit in m/s; a speed cell of value v in 1..100 limits the speed to
``base + multiplier · v`` (0 = no limit, −1 = not for this filter; a percent limit outside
[0, 100] or an absolute one below 0 means no limit). A limit of exactly 0 m/s forbids the
cells (a keep-out). The zones are clipped to the map's boundary.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.affinity
import yaml

from planner.maps.errors import MapFormatError, MapGeometryError
from planner.maps.grid import mask_to_polygons, polygon_parts
from planner.maps.model import Map, MapLimits, SpeedZone
from planner.maps.ros import _image_channels, read_ros_yaml

FILTER_TYPES = {0: "keepout", 1: "speed_percent", 2: "speed_mps"}


@dataclass(frozen=True)
class FilterInfo:
    """A costmap filter info server's parameters.

    Attributes:
        type: 0 keepout, 1 speed in percent, 2 speed in m/s.
        base, multiplier: the value → limit law ``base + multiplier · v``.
    """

    type: int
    base: float = 0.0
    multiplier: float = 1.0

    def __post_init__(self) -> None:
        if self.type not in FILTER_TYPES or isinstance(self.type, bool):
            raise MapFormatError(f"filter type must be 0, 1 or 2, got {self.type!r}")
        for name in ("base", "multiplier"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise MapFormatError(f"filter {name} must be a finite number, got {v!r}")


def read_filter_info(path: str | Path) -> FilterInfo:
    """The filter parameters of a Nav2 params yaml (``costmap_filter_info_server:
    ros__parameters: {type, base, multiplier}``, or those keys at the top level)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFormatError(f"cannot read filter parameters {str(path)!r}: {exc}") from None
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{path.name}: malformed YAML: {str(exc).splitlines()[0]}") from None
    return filter_info_from(doc, path.name)


def filter_info_from(doc: Any, what: str) -> FilterInfo:
    """``FilterInfo`` from a parsed params mapping (nested the Nav2 way, or flat)."""
    if isinstance(doc, Mapping):
        for key in ("costmap_filter_info_server", "ros__parameters"):
            inner = doc.get(key)
            if isinstance(inner, Mapping):
                doc = inner
        if isinstance(doc.get("ros__parameters"), Mapping):
            doc = doc["ros__parameters"]
    if not isinstance(doc, Mapping) or "type" not in doc:
        raise MapFormatError(f"{what}: filter parameters need 'type' (0 keepout, 1 %, 2 m/s)")
    return FilterInfo(
        type=doc["type"],
        base=doc.get("base", 0.0),
        multiplier=doc.get("multiplier", 1.0),
    )


def mask_values(shade: np.ndarray, alpha: np.ndarray | None, spec: Mapping[str, Any]) -> np.ndarray:
    """OccupancyGrid values −1..100 of a mask image (Nav2's current rule), Shape (H, W) int."""
    if spec["mode"] == "raw":
        return np.rint(shade * 255.0).astype(np.int64)
    p = shade if spec["negate"] else 1.0 - shade
    occ, free = spec["occupied_thresh"], spec["free_thresh"]
    out = np.full(p.shape, -1, dtype=np.int64)
    if spec["mode"] == "scale":
        between = (p > free) & (p < occ)
        out[between] = np.rint(100.0 * (p[between] - free) / (occ - free)).astype(np.int64)
    out[p >= occ] = 100
    out[p <= free] = 0
    if spec["mode"] == "scale" and alpha is not None:
        out[alpha < 1.0] = -1
    return out


def _placed(cells: np.ndarray, spec: Mapping[str, Any], boundary: shapely.Polygon) -> list:
    ox, oy, yaw = spec["origin"]
    geom = mask_to_polygons(cells, spec["resolution"], (ox, oy))
    if yaw != 0.0:
        geom = shapely.affinity.rotate(geom, yaw, origin=(ox, oy), use_radians=True)
    # Masks usually cover the whole map: clip them to it (a cell-exact outline stays exact).
    clipped = shapely.intersection(geom, boundary)
    return [p for p in polygon_parts(clipped) if p.area > 0]


def _speed_limit(info: FilterInfo, value: int, robot_max_speed_mps: float | None) -> float | None:
    limit = info.base + info.multiplier * value
    if info.type == 1:
        if not 0.0 <= limit <= 100.0:
            return None
        if robot_max_speed_mps is None:
            raise MapFormatError(
                "a percent speed mask (type 1) needs the robot's maximum speed in m/s"
            )
        return limit / 100.0 * robot_max_speed_mps
    return None if limit < 0.0 else limit


def mask_zones(
    mask_yaml: str | Path,
    info: FilterInfo,
    boundary: shapely.Polygon,
    robot_max_speed_mps: float | None = None,
    limits: MapLimits | None = None,
) -> tuple[list[shapely.Polygon], list[SpeedZone]]:
    """(keep-outs, speed zones) of one filter mask, clipped to ``boundary``."""
    path = Path(mask_yaml)
    spec = read_ros_yaml(path)
    shade, alpha = _image_channels(spec["image"], limits or MapLimits())
    values = mask_values(shade, alpha, spec)
    if info.type == 0:
        return _placed(values == 100, spec, boundary), []
    keep: list[shapely.Polygon] = []
    zones: list[SpeedZone] = []
    for v in np.unique(values[(values >= 1) & (values <= 100)]):
        limit = _speed_limit(info, int(v), robot_max_speed_mps)
        if limit is None:
            continue
        parts = _placed(values == v, spec, boundary)
        if limit == 0.0:
            keep += parts
        else:
            zones += [SpeedZone(p, limit, f"{path.stem}:{int(v)}") for p in parts]
    if not keep and not zones and np.any(values > 0) and info.type == 0:
        raise MapGeometryError(f"{path.name}: the mask lies outside the map")
    return keep, zones


def with_filter_masks(
    m: Map,
    masks: list[tuple[str | Path, FilterInfo]],
    robot_max_speed_mps: float | None = None,
) -> Map:
    """``m`` with the site rules of Nav2 filter masks added (``[(mask yaml, info), ...]``)."""
    keep, zones = list(m.keepouts), list(m.speed_zones)
    for path, info in masks:
        k, z = mask_zones(path, info, m.boundary, robot_max_speed_mps, m.limits)
        keep += k
        zones += z
    return replace(m, keepouts=tuple(keep), speed_zones=tuple(zones))
