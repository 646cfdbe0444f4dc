"""API hygiene: NDJSON paging, one id per map content, the plan listing, rounded map geometry,
offline ``/docs`` and ``/redoc``, and HEAD wherever GET answers."""

from __future__ import annotations

import json
import re
import time

import pytest

from tests.api.conftest import square_map

NDJSON = "application/x-ndjson"
PILLAR = {"x": 10, "y": 10, "yaw": 0}  # inside the square map's pillar: an instant invalid query


def _wait(client, batch_id: str, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if client.get(f"/v1/batches/{batch_id}").json()["status"] in ("done", "failed"):
            return
        time.sleep(0.05)
    raise AssertionError("batch did not finish")


def test_ndjson_stream_honours_offset_limit_and_after(client):
    hall = client.post("/v1/maps", json=square_map()).json()["id"]
    queries = [{"start": PILLAR, "goal": {"x": 3 + i, "y": 3, "yaw": 0}} for i in range(5)]
    batch_id = client.post("/v1/batches", json={"maps": [hall], "queries": queries}).json()["id"]
    _wait(client, batch_id)
    url = f"/v1/batches/{batch_id}/results"

    def seqs(params: dict) -> list[int]:
        r = client.get(url, params=params, headers={"Accept": NDJSON})
        assert r.headers["content-type"].startswith(NDJSON)
        return [json.loads(line)["seq"] for line in r.text.splitlines() if line]

    assert seqs({}) == [0, 1, 2, 3, 4]  # no limit given: the whole stream
    assert seqs({"offset": 1, "limit": 2}) == [1, 2]
    assert seqs({"offset": 4, "limit": 10}) == [4]
    assert seqs({"after": 2}) == [3, 4]
    # the same window as the JSON page
    page = client.get(url, params={"offset": 1, "limit": 2}).json()
    assert [i["seq"] for i in page["items"]] == [1, 2]


def test_identical_map_content_returns_the_existing_id(client):
    first = client.post("/v1/maps", json=square_map())
    assert first.status_code == 201
    again = client.post("/v1/maps", json=square_map())
    assert again.status_code == 200
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["location"] == f"/v1/maps/{first.json()['id']}"
    assert client.get("/v1/maps").json()["total"] == 1
    other = client.post("/v1/maps", json=square_map(side_m=21.0))
    assert other.status_code == 201 and other.json()["id"] != first.json()["id"]
    assert client.get("/v1/maps").json()["total"] == 2


def test_plans_are_listed_with_paging_and_filters(client):
    a = client.post("/v1/maps", json=square_map()).json()["id"]
    b = client.post("/v1/maps", json=square_map(side_m=21.0)).json()["id"]
    query = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 16, "y": 3, "yaw": 0}}
    made = []
    for map_id, options in ((a, {"k": 1}), (a, {"k": 1, "f_safe_n": 900.0}), (b, {"k": 1})):
        r = client.post(f"/v1/maps/{map_id}/plans", json={**query, "options": options})
        assert r.status_code == 200, r.text
        made.append((r.json()["id"], map_id, r.json()["status"]))
    assert [m[2] for m in made] == ["ok", "no_safe_speed", "ok"]
    listing = client.get("/v1/plans").json()
    assert [p["id"] for p in listing["items"]] == [m[0] for m in made]
    assert listing["total"] == 3 and listing["next_offset"] is None
    assert listing["items"][0]["duration_s"] > 0
    page = client.get("/v1/plans", params={"limit": 2}).json()
    assert len(page["items"]) == 2 and page["next_offset"] == 2 and page["total"] == 3
    rest = client.get("/v1/plans", params={"offset": 2}).json()
    assert [p["id"] for p in rest["items"]] == [made[2][0]]
    of_a = client.get("/v1/plans", params={"map": a}).json()
    assert {p["id"] for p in of_a["items"]} == {made[0][0], made[1][0]} and of_a["total"] == 2
    ok_a = client.get("/v1/plans", params={"map": a, "status": "ok"}).json()
    assert [p["id"] for p in ok_a["items"]] == [made[0][0]]
    assert client.get("/v1/plans", params={"status": "no_path"}).json()["total"] == 0
    assert client.get("/v1/plans", params={"limit": 0}).status_code == 422


def test_map_geometry_is_rounded_to_a_millimetre(client):
    noisy = square_map()
    ring = noisy["features"][0]["geometry"]["coordinates"][0]
    ring[1] = [0.1 + 0.2 + 19.7, 0.0]  # 20.000000000000004 in doubles
    ring[2] = [20.0, 20.0 + 1.23456789e-7]
    r = client.post("/v1/maps", json=noisy)
    info = client.get(f"/v1/maps/{r.json()['id']}").json()
    coords = []
    for f in info["map"]["features"]:
        text = json.dumps(f["geometry"]["coordinates"])
        coords.extend(re.findall(r"-?\d+\.\d+", text))
    assert coords and all(len(c.split(".")[1]) <= 3 for c in coords)
    assert [20.0, 0.0] in info["map"]["features"][0]["geometry"]["coordinates"][0]
    # the exact geometry, for a round trip, has its own endpoint
    from planner.maps import map_content_hash, map_from_dict

    exact = client.get(f"/v1/maps/{r.json()['id']}/geojson")
    assert exact.headers["content-type"].startswith("application/geo+json")
    assert map_content_hash(map_from_dict(exact.json())) == info["content_hash"]
    assert any(
        len(c.split(".")[1]) > 3 for c in re.findall(r"-?\d+\.\d+", json.dumps(exact.json()))
    )
    bare = client.get(f"/v1/maps/{r.json()['id']}", params={"geometry": "false"}).json()
    assert bare["map"] is None and bare["bounds_m"] == info["bounds_m"]


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_their_assets_from_the_service(client, page):
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    refs = re.findall(r"""(?:src|href)=["']([^"']+)["']""", r.text)
    refs += re.findall(r"""url: ?["']([^"']+)["']""", r.text)
    assert refs
    for ref in refs:
        assert not re.match(r"^(https?:)?//", ref), f"{page} loads {ref} from outside"
    assets = [ref for ref in refs if ref.endswith((".js", ".css"))]
    assert assets
    for ref in assets:
        a = client.get(ref)
        assert a.status_code == 200, ref
        assert len(a.content) > 50_000  # the real distribution files, not a stub
    assert client.get("/docs-assets/../pyproject.toml").status_code == 404
    assert client.get("/docs-assets/core.py").status_code == 404


def test_head_answers_wherever_get_does(client):
    map_id = client.post("/v1/maps", json=square_map()).json()["id"]
    for path in ("/", "/livez", "/openapi.json", "/docs", "/v1/maps", f"/v1/maps/{map_id}"):
        get = client.get(path)
        head = client.head(path)
        assert head.status_code == get.status_code == 200, path
        assert head.content == b""
        assert head.headers["content-type"] == get.headers["content-type"]
        assert int(head.headers["content-length"]) == len(get.content)
    assert client.head("/v1/maps/nope").status_code == 404
    assert client.head("/v1/plans/nope").status_code == 404
