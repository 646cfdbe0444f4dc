"""Vehicle profiles and site rules over the CLI and HTTP: a small vehicle plans in 1 m aisles
the seed vehicle cannot use, within the speed zone, the speed cap and outside the keep-out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from sqlalchemy import select
from typer.testing import CliRunner

from api.cli import app
from api.store import PreparedRow
from dynamics.profile import profile_from_mapping
from tests.site_rules_map import GOAL, START, TINY, aisle_map, check_rules

runner = CliRunner()
SWEPT = profile_from_mapping(TINY).vehicle.swept_radius_m


@pytest.fixture
def site(tmp_path: Path) -> tuple[Path, Path]:
    m = tmp_path / "aisles.json"
    m.write_text(json.dumps(aisle_map()))
    v = tmp_path / "tiny.yaml"
    v.write_text(yaml.safe_dump(TINY))
    return m, v


def _pose(p: tuple[float, float, float]) -> str:
    return ",".join(str(c) for c in p)


def test_cli_small_vehicle_plans_where_the_seed_cannot(site, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    m, v = site
    base = ["plan", str(m), "--start", _pose(START), "--goal", _pose(GOAL), "--json"]
    seed = runner.invoke(app, base)
    assert seed.exit_code == 1
    assert json.loads(seed.stdout)["status"] == "no_path"
    small = runner.invoke(app, [*base, "--vehicle", str(v), "--max-speed", "0.8"])
    assert small.exit_code == 0, small.output
    out = json.loads(small.stdout)
    assert out["status"] == "ok"
    assert out["vehicle"]["name"] == "tiny"
    # The profile used: the file's with --max-speed applied (the lower cap).
    used = {**TINY, "limits": {**TINY["limits"], "max_speed_mps": 0.8}}
    assert out["vehicle"]["content_hash"] == profile_from_mapping(used).content_hash
    check_rules(out["path"], SWEPT, 0.8)
    assert {"speed_zone", "max_speed"} <= {b["limit"] for b in out["binding"]}


def test_cli_routes_and_vehicles_show(site) -> None:
    m, v = site
    routes = runner.invoke(
        app,
        ["routes", str(m), "--start", _pose(START), "--goal", _pose(GOAL), "--json"]
        + ["--vehicle", str(v), "--unknown-is-free"],
    )
    assert routes.exit_code == 0, routes.output
    assert json.loads(routes.stdout)["candidates"]
    shown = runner.invoke(app, ["vehicles", "show", str(v), "--json"])
    assert shown.exit_code == 0, shown.output
    figures = json.loads(shown.stdout)
    assert figures["circumradius_m"] == pytest.approx(0.5 / 3**0.5)
    assert sum(figures["static_wheel_loads_n"]) == pytest.approx(52.0 * 9.81)
    bad = v.with_name("bad.yaml")
    bad.write_text("vehicle: {side_m: 0.5, colour: red}\n")
    refused = runner.invoke(app, ["vehicles", "show", str(bad)])
    assert refused.exit_code == 2
    assert "vehicle.colour" in refused.output and "accepted" in refused.output
    assert runner.invoke(app, ["plan", str(m), "--vehicle", str(bad)]).exit_code == 2


def test_http_vehicles_store_validate_and_plan(client) -> None:
    made = client.post("/v1/vehicles", json=TINY)
    assert made.status_code == 201, made.text
    vid = made.json()["id"]
    assert made.headers["location"] == f"/v1/vehicles/{vid}"
    assert client.get(f"/v1/vehicles/{vid}").json()["profile"]["name"] == "tiny"
    assert [v["id"] for v in client.get("/v1/vehicles").json()["items"]] == [vid]
    bad = client.post("/v1/vehicles", json={**TINY, "payload": {"mass_kg": -1}})
    assert bad.status_code == 422
    assert bad.headers["content-type"].startswith("application/problem+json")
    assert bad.json()["field"] == "payload.mass_kg"
    assert client.get("/v1/vehicles/nope").status_code == 404

    map_id = client.post("/v1/maps", json=aisle_map()).json()["id"]
    start = dict(zip(("x", "y", "yaw"), START, strict=True))
    goal = dict(zip(("x", "y", "yaw"), GOAL, strict=True))
    body = {"start": start, "goal": goal, "options": {"max_speed_mps": 0.8, "k": 2}}
    seed = client.post(f"/v1/maps/{map_id}/plans", json=body)
    assert seed.status_code == 200 and seed.json()["status"] == "no_path"
    by_id = client.post(f"/v1/maps/{map_id}/plans", json={**body, "vehicle": vid})
    assert by_id.status_code == 200, by_id.text
    assert by_id.json()["status"] == "ok"
    check_rules(by_id.json()["path"], SWEPT, 0.8)
    # An inline profile of the same footprint, other limits: the same preparation.
    other = {**TINY, "name": "tiny-gentle", "limits": {**TINY["limits"], "traction_fraction": 0.6}}
    inline = client.post(f"/v1/maps/{map_id}/plans", json={**body, "vehicle": other})
    assert inline.status_code == 200, inline.text
    assert inline.json()["vehicle"]["name"] == "tiny-gentle"
    assert inline.json()["vehicle"]["limits"]["traction_fraction"] == 0.6
    st = client.app.state.service.store
    with st._sessions() as s:
        keys = s.scalars(select(PreparedRow.key).where(PreparedRow.map_id == map_id)).all()
    assert len(keys) == 2  # the seed's footprint and tiny's, shared by both tiny profiles
    _check_vda5050(client, by_id.json())
    missing = client.post(f"/v1/maps/{map_id}/plans", json={**body, "vehicle": "nope"})
    assert missing.status_code == 404
    wrong = client.post(f"/v1/maps/{map_id}/plans", json={**body, "vehicle": {"limits": 3}})
    assert wrong.status_code == 422 and wrong.json()["field"] == "vehicle.limits"


def _check_vda5050(client, plan: dict) -> None:
    """Edges whose stretch of path has a footprint in the zone carry maxSpeed <= its limit;
    the degree option is honoured."""
    import numpy as np
    import shapely

    from tests.site_rules_map import ZONE, ZONE_LIMIT_MPS

    order = client.get(f"/v1/plans/{plan['id']}/vda5050").json()
    ends = np.cumsum([e["length"] for e in order["edges"]])
    starts = ends - [e["length"] for e in order["edges"]]
    s = np.array([p["s"] for p in plan["path"]])
    near = np.array([shapely.Point(p["x"], p["y"]).distance(ZONE) <= SWEPT for p in plan["path"]])
    in_zone = 0
    for edge, a, b in zip(order["edges"], starts, ends, strict=True):
        assert edge["maxSpeed"] <= 0.8 * 1.001
        if np.any(near & (s >= a - 1e-6) & (s <= b + 1e-6)):
            in_zone += 1
            assert edge["maxSpeed"] <= ZONE_LIMIT_MPS, edge
    assert in_zone >= 1
    for degree in (3, 5):
        cubic = client.get(f"/v1/plans/{plan['id']}/vda5050?degree={degree}").json()
        got = {e["trajectory"]["degree"] for e in cubic["edges"]}
        assert max(got) <= degree and degree in got, got


def _ros_files(tmp: Path, name: str, pixels, mode: str = "trinary", **thresh) -> Path:
    from PIL import Image

    Image.fromarray(pixels.astype("uint8"), mode="L").save(tmp / f"{name}.pgm")
    doc = {
        "image": f"{name}.pgm",
        "resolution": 0.05,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": thresh.get("occupied_thresh", 0.65),
        "free_thresh": thresh.get("free_thresh", 0.196),
        "mode": mode,
    }
    (tmp / f"{name}.yaml").write_text(yaml.safe_dump(doc))
    return tmp / f"{name}.yaml"


def test_cli_plans_beside_nav2_masks(site, tmp_path) -> None:
    import numpy as np

    _, v = site
    h, w = 60, 160  # 3 m × 8 m at 5 cm; row 0 is the top (y = 3 m)
    floor = np.full((h, w), 254)
    floor[20:40, 20:140] = 0  # the rack: x ∈ [1, 7], y ∈ [1, 2]
    ros = _ros_files(tmp_path, "site", floor)
    keep = np.full((h, w), 254)
    keep[20:40, 0:20] = 0  # the left end aisle, x ∈ [0, 1], y ∈ [1, 2]
    speed = np.full((h, w), 255)
    # p = 1 − 179/255 = 0.298 → scale value round(29.8) = 30 (free 0, occupied 1).
    speed[40:60, 60:100] = 179  # the zone x ∈ [3, 5], y ∈ [0, 1]
    keep_yaml = _ros_files(tmp_path, "keepout", keep)
    speed_yaml = _ros_files(
        tmp_path, "speed", speed, mode="scale", occupied_thresh=1.0, free_thresh=0.0
    )
    params = tmp_path / "speed_params.yaml"
    params.write_text(
        yaml.safe_dump(
            {"costmap_filter_info_server": {"ros__parameters": {"type": 2, "base": 0.0,
                                                                "multiplier": 0.01}}}
        )
    )  # fmt: skip
    out = runner.invoke(
        app,
        ["plan", str(ros), "--start", _pose(START), "--goal", _pose(GOAL), "--json"]
        + ["--vehicle", str(v), "--max-speed", "0.8", "--no-cache"]
        + ["--keepout-mask", str(keep_yaml), "--speed-mask", str(speed_yaml)]
        + ["--speed-filter", str(params)],
    )
    assert out.exit_code == 0, out.output
    plan = json.loads(out.stdout)
    assert plan["status"] == "ok"
    # type 2: 0.01 m/s per value: value 30 → 0.3 m/s, the own-JSON site's limit.
    check_rules(plan["path"], SWEPT, 0.8)


def test_http_batch_plans_for_its_vehicle(client) -> None:
    from tests.api.test_batches import results_by_seq, wait_done

    map_id = client.post("/v1/maps", json=aisle_map()).json()["id"]
    start = dict(zip(("x", "y", "yaw"), START, strict=True))
    goal = dict(zip(("x", "y", "yaw"), GOAL, strict=True))
    body = {
        "maps": [map_id],
        "queries": [{"start": start, "goal": goal}],
        "options": {"k": 1, "max_speed_mps": 0.8},
    }
    seed = client.post("/v1/batches", json=body)
    small = client.post("/v1/batches", json={**body, "vehicle": TINY})
    assert seed.status_code == 202 and small.status_code == 202, small.text
    bad = client.post("/v1/batches", json={**body, "vehicle": {"payload": {"mass_kg": 0}}})
    assert bad.status_code == 422 and bad.json()["field"] == "vehicle.payload.mass_kg"
    assert wait_done(client, seed.json()["id"])["status"] == "done"
    assert wait_done(client, small.json()["id"])["status"] == "done"
    assert results_by_seq(client, seed.json()["id"])[0]["result"]["status"] == "no_path"
    result = results_by_seq(client, small.json()["id"])[0]["result"]
    assert result["status"] == "ok" and result["vehicle"]["name"] == "tiny"
    check_rules(result["path"], SWEPT, 0.8)
