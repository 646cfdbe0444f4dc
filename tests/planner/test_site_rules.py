"""Site rules: keep-outs and speed zones in the map formats, the territory, Nav2 filter masks,
and the speed profile (every instant within the caps)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml
from PIL import Image

from dynamics import Vehicle
from dynamics.payload import OperatingLimits
from planner.maps import MapError, map_content_hash, map_from_dict, map_to_geojson, map_to_json
from planner.maps.nav2_masks import FilterInfo, filter_info_from, mask_values, with_filter_masks
from planner.maps.ros import load_ros_map
from planner.path.analytic_paths import StraightPath
from planner.path.heading import make_heading
from planner.space.ezone import territory
from planner.speed.caps import SpeedZones
from planner.speed.profile import time_optimal_profile
from tests.site_rules_map import KEEPOUT, ZONE, ZONE_LIMIT_MPS, aisle_map


def _rect(x0, y0, x1, y1):
    return [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]


def test_zones_round_trip_through_both_formats_and_enter_the_hash() -> None:
    m = map_from_dict(aisle_map())
    assert len(m.keepouts) == 1 and len(m.speed_zones) == 1
    assert m.speed_zones[0].max_speed_mps == ZONE_LIMIT_MPS
    assert m.keepouts[0].equals(KEEPOUT) and m.speed_zones[0].polygon.equals(ZONE)
    for again in (map_from_dict(map_to_json(m)), map_from_dict(map_to_geojson(m))):
        assert again.keepouts[0].equals(KEEPOUT)
        assert again.speed_zones[0].polygon.equals(ZONE)
        assert again.speed_zones[0].max_speed_mps == ZONE_LIMIT_MPS
        assert map_content_hash(again) == map_content_hash(m)
    bare = map_from_dict(aisle_map(zones=False))
    assert map_content_hash(bare) != map_content_hash(m)
    assert "zones" not in map_to_json(bare)  # maps without rules hash as before


def _with_zone(feature: dict) -> dict:
    obj = aisle_map(zones=False)
    obj["zones"] = [feature]
    return obj


@pytest.mark.parametrize(
    ("props", "coords", "words"),
    [
        ({"role": "keepout"}, [[[0, 0], [4, 2], [4, 0], [0, 1], [0, 0]]], "not a valid polygon"),
        ({"role": "keepout"}, _rect(7, 2, 9, 4), "outside the map"),
        ({"role": "speed_limit", "max_speed_mps": -1}, _rect(3, 0, 4, 1), "> 0"),
        ({"role": "speed_limit", "max_speed_mps": float("nan")}, _rect(3, 0, 4, 1), "finite"),
        ({"role": "speed_limit"}, _rect(3, 0, 4, 1), "max_speed_mps"),
        ({"role": "speed_limit", "max_speed_mps": "1"}, _rect(3, 0, 4, 1), "number"),
        ({"role": "slow"}, _rect(3, 0, 4, 1), "role"),
    ],
)
def test_bad_zones_are_map_errors(props, coords, words) -> None:
    feature = {
        "type": "Feature",
        "properties": props,
        "geometry": {"type": "Polygon", "coordinates": coords},
    }
    with pytest.raises(MapError, match=words):
        map_from_dict(_with_zone(feature))
    collection = map_to_geojson(map_from_dict(aisle_map(zones=False)))
    collection["features"].append(feature)
    with pytest.raises(MapError, match=words):
        map_from_dict(collection)


def test_keepout_joins_the_ezone_and_is_reported_apart() -> None:
    small = Vehicle(side_m=0.5, body_mass_kg=30, wheel_mass_kg=4, body_height_m=0.2)
    with_rules = territory(map_from_dict(aisle_map()), small)
    without = territory(map_from_dict(aisle_map(zones=False)), small)
    assert with_rules.keepouts.equals(KEEPOUT)
    assert with_rules.obstacles.equals(without.obstacles)
    r = small.swept_radius_m
    # No territory point's footprint reaches into the keep-out; without it, some does.
    assert with_rules.geometry.distance(KEEPOUT) >= r - 1e-9
    assert without.geometry.distance(KEEPOUT) < r
    assert with_rules.area_m2 < without.area_m2


# ---- Nav2 filter masks ------------------------------------------------------------------


def _ros(tmp: Path, name: str, pixels: np.ndarray, mode: str = "trinary", **extra) -> Path:
    Image.fromarray(pixels.astype(np.uint8), mode="L").save(tmp / f"{name}.pgm")
    doc = {
        "image": f"{name}.pgm",
        "resolution": 0.1,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": extra.pop("occupied_thresh", 0.65),
        "free_thresh": extra.pop("free_thresh", 0.196),
        "mode": mode,
    }
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_nav2_keepout_and_speed_masks_beside_a_ros_map(tmp_path: Path) -> None:
    h, w = 30, 80  # 3 m × 8 m at 0.1 m; row 0 is the top (y = 3 m)
    floor = np.full((h, w), 254)
    m = load_ros_map(_ros(tmp_path, "map", floor))
    keep = np.full((h, w), 254)
    keep[0:10, 0:10] = 0  # black: value 100 → keep-out, x ∈ [0, 1], y ∈ [2, 3]
    speed = np.full((h, w), 255)  # white: p = 0 → value 0 → no limit
    speed[20:30, 30:50] = 127  # p = 0.502 → round(100 p) = 50 → 100 − 50 = 50 % of max
    keep_yaml = _ros(tmp_path, "keepout_mask", keep)
    speed_yaml = _ros(
        tmp_path, "speed_mask", speed, mode="scale", occupied_thresh=1.0, free_thresh=0.0
    )
    info = filter_info_from(
        {
            "costmap_filter_info_server": {
                "ros__parameters": {"type": 1, "base": 100.0, "multiplier": -1.0}
            }
        },
        "params",
    )
    assert info == FilterInfo(1, 100.0, -1.0)
    ruled = with_filter_masks(
        m, [(keep_yaml, FilterInfo(0)), (speed_yaml, info)], robot_max_speed_mps=2.0
    )
    assert len(ruled.keepouts) == 1
    assert ruled.keepouts[0].equals(shapely.box(0.0, 2.0, 1.0, 3.0))
    (zone,) = ruled.speed_zones
    assert zone.polygon.equals(shapely.box(3.0, 0.0, 5.0, 1.0))
    assert zone.max_speed_mps == pytest.approx(1.0)  # 50 % of 2 m/s
    absolute = with_filter_masks(m, [(speed_yaml, FilterInfo(2, 0.0, 0.02))])
    assert absolute.speed_zones[0].max_speed_mps == pytest.approx(1.0)  # 0.02 · 50 m/s
    with pytest.raises(MapError, match="maximum speed"):
        with_filter_masks(m, [(speed_yaml, info)])
    with pytest.raises(MapError, match="type"):
        FilterInfo(3)


def test_mask_values_follow_nav2s_current_rule() -> None:
    spec = {"mode": "trinary", "negate": False, "occupied_thresh": 0.65, "free_thresh": 0.196}
    # p = 1 − shade: p = 0.65 exactly is occupied, p = 0.196 exactly is free (>=, <=).
    shade = np.array([[1 - 0.65, 1 - 0.196, 0.5, 0.0, 1.0]])
    np.testing.assert_array_equal(mask_values(shade, None, spec), [[100, 0, -1, 100, 0]])
    scale = {**spec, "mode": "scale", "occupied_thresh": 1.0, "free_thresh": 0.0}
    np.testing.assert_array_equal(mask_values(np.array([[0.75, 0.25]]), None, scale), [[25, 75]])
    raw = {**spec, "mode": "raw"}
    np.testing.assert_array_equal(mask_values(np.array([[40 / 255]]), None, raw), [[40]])


# ---- the profile under caps --------------------------------------------------------------


def _fine_states(profile, dt_s: float = 0.002):
    t = np.arange(0.0, profile.duration_s, dt_s)
    return profile.states_at(t)


@pytest.mark.parametrize("dense", [False, True])
def test_speed_zone_and_operating_limits_hold_at_every_instant(dense: bool) -> None:
    path = StraightPath((0.0, 0.5), 0.0, 8.0)
    v = Vehicle(
        operating=OperatingLimits(max_speed_mps=1.5, max_accel_mps2=0.8, max_decel_mps2=1.1)
    )
    zones = SpeedZones.of(map_from_dict(aisle_map()).speed_zones)
    heading = make_heading(path, 0.0, 0.0, "tangent")
    prof = time_optimal_profile(path, heading, v, ds_m=0.1, dense=dense, zones=zones)
    s, sdot, sddot = _fine_states(prof)
    assert sdot.max() <= 1.5 * (1 + 1e-9)
    xy = path.position(s)
    near = shapely.distance(shapely.points(xy), ZONE) <= v.swept_radius_m
    assert near.any() and sdot[near].max() <= ZONE_LIMIT_MPS * (1 + 1e-9)
    assert sddot.max() <= 0.8 * (1 + 1e-9) and sddot.min() >= -1.1 * (1 + 1e-9)
    labels = {label for *_, label in prof.binding}
    assert {"speed_zone", "max_speed", "max_accel", "max_decel"} <= labels
    # Without the rules it is faster: the caps were binding.
    free = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1, dense=dense)
    assert free.duration_s < prof.duration_s


def test_yaw_rate_cap_holds() -> None:
    path = StraightPath((0.0, 0.0), 0.0, 6.0)
    heading = make_heading(path, 0.0, math.pi, "tangent")  # turns on the spot while driving
    v = Vehicle(operating=OperatingLimits(max_yaw_rate_radps=0.5))
    prof = time_optimal_profile(path, heading, v, ds_m=0.05)
    s, sdot, _ = _fine_states(prof)
    dq = heading.evaluate(path, s)[1]
    assert np.max(np.abs(dq) * sdot) <= 0.5 * 1.01
    assert any(label == "max_yaw_rate" for *_, label in prof.binding)
