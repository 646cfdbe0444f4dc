"""``load_map`` (dispatch on the file suffix) and ``load_example`` (the bundled warehouse)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from planner.maps.errors import MapFormatError
from planner.maps.model import Map, MapLimits
from planner.maps.own_json import map_from_json_bytes

EXAMPLE_RESOURCE = "example_warehouse.json"


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise MapFormatError(f"map file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise MapFormatError(f"{str(path)!r} is a directory, not a map file") from None
    except OSError as exc:
        raise MapFormatError(f"cannot read map file {str(path)!r}: {exc.strerror}") from None


def load_map(
    path: str | Path,
    cell_size_m: float | None = None,
    limits: MapLimits | None = None,
    unknown_is_free: bool = False,
) -> Map:
    """Load any supported map file, chosen by suffix.

    ``.json`` own format or GeoJSON, ``.geojson``, ``.yaml``/``.yml`` ROS map_server, ``.map``
    Moving AI (needs ``cell_size_m``). ``unknown_is_free`` only affects occupancy grids.

    Raises:
        MapError: a subclass with a message saying what to fix.
    """
    path = Path(path)
    limits = limits or MapLimits()
    suffix = path.suffix.lower()
    if suffix in (".json", ".geojson"):
        return map_from_json_bytes(_read(path), limits)
    if suffix in (".yaml", ".yml"):
        from planner.maps.ros import load_ros_map

        return load_ros_map(path, limits=limits, unknown_is_free=unknown_is_free)
    if suffix == ".map":
        from planner.maps.movingai import load_movingai_map

        return load_movingai_map(path, cell_size_m=cell_size_m, limits=limits)
    raise MapFormatError(
        f"unsupported map file suffix {suffix!r}; use .json, .geojson, .yaml (ROS) "
        "or .map (Moving AI)"
    )


def load_example() -> Map:
    """The bundled example warehouse (60 m × 40 m, rack aisles of graded width, markers)."""
    data = resources.files("planner.data").joinpath(EXAMPLE_RESOURCE).read_bytes()
    return map_from_json_bytes(data)
