"""Maps: the ``Map`` model, its validation, and loaders for own JSON, GeoJSON, ROS and Moving AI.

Coordinates are metres in the map frame everywhere (x right, y up).
"""

from planner.maps.errors import (
    MapError,
    MapFormatError,
    MapGeometryError,
    MapMarkerError,
    MapSizeError,
)
from planner.maps.grid import OccupancyGrid, mask_to_polygons, polygons_to_mask
from planner.maps.loaders import load_example, load_map
from planner.maps.model import (
    DEFAULT_MAX_CELLS,
    DEFAULT_MAX_VERTICES,
    LocalisationSettings,
    Map,
    MapLimits,
    Marker,
    SensorModel,
)
from planner.maps.movingai import WAREHOUSE_CELL_SIZE_M, ScenarioQuery, load_scenarios
from planner.maps.own_json import (
    map_content_hash,
    map_from_dict,
    map_from_json_bytes,
    map_json_schema,
    map_to_geojson,
    map_to_json,
)

__all__ = [
    "DEFAULT_MAX_CELLS",
    "DEFAULT_MAX_VERTICES",
    "LocalisationSettings",
    "Map",
    "MapError",
    "MapFormatError",
    "MapGeometryError",
    "MapLimits",
    "MapMarkerError",
    "MapSizeError",
    "Marker",
    "OccupancyGrid",
    "ScenarioQuery",
    "SensorModel",
    "WAREHOUSE_CELL_SIZE_M",
    "load_example",
    "load_map",
    "load_scenarios",
    "map_content_hash",
    "map_from_dict",
    "map_from_json_bytes",
    "map_json_schema",
    "map_to_geojson",
    "map_to_json",
    "mask_to_polygons",
    "polygons_to_mask",
]
