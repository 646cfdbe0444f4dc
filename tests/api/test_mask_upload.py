"""Nav2 costmap filter masks uploaded over HTTP beside a ROS map: the stored map carries their
keep-out and speed zone, a plan honours both, and a bad part is a 422 naming it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
import yaml

from planner.maps import map_from_dict
from tests.api.test_vehicles import SWEPT, _ros_files
from tests.site_rules_map import GOAL, KEEPOUT, START, TINY, ZONE, ZONE_LIMIT_MPS, check_rules

H, W = 60, 160  # 3 m × 8 m at 5 cm; row 0 is the top (y = 3 m)


def _site(tmp: Path) -> dict[str, tuple[str, bytes]]:
    floor = np.full((H, W), 254)
    floor[20:40, 20:140] = 0  # the rack: x ∈ [1, 7], y ∈ [1, 2]
    keep = np.full((H, W), 254)
    keep[20:40, 0:20] = 0  # the left end aisle, x ∈ [0, 1], y ∈ [1, 2]
    speed = np.full((H, W), 255)
    # p = 1 − 77/255 = 0.698 → scale value 70 → Nav2's tutorial filter 100 − 70 = 30 % of the
    # 1 m/s top speed = 0.3 m/s, the own-JSON site's limit.
    speed[40:60, 60:100] = 77  # the zone x ∈ [3, 5], y ∈ [0, 1]
    paths = {
        "yaml": _ros_files(tmp, "site", floor),
        "keepout_yaml": _ros_files(tmp, "keep", keep),
        "speed_yaml": _ros_files(
            tmp, "speed", speed, mode="scale", occupied_thresh=1.0, free_thresh=0.0
        ),
    }
    parts = {}
    for part, path in paths.items():
        parts[part] = (path.name, path.read_bytes())
        image = part.replace("yaml", "image")
        parts[image] = (path.with_suffix(".pgm").name, path.with_suffix(".pgm").read_bytes())
    return parts


def test_ros_map_with_masks_uploads_and_plans_within_them(client, tmp_path) -> None:
    parts = _site(tmp_path)
    made = client.post("/v1/maps", files=parts, data={"speed_max_mps": "1.0"})
    assert made.status_code == 201, made.text
    map_id = made.json()["id"]
    stored = map_from_dict(client.get(f"/v1/maps/{map_id}/geojson").json())
    (keepout,) = stored.keepouts
    assert keepout.equals(KEEPOUT)
    (zone,) = stored.speed_zones
    assert zone.polygon.equals(ZONE)
    assert abs(zone.max_speed_mps - ZONE_LIMIT_MPS) < 1e-9
    # The same ROS map without masks is other content (a new id, no rules).
    bare = {k: v for k, v in parts.items() if k in ("yaml", "image")}
    plain = client.post("/v1/maps", files=bare)
    assert plain.status_code == 201 and plain.json()["id"] != map_id

    vid = client.post("/v1/vehicles", json=TINY).json()["id"]
    start = dict(zip(("x", "y", "yaw"), START, strict=True))
    goal = dict(zip(("x", "y", "yaw"), GOAL, strict=True))
    body = {"start": start, "goal": goal, "vehicle": vid, "options": {"max_speed_mps": 0.8}}
    plan = client.post(f"/v1/maps/{map_id}/plans", json=body)
    assert plan.status_code == 200, plan.text
    assert plan.json()["status"] == "ok"
    path = plan.json()["path"]
    check_rules(path, SWEPT, 0.8)
    assert any(shapely.Point(p["x"], p["y"]).distance(ZONE) <= SWEPT for p in path)


def test_bad_mask_parts_are_422_naming_the_part(client, tmp_path) -> None:
    parts = _site(tmp_path)
    no_image = {k: v for k, v in parts.items() if k != "keepout_image"}
    bad_filter = {**parts, "speed_filter": ("f.yaml", yaml.safe_dump({"type": 7}).encode())}
    bad_yaml = {**parts, "speed_yaml": ("s.yaml", b"image: x.pgm\nresolution: [")}
    wrong_type = {**parts, "keepout_image": ("keep.txt", b"x")}
    no_speed = {
        **{k: v for k, v in parts.items() if not k.startswith("speed")},
        "speed_filter": ("f.yaml", b"type: 2\n"),
    }
    cases = [
        (no_image, {}, "keepout_image"),
        (bad_filter, {}, "speed_filter"),
        (bad_yaml, {}, "speed_yaml"),
        (wrong_type, {}, "keepout_image"),
        (no_speed, {}, "speed_filter"),
        (parts, {"speed_max_mps": "-1"}, "speed_max_mps"),
    ]
    for files, data, part in cases:
        got = client.post("/v1/maps", files=files, data=data)
        assert got.status_code == 422, (part, got.text)
        assert got.headers["content-type"].startswith("application/problem+json")
        assert got.json()["detail"].startswith(part), (part, got.json()["detail"])
    # Masks beside a map that is not a ROS map are refused too.
    geo = {"file": ("m.geojson", b'{"type": "FeatureCollection", "features": []}')}
    mixed = client.post(
        "/v1/maps", files={**geo, **{k: parts[k] for k in ("keepout_yaml", "keepout_image")}}
    )
    assert mixed.status_code == 422
