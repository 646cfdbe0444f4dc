"""The ``Map``: a boundary polygon, obstacle polygons and localisation markers, in metres.

All coordinates are metres in the map frame (x right, y up). A ``Map`` validates itself on
construction, so any ``Map`` that exists is usable by ``planner.space.ezone``: polygons are valid
(no self-intersections), non-empty and finite, obstacles lie inside the boundary, markers lie inside
the boundary and not inside an obstacle, and the vertex count is within ``MapLimits``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType
from typing import Any

import numpy as np
import shapely

from planner.maps.errors import MapGeometryError, MapMarkerError, MapSizeError

#: Default limits; large enough for the Nav2 warehouse (1006 × 1674 px), small enough that a
#: malicious upload cannot exhaust memory.
DEFAULT_MAX_CELLS = 25_000_000
DEFAULT_MAX_VERTICES = 2_000_000
DEFAULT_MAX_MARKERS = 10_000
#: Largest side of a map's bounding box (m): beyond it the skeleton and the sigma grid can no
#: longer be built in bounded time and memory (a 1e12 m square never finishes).
DEFAULT_MAX_EXTENT_M = 10_000.0
#: Largest |coordinate| accepted (m); beyond it floating-point geometry loses millimetres.
MAX_COORDINATE_M = 1e7


@dataclass(frozen=True)
class MapLimits:
    """Size limits applied by every loader.

    Attributes:
        max_cells: largest occupancy grid accepted (width × height cells).
        max_vertices: largest total number of polygon vertices (boundary + obstacles).
        max_extent_m: largest width or height of the boundary's bounding box (m).
        max_markers: most localisation markers (σ costs time per point × marker).
    """

    max_cells: int = DEFAULT_MAX_CELLS
    max_vertices: int = DEFAULT_MAX_VERTICES
    max_extent_m: float = DEFAULT_MAX_EXTENT_M
    max_markers: int = DEFAULT_MAX_MARKERS

    def __post_init__(self) -> None:
        if not (self.max_cells >= 1 and self.max_vertices >= 4):
            raise ValueError("MapLimits need max_cells >= 1 and max_vertices >= 4")


@dataclass(frozen=True)
class Marker:
    """A localisation landmark at (x_m, y_m) in the map frame.

    ``range_sigma_m`` / ``bearing_sigma_rad`` override the map's ``SensorModel`` noise for this
    marker (e.g. a reflector that is measured better than the others); ``None`` keeps the map's.
    """

    x_m: float
    y_m: float
    id: str = ""
    range_sigma_m: float | None = None
    bearing_sigma_rad: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise MapMarkerError(f"marker {self.id!r}: coordinates must be finite metres")
        if max(abs(self.x_m), abs(self.y_m)) > MAX_COORDINATE_M:
            raise MapMarkerError(f"marker {self.id!r}: coordinates beyond ±{MAX_COORDINATE_M:g} m")
        for name in ("range_sigma_m", "bearing_sigma_rad"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise MapMarkerError(f"marker {self.id!r}: {name} must be a positive finite number")


@dataclass(frozen=True)
class SensorModel:
    """The vehicle's marker sensor.

    Attributes:
        range_sigma_m: standard deviation of a range measurement (m); ``None`` = no range readings.
        bearing_sigma_rad: standard deviation of a bearing measurement (rad); ``None`` = none.
            Bearings are taken as absolute (the heading is known from odometry/gyro), so a single
            marker with range and bearing fixes the position.
        max_range_m: markers farther than this are not seen (m).
        min_markers: fewer visible markers than this give an infinite error (a single
            mis-association would otherwise go unnoticed); 2 by default.
    """

    range_sigma_m: float | None = 0.05
    bearing_sigma_rad: float | None = 0.01
    max_range_m: float = 15.0
    min_markers: int = 2

    def __post_init__(self) -> None:
        for name in ("range_sigma_m", "bearing_sigma_rad"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise MapMarkerError(f"sensor.{name} must be a positive finite number or null")
        if self.range_sigma_m is None and self.bearing_sigma_rad is None:
            raise MapMarkerError("sensor needs range_sigma_m or bearing_sigma_rad (or both)")
        if not (self.max_range_m > 0 and math.isfinite(self.max_range_m)):
            raise MapMarkerError("sensor.max_range_m must be a positive finite number of metres")
        if not (isinstance(self.min_markers, int) and self.min_markers >= 1):
            raise MapMarkerError("sensor.min_markers must be an integer >= 1")


@dataclass(frozen=True)
class LocalisationSettings:
    """What localisation the user demands, and how the E-zone is evaluated.

    Attributes:
        required_precision_m: points where the error σ(p) exceeds this are in the E-zone (m).
        constant_error_m: σ everywhere when the map has no markers at all (m).
        confidence_k: σ = k·√λmax of the position covariance (k = 2 ≈ 86 % in 2-D).
        grid_resolution_m: spacing of the grid on which σ(p) is evaluated (m).
        clearance_levels: n, the number of σ levels (precision·j/n) used for the R + σ(p)
            clearance where σ varies.
    """

    required_precision_m: float = 0.25
    constant_error_m: float = 0.1
    confidence_k: float = 2.0
    grid_resolution_m: float = 0.5
    clearance_levels: int = 5

    def __post_init__(self) -> None:
        for name in ("required_precision_m", "confidence_k", "grid_resolution_m"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"localisation.{name} must be a positive finite number")
        if not (self.constant_error_m >= 0 and math.isfinite(self.constant_error_m)):
            raise ValueError("localisation.constant_error_m must be a finite number >= 0 (m)")
        if not (isinstance(self.clearance_levels, int) and 1 <= self.clearance_levels <= 64):
            raise ValueError("localisation.clearance_levels must be an integer in 1..64")


@dataclass(frozen=True)
class SpeedZone:
    """A site rule: wherever the vehicle's footprint overlaps ``polygon``, speed <= the limit.

    Attributes:
        polygon: the zone (metres, map frame).
        max_speed_mps: the speed limit (m/s), finite and > 0 (a zone nobody may enter is a
            keep-out).
        name: a label for reports.
    """

    polygon: shapely.Polygon
    max_speed_mps: float
    name: str = ""

    def __post_init__(self) -> None:
        v = self.max_speed_mps
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise MapGeometryError(
                f"speed zone {self.name!r}: max_speed_mps must be a finite number > 0 m/s, "
                f"got {v!r} (use a keep-out for a zone nobody may enter)"
            )
        object.__setattr__(self, "max_speed_mps", float(v))


def _check_polygon(poly: Any, what: str) -> shapely.Polygon:
    if not isinstance(poly, shapely.Polygon):
        raise MapGeometryError(f"{what} must be a polygon, got {type(poly).__name__}")
    coords = shapely.get_coordinates(poly)
    if not np.isfinite(coords).all():
        raise MapGeometryError(
            f"{what} has NaN or infinite coordinates (a number too large for a float64 is infinite)"
        )
    if poly.is_empty or not poly.area > 0:
        if not poly.is_empty and not poly.is_valid:
            # A bow tie's two lobes have opposite signed areas that cancel: say what it is.
            reason = shapely.is_valid_reason(poly)
            raise MapGeometryError(f"{what} is not a valid polygon ({reason}); fix the outline")
        raise MapGeometryError(
            f"{what} is empty or has zero area; give at least 3 distinct corners"
        )
    if np.abs(coords).max() > MAX_COORDINATE_M:
        raise MapGeometryError(
            f"{what} has coordinates beyond ±{MAX_COORDINATE_M:g} m; give metres in the map frame"
        )
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise MapGeometryError(f"{what} is not a valid polygon ({reason}); fix the outline")
    return poly


def _check_extent(boundary: shapely.Polygon, limits: MapLimits) -> None:
    minx, miny, maxx, maxy = boundary.bounds
    extent = max(maxx - minx, maxy - miny)
    if extent > limits.max_extent_m:
        raise MapSizeError(
            f"map is {extent:.3g} m across, over the limit of {limits.max_extent_m:g} m; check "
            "the units (metres) or split the site, or raise MapLimits.max_extent_m"
        )


@dataclass(frozen=True, eq=False)
class Map:
    """A workspace: where the vehicle may drive, what blocks it, and what it localises by.

    Attributes:
        boundary: outer outline of the workspace (metres, map frame); holes are allowed.
        obstacles: obstacle polygons, each inside the boundary (may touch it).
        markers: localisation landmarks.
        sensor: the marker sensor model.
        name: human-readable name.
        localisation: the map's own localisation demands, used when the caller gives none.
        metadata: free-form JSON-able data (e.g. ``example_query``), read-only.
        limits: the size limits this map was checked against.
        keepouts: site rules: polygons the vehicle's footprint never enters (they join the
            E-zone like obstacles but do not block the markers' line of sight).
        speed_zones: site rules: ``SpeedZone`` polygons with a speed limit.
    """

    boundary: shapely.Polygon
    obstacles: tuple[shapely.Polygon, ...] = ()
    markers: tuple[Marker, ...] = ()
    sensor: SensorModel = field(default_factory=SensorModel)
    name: str = "map"
    localisation: LocalisationSettings | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)
    limits: MapLimits = field(default_factory=MapLimits)
    keepouts: tuple[shapely.Polygon, ...] = ()
    speed_zones: tuple[SpeedZone, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        object.__setattr__(self, "keepouts", tuple(self.keepouts))
        object.__setattr__(self, "speed_zones", tuple(self.speed_zones))
        object.__setattr__(self, "markers", tuple(self.markers))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        _check_polygon(self.boundary, "boundary")
        _check_extent(self.boundary, self.limits)
        n_vertices = shapely.get_num_coordinates(self.boundary)
        for i, obstacle in enumerate(self.obstacles):
            _check_polygon(obstacle, f"obstacle {i}")
        if self.obstacles:
            obstacles = np.asarray(self.obstacles, dtype=object)
            n_vertices += int(shapely.get_num_coordinates(obstacles).sum())
            outside = ~shapely.covered_by(obstacles, self.boundary)
            if outside.any():
                bad = np.flatnonzero(outside)[:5].tolist()
                raise MapGeometryError(
                    f"obstacles {bad} reach outside the boundary; clip them to it or enlarge it"
                )
        n_vertices += self._check_zones()
        if n_vertices > self.limits.max_vertices:
            raise MapSizeError(
                f"map has {n_vertices} polygon vertices, over the limit of "
                f"{self.limits.max_vertices}; simplify it or raise MapLimits.max_vertices"
            )
        if len(self.markers) > self.limits.max_markers:
            raise MapSizeError(
                f"map has {len(self.markers)} markers, over the limit of "
                f"{self.limits.max_markers}; thin them out or raise MapLimits.max_markers"
            )
        if self.markers:
            xy = self.marker_xy
            outside = ~shapely.intersects_xy(self.boundary, xy[:, 0], xy[:, 1])
            if outside.any():
                ids = [self.markers[i].id for i in np.flatnonzero(outside)[:5]]
                raise MapMarkerError(f"markers {ids} lie outside the boundary")
            if self.obstacles:
                tree = shapely.STRtree(self.obstacles)
                hits = tree.query(shapely.points(xy), predicate="within")
                if hits.size:
                    ids = sorted({self.markers[i].id for i in hits[0][:5]})
                    raise MapMarkerError(
                        f"markers {ids} lie inside an obstacle; move them onto its face or "
                        "into free space"
                    )

    def _check_zones(self) -> int:
        """Validate keep-outs and speed zones (valid polygons inside the boundary); their
        vertex count."""
        named = [(k, f"keep-out {i}") for i, k in enumerate(self.keepouts)]
        for i, z in enumerate(self.speed_zones):
            if not isinstance(z, SpeedZone):
                raise MapGeometryError(f"speed zone {i} must be a SpeedZone")
            named.append((z.polygon, f"speed zone {i} ({z.name or 'unnamed'})"))
        count = 0
        for poly, what in named:
            _check_polygon(poly, what)
            if not shapely.covered_by(poly, self.boundary):
                raise MapGeometryError(
                    f"{what} reaches outside the map's boundary; clip it to the map"
                )
            count += int(shapely.get_num_coordinates(poly))
        return count

    @cached_property
    def drivable_space(self) -> shapely.Polygon | shapely.MultiPolygon:
        """Free space minus the keep-outs (where the footprint may be)."""
        if not self.keepouts:
            return self.free_space
        return shapely.difference(self.free_space, shapely.union_all(self.keepouts))

    @cached_property
    def marker_xy(self) -> np.ndarray:
        """Marker positions, metres. Shape (M, 2)."""
        xy = np.array([(m.x_m, m.y_m) for m in self.markers], dtype=float).reshape(-1, 2)
        xy.flags.writeable = False  # cached on a frozen map: keep it read-only
        return xy

    @cached_property
    def obstacle_union(self) -> shapely.Geometry:
        """Union of the obstacles (an empty polygon without any); computed once per map for
        the free space and the territory."""
        return shapely.union_all(self.obstacles) if self.obstacles else shapely.Polygon()

    @cached_property
    def free_space(self) -> shapely.Polygon | shapely.MultiPolygon:
        """Boundary interior minus the obstacles (where the vehicle's footprint may be)."""
        if not self.obstacles:
            return self.boundary
        return shapely.difference(self.boundary, self.obstacle_union)

    @property
    def n_vertices(self) -> int:
        """Total number of polygon vertices (boundary + obstacles)."""
        geoms = np.asarray((self.boundary, *self.obstacles), dtype=object)
        return int(shapely.get_num_coordinates(geoms).sum())
