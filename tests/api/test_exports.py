"""nav_msgs/Path JSON, GeoJSON and PNG exports against the closed-form synthetic plan."""

from __future__ import annotations

import copy
import io
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from shapely.geometry import shape

from api.exports import ExportError, path_samples
from api.exports.geojson import plan_to_geojson
from api.exports.nav_path import plan_to_nav_path, ros_time, yaw_quaternion
from api.exports.plot import plan_to_png
from tests.api.synthetic_plan import LENGTH_M, exact_position, synthetic_plan


@pytest.fixture(scope="module")
def plan():
    return synthetic_plan(yaw_end_rad=3.0 * math.pi)  # several turns: wrapping must hold


def test_nav_path_shape_frame_and_stamps(plan):
    msg = plan_to_nav_path(plan, stamp_s=1_700_000_000.25)
    assert msg["header"] == {
        "stamp": {"sec": 1_700_000_000, "nanosec": 250_000_000},
        "frame_id": "map",
    }
    assert len(msg["poses"]) == len(plan["path"]) == len(msg["speed_profile"])
    stamps = [
        p["header"]["stamp"]["sec"] + 1e-9 * p["header"]["stamp"]["nanosec"] for p in msg["poses"]
    ]
    expected = [1_700_000_000.25 + p["t"] for p in plan["path"]]
    assert stamps == pytest.approx(expected, abs=1e-6)
    assert all(p["header"]["frame_id"] == "map" for p in msg["poses"])
    assert msg["duration_s"] == pytest.approx(plan["duration_s"])
    assert msg["length_m"] == pytest.approx(LENGTH_M, abs=1e-3)


def test_nav_path_quaternions_round_trip_yaw(plan):
    msg = plan_to_nav_path(plan)
    for pose, sample in zip(msg["poses"], plan["path"], strict=True):
        q = pose["pose"]["orientation"]
        assert math.hypot(q["x"], q["y"], q["z"], q["w"]) == pytest.approx(1.0, abs=1e-12)
        assert q["x"] == q["y"] == 0.0
        yaw = math.atan2(2 * q["w"] * q["z"], 1 - 2 * q["z"] ** 2)
        assert math.remainder(yaw - sample["yaw"], math.tau) == pytest.approx(0.0, abs=1e-9)
        assert pose["pose"]["position"]["x"] == sample["x"]
        assert pose["pose"]["position"]["z"] == 0.0


def test_speed_profile_arc_length_and_time_consistent(plan):
    prof = plan_to_nav_path(plan)["speed_profile"]
    s = np.array([p["s"] for p in prof])
    t = np.array([p["t"] for p in prof])
    v = np.array([p["v"] for p in prof])
    assert s[-1] == pytest.approx(LENGTH_M, abs=1e-3)
    # ds/dt agrees with v (trapezoid rule; chords are shorter than arcs on the curve by ~1e-4).
    assert np.diff(s) == pytest.approx(0.5 * (v[:-1] + v[1:]) * np.diff(t), rel=1e-4)
    omega = np.array([p["omega"] for p in prof])
    # Yaw sweeps 3π linearly in s, so ω = v · 3π / L (away from the steep ends of the ramps).
    assert omega[5:-5] == pytest.approx(v[5:-5] * 3 * math.pi / LENGTH_M, rel=0.1, abs=0.02)
    assert np.all(omega >= 0.0)


def test_ros_time_and_quaternion_helpers():
    assert ros_time(0.0) == {"sec": 0, "nanosec": 0}
    assert ros_time(2.999999999999) == {"sec": 3, "nanosec": 0}
    with pytest.raises(ExportError):
        ros_time(-1.0)
    with pytest.raises(ExportError):
        plan_to_nav_path(synthetic_plan(), stamp_s=float("nan"))
    q = yaw_quaternion(np.array([0.0, math.pi]))
    assert q == pytest.approx(np.array([[0, 0, 0, 1], [0, 0, 1, 0]]), abs=1e-15)


def test_geojson_path_start_goal_candidates(plan):
    fc = plan_to_geojson(plan)
    assert fc["type"] == "FeatureCollection"
    assert (fc["coordinate_frame"], fc["units"]) == ("map", "m")
    roles = [f["properties"]["role"] for f in fc["features"]]
    assert roles == ["path", "start", "goal", "candidate", "candidate"]
    path = shape(fc["features"][0]["geometry"])
    assert path.length == pytest.approx(LENGTH_M, abs=1e-3)
    props = fc["features"][0]["properties"]
    assert props["status"] == "ok" and props["plan_id"] == "p-test"
    assert len(props["v_mps"]) == len(path.coords)
    goal = shape(fc["features"][2]["geometry"])
    gx, gy = exact_position(np.array([LENGTH_M]))[0]
    assert (goal.x, goal.y) == pytest.approx((gx, gy))
    assert fc["features"][2]["properties"]["yaw_rad"] == pytest.approx(
        math.remainder(3 * math.pi, math.tau)
    )
    cand = fc["features"][4]
    assert cand["properties"]["rank"] == 1 and cand["properties"]["status"] == "slower"
    assert shape(cand["geometry"]).hausdorff_distance(path) == pytest.approx(0.3, abs=0.05)


def test_geojson_of_failed_plan_keeps_candidates():
    failed = {
        "status": "no_safe_speed",
        "path": [],
        "candidates": [{"points": [[0, 0], [1, 1]]}, {}],
    }
    fc = plan_to_geojson(failed)
    assert [f["properties"]["role"] for f in fc["features"]] == ["candidate", "candidate"]
    assert fc["features"][1]["geometry"] is None
    with pytest.raises(ExportError, match="non-finite"):
        plan_to_geojson(
            {"status": "no_path", "candidates": [{"points": [[0, float("inf")], [1, 1]]}]}
        )


coords = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=2, max_size=30), st.floats(0, 5))
def test_geojson_round_trips_any_path(points, speed):
    path = [
        {"t": 0.1 * i, "x": x, "y": y, "yaw": 0.1 * i, "v": speed}
        for i, (x, y) in enumerate(points)
    ]
    plan = {"status": "ok", "path": path}
    xy = np.array(points)
    if np.hypot(*np.diff(xy, axis=0).T).sum() <= 1e-9:
        with pytest.raises(ExportError, match="zero length"):
            plan_to_geojson(plan)
        return
    line = shape(plan_to_geojson(plan)["features"][0]["geometry"])
    assert np.asarray(line.coords) == pytest.approx(xy)


sample_value = st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=3), st.none())


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.dictionaries(st.sampled_from(["t", "x", "y", "yaw", "v"]), sample_value), max_size=5
    )
)
def test_parser_rejects_garbage_with_export_error(path):
    # Whatever comes in, the parser returns finite arrays or raises ExportError, nothing else.
    try:
        s = path_samples({"status": "ok", "path": path})
    except ExportError:
        return
    assert np.all(np.isfinite(s.xy_m)) and np.all(np.isfinite(s.v_mps))
    assert np.all(np.diff(s.t_s) >= 0) and s.length_m > 0


def _saturated_pixels(png: bytes) -> tuple[tuple[int, int], np.ndarray]:
    img = Image.open(io.BytesIO(png))
    assert img.format == "PNG"
    rgb = np.asarray(img.convert("RGB"), dtype=int)
    return img.size, rgb


def test_png_draws_path_and_territory(plan):
    territory = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "ezone"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[-1, -1], [9, -1], [9, 7], [-1, 7], [-1, -1]]],
                },
            }
        ],
    }
    size, bare = _saturated_pixels(plan_to_png(plan, width_px=800, height_px=500))
    assert size == (800, 500)
    _, with_territory = _saturated_pixels(
        plan_to_png(plan, territory=territory, width_px=800, height_px=500)
    )
    ezone = np.all(np.abs(with_territory - np.array([0xF6, 0xD5, 0xD5])) <= 2, axis=-1)
    assert ezone.sum() > 5000
    assert (
        np.all(np.abs(bare - np.array([0xF6, 0xD5, 0xD5])) <= 2, axis=-1).sum() < 100
    )  # antialiased red marker edges only
    # viridis' yellow end (v = 2 m/s on the straight) appears on the path.
    yellow = (bare[..., 0] > 200) & (bare[..., 1] > 200) & (bare[..., 2] < 80)
    assert yellow.sum() > 50


def test_png_rejects_bad_requests(plan):
    with pytest.raises(ExportError, match="status"):
        plan_to_png({"status": "no_path"})
    with pytest.raises(ExportError, match="size"):
        plan_to_png(plan, width_px=10)
    broken = copy.deepcopy(plan)
    broken["path"][2]["v"] = -1.0
    with pytest.raises(ExportError, match="≥ 0"):
        plan_to_png(broken)


def test_nominal_forces_against_closed_form():
    from api.exports.forces import plan_vertical_forces
    from dynamics import Vehicle
    from tests.api.synthetic_plan import RADIUS_M, STRAIGHT_1_M, V_ARC_MPS

    veh = Vehicle()
    plan = synthetic_plan(ds_m=0.02, yaw_end_rad=0.0)  # fixed heading: no yaw terms
    out = plan_vertical_forces(plan, veh)
    fz = np.array(out["vertical_n"])
    mg = veh.total_mass_kg * 9.81
    # Vertical balance: the floor carries the weight at every instant.
    assert fz.sum(axis=1) == pytest.approx(np.full(len(fz), mg), rel=1e-6)
    s = np.array([p["s"] for p in plan_to_nav_path(plan)["speed_profile"]])
    v = np.array([p["v"] for p in plan["path"]])
    # Cruising on the first straight (v = 2 m/s, no acceleration): each wheel carries m g / 3.
    cruise = (np.abs(v - 2.0) < 1e-9) & (s > 2.5) & (s < 3.0)
    assert cruise.any()
    assert fz[cruise] == pytest.approx(np.full((cruise.sum(), 3), mg / 3), rel=1e-3)
    # Mid-arc (φ = 45°): centripetal v²/r towards the arc centre (5, 2), direction (−sin φ, cos φ).
    k = int(np.argmin(np.abs(s - (STRAIGHT_1_M + 0.25 * math.pi * RADIUS_M))))
    phi = 0.25 * math.pi
    accel = (V_ARC_MPS**2 / RADIUS_M) * np.array([-math.sin(phi), math.cos(phi)])
    h, R = veh.com_height_m, veh.circumradius_m
    e = np.array([[math.cos(a), math.sin(a)] for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)])
    expected = veh.total_mass_kg / 3 * (9.81 - 2 * h / R * (e @ accel))
    assert fz[k] == pytest.approx(expected, rel=2e-3)
    assert out["min_nominal_n"] == pytest.approx(fz.min().item())
    assert out["f_safe_n"] == pytest.approx(veh.f_safe)
    assert out["verified_min_vertical_force_n"] == 600.0


# ------------------------------------------------------------------ HTTP routes


@pytest.fixture(scope="module")
def client_and_ids(tmp_path_factory):
    from fastapi.testclient import TestClient

    from api.app import create_app
    from api.preparation import stored_key
    from api.settings import Settings
    from planner.maps import load_example, map_content_hash, map_to_json

    settings = Settings(data_dir=tmp_path_factory.mktemp("data"), workers=1, vda5050_v3=False)
    with TestClient(create_app(settings)) as client:
        st = client.app.state.service.store
        m = load_example()
        row = st.add_map(m.name, map_content_hash(m), "example", map_to_json(m))
        territory = {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": {"role": "ezone"},
                    "geometry": {
                        "type": "Polygon",
                        "coordinates": [[[-1, -1], [9, -1], [9, 7], [-1, 7], [-1, -1]]],
                    },
                }
            ],
        }
        # A prepared record stands in for the planner's territory, so the plot has a map beneath.
        key = stored_key(row)
        st.put_prepared(key, row.id, b"", territory, {"type": "FeatureCollection", "features": []})
        ok = st.add_plan(row.id, {}, synthetic_plan())
        failed = st.add_plan(row.id, {}, {"status": "no_path", "path": [], "candidates": []})
        yield client, ok.id, failed.id


def test_http_vda5050_versions_and_flag(client_and_ids):
    client, ok_id, _ = client_and_ids
    r = client.get(f"/v1/plans/{ok_id}/vda5050")
    assert r.status_code == 200
    order = r.json()
    assert order["version"] == "2.1.0" and order["orderId"] == f"omniplan-{ok_id}"
    assert len(order["edges"]) == len(order["nodes"]) - 1
    # Node positions name the stored map by default.
    assert {n["nodePosition"]["mapId"] for n in order["nodes"]} == {order_map_id(client, ok_id)}
    r = client.get(
        f"/v1/plans/{ok_id}/vda5050", params={"version": "2.0", "serial_number": "agv-7"}
    )
    assert r.json()["version"] == "2.0.0" and r.json()["serialNumber"] == "agv-7"
    r = client.get(f"/v1/plans/{ok_id}/vda5050", params={"version": "3.0"})
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
    assert "OMNIPLAN_VDA5050_V3" in r.json()["detail"]
    assert client.get(f"/v1/plans/{ok_id}/vda5050", params={"version": "9"}).status_code == 422
    r = client.get(f"/v1/plans/{ok_id}/vda5050", params={"base_nodes": 2})
    assert [n["released"] for n in r.json()["nodes"][:3]] == [True, True, False]
    bad = client.get(f"/v1/plans/{ok_id}/vda5050", params={"manufacturer": "a b/c"})
    assert bad.status_code == 422


def order_map_id(client, plan_id):
    return client.get(f"/v1/plans/{plan_id}").json()["map_id"]


def test_http_vda5050_v3_when_enabled(client_and_ids):
    client, ok_id, _ = client_and_ids
    settings = client.app.state.service.settings
    settings.vda5050_v3 = True
    try:
        r = client.get(f"/v1/plans/{ok_id}/vda5050", params={"version": "3.0"})
    finally:
        settings.vda5050_v3 = False
    assert r.status_code == 200
    assert r.json()["version"] == "3.0.0" and "maximumSpeed" in r.json()["edges"][0]


def test_http_path_geojson_png(client_and_ids):
    client, ok_id, _ = client_and_ids
    r = client.get(f"/v1/plans/{ok_id}/path", params={"frame_id": "warehouse", "stamp_s": 10})
    assert r.status_code == 200
    body = r.json()
    assert body["header"]["frame_id"] == "warehouse" and body["header"]["stamp"]["sec"] == 10
    assert len(body["poses"]) == len(body["speed_profile"]) == len(synthetic_plan()["path"])
    r = client.get(f"/v1/plans/{ok_id}/forces")
    assert r.status_code == 200 and len(r.json()["t_s"]) == len(body["poses"])
    r = client.get(f"/v1/plans/{ok_id}/geojson")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/geo+json")
    assert r.json()["features"][0]["properties"]["role"] == "path"
    r = client.get(f"/v1/plans/{ok_id}/plot.png", params={"width_px": 640, "height_px": 400})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    size, rgb = _saturated_pixels(r.content)
    assert size == (640, 400)
    # The stored territory (an E-zone feature here) is drawn beneath the path.
    assert np.all(np.abs(rgb - np.array([0xF6, 0xD5, 0xD5])) <= 2, axis=-1).sum() > 2000


def test_http_errors_are_problems(client_and_ids):
    client, _, failed_id = client_and_ids
    for suffix in ("vda5050", "path", "plot.png", "forces"):
        r = client.get(f"/v1/plans/{failed_id}/{suffix}")
        assert r.status_code == 409, suffix
        assert r.headers["content-type"].startswith("application/problem+json")
        assert "no_path" in r.json()["detail"]
        r = client.get(f"/v1/plans/nope/{suffix}")
        assert r.status_code == 404 and r.json()["status"] == 404
    # A failed plan still has (empty) GeoJSON: its candidates, no path.
    r = client.get(f"/v1/plans/{failed_id}/geojson")
    assert r.status_code == 200 and r.json()["features"] == []
    assert client.get("/v1/plans/nope/plot.png", params={"width_px": 5}).status_code == 422


def test_openapi_declares_export_routes(client_and_ids):
    client, _, _ = client_and_ids
    paths = client.get("/openapi.json").json()["paths"]
    for suffix in ("vda5050", "path", "geojson", "plot.png", "forces"):
        op = paths[f"/v1/plans/{{plan_id}}/{suffix}"]["get"]
        assert "404" in op["responses"]
    assert (
        "image/png" in paths["/v1/plans/{plan_id}/plot.png"]["get"]["responses"]["200"]["content"]
    )
