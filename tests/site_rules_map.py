"""A synthetic site for the vehicle-profile tests: a rack ringed by 1 m aisles, a keep-out
closing the left end aisle and a speed zone in the bottom aisle (own JSON, metres).

The seed vehicle (swept radius 1.155 m) fits nowhere; ``TINY`` (0.5 m side) does.
"""

from __future__ import annotations

import shapely

ZONE_LIMIT_MPS = 0.3
ZONE = shapely.box(3.0, 0.0, 5.0, 1.0)
KEEPOUT = shapely.box(0.0, 1.0, 1.0, 2.0)
START = (2.0, 0.5, 0.0)
GOAL = (6.0, 2.5, 3.14159)

TINY = {
    "name": "tiny",
    "vehicle": {
        "side_m": 0.5,
        "body_mass_kg": 30,
        "wheel_mass_kg": 4,
        "body_height_m": 0.2,
        "motor_force_max_n": 200,
        "wheel_speed_max_mps": 2.0,
    },
    "payload": {"mass_kg": 10, "offset_m": [0.02, 0.0], "height_m": 0.35},
    "limits": {
        "max_speed_mps": 1.2,
        "max_accel_mps2": 1.0,
        "max_decel_mps2": 1.2,
        "max_yaw_rate_radps": 1.5,
        "traction_fraction": 0.8,
    },
}


def _rect(x0: float, y0: float, x1: float, y1: float) -> list:
    return [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]


def _feature(role: str, poly: shapely.Polygon, **props: object) -> dict:
    x0, y0, x1, y1 = poly.bounds
    return {
        "type": "Feature",
        "properties": {"role": role, **props},
        "geometry": {"type": "Polygon", "coordinates": _rect(x0, y0, x1, y1)},
    }


def aisle_map(zones: bool = True) -> dict:
    """The site as own JSON (with or without its site rules)."""
    return {
        "format": "omniplan-map",
        "version": 1,
        "name": "one-metre-aisles",
        "boundary": _rect(0, 0, 8, 3),
        "obstacles": [_rect(1, 1, 7, 2)],
        "localisation": {"constant_error_m": 0.05},
        "zones": [
            _feature("keepout", KEEPOUT),
            _feature("speed_limit", ZONE, max_speed_mps=ZONE_LIMIT_MPS, name="bottom aisle"),
        ]
        if zones
        else [],
    }


def check_rules(path: list[dict], swept_radius_m: float, max_speed_mps: float) -> None:
    """Every sample: v <= max speed; v <= the zone's limit where the footprint overlaps it; the
    footprint never inside the keep-out (all within 1 %)."""
    assert path
    for p in path:
        pt = shapely.Point(p["x"], p["y"])
        assert p["v"] <= max_speed_mps * 1.01, p
        if pt.distance(ZONE) <= swept_radius_m:
            assert p["v"] <= ZONE_LIMIT_MPS * 1.01, p
        assert pt.distance(KEEPOUT) >= swept_radius_m * 0.99, p
