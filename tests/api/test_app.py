"""The HTTP service: every endpoint, problem+json for every error, API key, body limit."""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

import pytest
from fastapi import APIRouter
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from api.answers import KeptText
from api.problems import PROBLEM_MEDIA_TYPE
from tests.api.conftest import make_client, square_map


def assert_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)
    body = r.json()
    assert body["status"] == status
    assert body["title"]
    assert "Traceback" not in r.text
    return body


# ---- probes, metrics, framework errors ----------------------------------------------------


def test_probes_and_metrics(client) -> None:
    assert client.get("/livez").json()["status"] == "ok"
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["checks"]["database"] == "ok"
    client.get("/v1/maps/unknown")
    text = client.get("/metrics").text
    # The instrumentator counted the request just made, by handler template.
    assert "http_requests_total" in text
    assert 'handler="/v1/maps/{map_id}"' in text


def test_framework_errors_are_problems(client) -> None:
    body = assert_problem(client.get("/no/such/route"), 404)
    assert body["instance"] == "/no/such/route"
    assert_problem(client.put("/livez"), 405)
    body = assert_problem(client.post("/v1/batches", json={"maps": "not-a-list"}), 422)
    assert body["errors"][0]["loc"][:2] == ["body", "maps"]
    assert_problem(client.post("/v1/batches", content=b"{not json", headers=_json), 422)


_json = {"content-type": "application/json"}


def test_unexpected_error_hides_details(tmp_path: Path) -> None:
    c = make_client(tmp_path)
    boom = APIRouter()

    @boom.get("/boom")
    def _boom() -> None:
        raise RuntimeError("secret at /home/user/omniplan/api/secret.py line 3")

    c.app.include_router(boom)
    with c:
        body = assert_problem(c.get("/boom"), 500)
    assert "secret" not in str(body) and "/home" not in str(body)


# ---- maps ---------------------------------------------------------------------------------


def test_map_create_get_list_delete(client) -> None:
    r = client.post("/v1/maps", json=square_map(name="hall"))
    assert r.status_code == 201, r.text
    map_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/maps/{map_id}"
    info = client.get(f"/v1/maps/{map_id}").json()
    assert info["name"] == "hall"
    assert info["bounds_m"] == [0.0, 0.0, 20.0, 20.0]
    assert info["n_obstacles"] == 1
    roles = sorted(f["properties"]["role"] for f in info["map"]["features"])
    assert roles == ["boundary", "obstacle"]
    # The GeoJSON we serve is itself an acceptable upload, with the same content hash: the same
    # content is the same map (200 with its id, no second copy).
    again = client.post("/v1/maps", json=info["map"])
    assert again.status_code == 200
    assert again.json()["content_hash"] == info["content_hash"] and again.json()["id"] == map_id
    other = client.post("/v1/maps", json=square_map(side_m=22.0, name="hall")).json()
    listing = client.get("/v1/maps").json()
    assert listing["total"] == 2 and {m["id"] for m in listing["items"]} == {map_id, other["id"]}
    # Listings carry the summary, not the geometry.
    assert all("map" not in m for m in listing["items"])
    assert listing["items"][0]["bounds_m"] == [0.0, 0.0, 20.0, 20.0]
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204
    assert_problem(client.get(f"/v1/maps/{map_id}"), 404)
    assert_problem(client.delete(f"/v1/maps/{map_id}"), 404)


def test_map_upload_own_json_as_multipart(client) -> None:
    import json

    r = client.post(
        "/v1/maps",
        files={"file": ("hall.geojson", json.dumps(square_map()).encode(), "application/json")},
        data={"name": "uploaded"},
    )
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "uploaded"


@pytest.mark.parametrize(
    "body",
    [
        {"type": "FeatureCollection", "features": []},
        {"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": None}]},
        {"boundary": [[0, 0], [1, 1], [1, 0], [0, 1]]},  # self-intersecting bow tie
        {"boundary": [[0, 0], [10, 0], [10, float("nan")]]},
        [1, 2, 3],
        "just a string",
    ],
)
def test_bad_maps_are_422(client, body) -> None:
    import json

    raw = json.dumps(body).encode()  # NaN is written as the bare token NaN
    body = assert_problem(client.post("/v1/maps", content=raw, headers=_json), 422)
    assert body["detail"]


def test_map_upload_wrong_media_and_files(client) -> None:
    assert_problem(
        client.post("/v1/maps", content=b"x", headers={"content-type": "text/plain"}), 415
    )
    assert_problem(client.post("/v1/maps", content=b"", headers=_json), 422)
    # A file name with traversal and an unsupported suffix is refused by its suffix alone.
    body = assert_problem(
        client.post("/v1/maps", files={"file": ("../../etc/passwd", b"root:x:0:0")}), 422
    )
    assert "unsupported type" in body["detail"]
    assert_problem(client.post("/v1/maps", files={"other": ("a.json", b"{}")}), 422)
    # ROS YAML that tries to build a Python object is refused by safe loading.
    evil = b"image: !!python/object/apply:os.system ['true']\nresolution: 0.05\n"
    body = assert_problem(
        client.post("/v1/maps", files={"yaml": ("m.yaml", evil), "image": ("m.pgm", b"P5")}), 422
    )
    assert "YAML" in body["detail"]


# ---- limits and API key -------------------------------------------------------------------


def test_body_limit_413(tmp_path: Path) -> None:
    with make_client(tmp_path, max_body_bytes=2000) as c:
        big = square_map()
        big["properties"]["name"] = "x" * 5000
        body = assert_problem(c.post("/v1/maps", json=big), 413)
        assert "2000 bytes" in body["detail"]
        # Chunked upload without Content-Length is counted as it streams.
        chunks = (b"x" * 1000 for _ in range(5))
        assert_problem(c.post("/v1/maps", content=chunks, headers=_json), 413)
        assert c.post("/v1/maps", json=square_map()).status_code == 201


def test_api_key_guards_mutations(tmp_path: Path) -> None:
    with make_client(tmp_path, api_key="s3cret") as c:
        r = c.post("/v1/maps", json=square_map())
        assert_problem(r, 401)
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert_problem(c.post("/v1/maps", json=square_map(), headers={"X-API-Key": "nope"}), 401)
        r = c.post("/v1/maps", json=square_map(), headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 201
        map_id = r.json()["id"]
        assert_problem(c.delete(f"/v1/maps/{map_id}"), 401)
        # Reads stay open by default; probes always.
        assert c.get(f"/v1/maps/{map_id}").status_code == 200
        assert c.get("/livez").status_code == 200
        assert c.delete(f"/v1/maps/{map_id}", headers={"X-API-Key": "s3cret"}).status_code == 204
    with make_client(tmp_path, api_key="s3cret", read_open=False) as c:
        assert_problem(c.get("/v1/maps"), 401)
        assert c.get("/v1/maps", headers={"X-API-Key": "s3cret"}).status_code == 200
        assert c.get("/readyz").status_code == 200


# ---- OpenAPI ------------------------------------------------------------------------------


def test_openapi_declares_every_response(client) -> None:
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for path in (
        "/livez",
        "/readyz",
        "/metrics",
        "/v1/maps",
        "/v1/maps/{map_id}",
        "/v1/maps/{map_id}/territory",
        "/v1/maps/{map_id}/graph",
        "/v1/maps/{map_id}/plans",
        "/v1/plans/{plan_id}",
        "/v1/batches",
        "/v1/batches/{batch_id}",
        "/v1/batches/{batch_id}/results",
    ):
        assert path in paths, path
    for path, ops in paths.items():
        for method, op in ops.items():
            codes = set(op["responses"])
            assert "500" in codes, (method, path)
            if method in ("post", "delete"):
                assert {"401", "413"} <= codes, (method, path)
    assert "multipart/form-data" in paths["/v1/maps"]["post"]["requestBody"]["content"]
    assert "Problem" in spec["components"]["schemas"]


#: The operations that reach a pool's queue (plans, map parsing, plots, route graphs, batch
#: qualification), a map's preparation or the service process's share: they, and only they, can
#: answer 429 client-busy and 503 busy.
BUSY_OPERATIONS = {
    ("post", "/v1/maps"),
    ("get", "/v1/maps/{map_id}/territory"),
    ("get", "/v1/maps/{map_id}/graph"),
    ("post", "/v1/maps/{map_id}/plans"),
    ("get", "/v1/maps/{map_id}/lif"),
    ("get", "/v1/maps/{map_id}/nav2-route"),
    ("get", "/v1/plans/{plan_id}/plot.png"),
    ("post", "/v1/batches"),
}


def test_openapi_declares_429_where_a_client_can_be_busy_and_nowhere_else(client) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    declaring = {
        (method, path): set(op["responses"]) & {"429", "503"}
        for path, ops in paths.items()
        for method, op in ops.items()
    }
    assert {op for op, codes in declaring.items() if "429" in codes} == BUSY_OPERATIONS
    assert {op for op, codes in declaring.items() if "503" in codes} == BUSY_OPERATIONS | {
        ("get", "/readyz")  # not ready: its own body, never 429
    }


# ---- territory, graph, plans (the real planner) -------------------------------------------

START = {"x": 3.0, "y": 3.0, "yaw": 0.0}
GOAL = {"x": 17.0, "y": 17.0, "yaw": 1.0}


def two_rooms() -> dict:
    """Two 12 m × 12 m rooms side by side, separated by a full-height wall."""
    m = square_map()
    m["features"] = [
        {
            "type": "Feature",
            "properties": {"role": "boundary"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[0, 0], [26, 0], [26, 12], [0, 12], [0, 0]]],
            },
        },
        {
            "type": "Feature",
            "properties": {"role": "obstacle"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[12, 0], [14, 0], [14, 12], [12, 12], [12, 0]]],
            },
        },
    ]
    return m


@pytest.fixture
def hall(client) -> str:
    return client.post("/v1/maps", json=square_map()).json()["id"]


def test_territory_and_graph_geojson(client, hall) -> None:
    import shapely.geometry

    terr = client.get(f"/v1/maps/{hall}/territory")
    assert terr.status_code == 200
    body = terr.json()
    geom = next(
        shapely.geometry.shape(f["geometry"])
        for f in body["features"]
        if f["properties"]["role"] == "territory"
    )
    # Independent bound: the mass centre keeps at least the circumradius R from every wall and
    # the pillar, so the territory lies inside the hall shrunk by R, minus the grown pillar.
    from dynamics import Vehicle

    r = Vehicle().circumradius_m
    hall_poly = shapely.geometry.box(0, 0, 20, 20)
    pillar = shapely.geometry.box(9, 9, 11, 11)
    allowed = hall_poly.buffer(-r).difference(pillar.buffer(r))
    assert geom.difference(allowed.buffer(1e-6)).area < 1e-6
    assert geom.area > 0.5 * allowed.area
    assert body["properties"]["area_m2"] == pytest.approx(geom.area, rel=1e-6)
    graph = client.get(f"/v1/maps/{hall}/graph").json()
    edges = [f for f in graph["features"] if f["properties"]["role"] == "skeleton_edge"]
    assert edges
    # The skeleton runs inside the territory, around the pillar.
    for f in edges:
        line = shapely.geometry.shape(f["geometry"])
        assert geom.buffer(1e-3).covers(line)
    assert_problem(client.get("/v1/maps/nope/territory"), 404)
    assert_problem(client.get("/v1/maps/nope/graph"), 404)


def test_a_kept_geojson_answer_is_its_whole_text_alone(client, hall, monkeypatch) -> None:
    """The service keeps a territory or graph answer as its JSON text and nothing else, so the
    budget counts all it keeps (review finding: it kept the parsed document beside the text,
    ~5x it in memory), and the text is the whole document: a top-level member named
    ``compute_time_s`` is sent too (it was dropped, as a kept plan result's own time is)."""
    svc = client.app.state.service
    real = svc.store.get_prepared

    def get_prepared(key: str, geojson=True):
        row = real(key, geojson)
        if row is not None and geojson == "territory":
            row.territory_geojson = {**row.territory_geojson, "compute_time_s": 1.25}
        return row

    monkeypatch.setattr(svc.store, "get_prepared", get_prepared)
    url = f"/v1/maps/{hall}/territory"
    first, again = client.get(url), client.get(url)
    assert first.status_code == again.status_code == 200
    body = first.json()
    assert body["type"] == "FeatureCollection" and body["compute_time_s"] == 1.25
    assert again.content == first.content
    kept = svc.geojson.get(first.headers["etag"])
    assert type(kept) is KeptText and kept.text.encode() == first.content  # no parsed document
    assert len(svc.geojson) == 1 and svc.geojson.bytes == len(first.content)


def test_territory_and_graph_revalidate_with_their_etag(client, hall) -> None:
    """A prepared map's GeoJSON carries an ETag; If-None-Match naming it (alone, weak, in a
    list, or ``*``) answers 304 without a body, anything else the same full document."""
    for column in ("territory", "graph"):
        url = f"/v1/maps/{hall}/{column}"
        first, again = client.get(url), client.get(url)
        assert first.status_code == again.status_code == 200
        etag = first.headers["etag"]
        assert etag.startswith('"') and etag.endswith('"') and again.headers["etag"] == etag
        assert again.content == first.content  # the kept text is the document first sent
        assert first.json()["type"] == "FeatureCollection"
        for named in (etag, f"W/{etag}", f'"other", {etag}', f' W/"x" ,{etag} ', "*"):
            r = client.get(url, headers={"If-None-Match": named})
            assert r.status_code == 304, named
            assert r.content == b"" and r.headers["etag"] == etag
        for other in ('"other"', etag[:-2] + '"', "W/", ",", etag.strip('"')):
            r = client.get(url, headers={"If-None-Match": other})
            assert r.status_code == 200, other
            assert r.content == first.content
    territory = client.get(f"/v1/maps/{hall}/territory").headers["etag"]
    assert client.get(f"/v1/maps/{hall}/graph").headers["etag"] != territory
    assert client.head(f"/v1/maps/{hall}/territory").headers["etag"] == territory


_tag_text = st.text(
    st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters='",'), max_size=12
)
_tags = st.builds(lambda weak, t: f'{"W/" if weak else ""}"{t}"', st.booleans(), _tag_text)


@settings(max_examples=60, deadline=None)
@given(
    others=st.lists(_tags, max_size=4),
    at=st.integers(min_value=0, max_value=4),
    spaces=st.sampled_from(["", " ", "  "]),
    weak=st.booleans(),
)
def test_etag_matches_names_the_tag_in_any_list(others, at, spaces, weak) -> None:
    """Independent truth: the header is built from a list of tags; it names ``"k.territory"``
    exactly when the list holds it (weak or strong), whatever the other tags and spacing."""
    from api.deps import etag_matches

    ours = '"k.territory"'
    others = [t for t in others if t.removeprefix("W/") != ours]
    sep = f"{spaces},{spaces}"
    assert not etag_matches(sep.join(others), ours)
    listed = [*others]
    listed.insert(min(at, len(listed)), f"W/{ours}" if weak else ours)
    assert etag_matches(spaces + sep.join(listed) + spaces, ours)


# The fixtures are only read (the map's prepared GeoJSON), so sharing them across examples is safe.
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    noise=st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40),
    tag_at=st.sampled_from([None, "start", "end"]),
    weak=st.booleans(),
)
def test_any_if_none_match_is_answered_not_a_5xx(client, hall, noise, tag_at, weak) -> None:
    """Whatever a client sends as If-None-Match, with or without the map's real tag among
    noise: 200 with the document or 304, never a 5xx; 304 exactly when the header names the
    tag (``etag_matches``, checked against built tag lists above)."""
    from api.deps import etag_matches

    etag = client.get(f"/v1/maps/{hall}/territory").headers["etag"]
    tag = f"W/{etag}" if weak else etag
    header = {None: noise, "start": f"{tag}, {noise}", "end": f"{noise}, {tag}"}[tag_at]
    r = client.get(f"/v1/maps/{hall}/territory", headers={"If-None-Match": header})
    assert r.status_code in (200, 304), r.text
    assert r.headers["etag"] == etag
    assert (r.status_code == 304) == etag_matches(header, etag)
    if tag_at is not None and "," not in noise and '"' not in noise:
        assert r.status_code == 304  # the tag beside one plain list member


def test_plan_ok_stored_and_readable(client, hall) -> None:
    r = client.post(f"/v1/maps/{hall}/plans", json={"start": START, "goal": GOAL})
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["status"] == "ok"
    assert r.headers["location"] == f"/v1/plans/{plan['id']}"
    assert plan["map_id"] == hall
    # The path starts and ends at the query's poses and never goes faster than the straight line
    # allows: duration ≥ straight distance / top speed.
    path = plan["path"]
    assert (path[0]["x"], path[0]["y"]) == pytest.approx((3.0, 3.0), abs=1e-3)
    assert (path[-1]["x"], path[-1]["y"]) == pytest.approx((17.0, 17.0), abs=1e-3)
    assert plan["length_m"] >= math.dist((3, 3), (17, 17)) - 1e-6
    assert plan["min_vertical_force_n"] >= plan["f_safe_n"]
    again = client.get(f"/v1/plans/{plan['id']}")
    assert again.json() == plan
    assert_problem(client.get("/v1/plans/unknown"), 404)
    # Deleting the map deletes its plans.
    client.delete(f"/v1/maps/{hall}")
    assert_problem(client.get(f"/v1/plans/{plan['id']}"), 404)


def test_plan_no_path_is_200(client) -> None:
    rooms = client.post("/v1/maps", json=two_rooms()).json()["id"]
    r = client.post(
        f"/v1/maps/{rooms}/plans",
        json={"start": {"x": 6, "y": 6, "yaw": 0}, "goal": {"x": 20, "y": 6, "yaw": 0}},
    )
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "no_path" and r.json()["id"]


@pytest.mark.parametrize(
    "body, reason",
    [
        ({"start": {"x": 10, "y": 10, "yaw": 0}, "goal": GOAL}, "in_obstacle"),
        ({"start": START, "goal": {"x": 19.8, "y": 10, "yaw": 0}}, None),
        ({"start": {"x": -50, "y": 3, "yaw": 0}, "goal": GOAL}, "outside_map"),
    ],
)
def test_plan_invalid_query_says_why(client, hall, body, reason) -> None:
    problem = assert_problem(client.post(f"/v1/maps/{hall}/plans", json=body), 422)
    assert problem["detail"]
    if reason is not None:
        assert problem["reason"] == reason
    assert problem["nearest_valid"] is None or len(problem["nearest_valid"]) == 2


@pytest.mark.parametrize(
    "raw",
    [
        '{"start": {"x": NaN, "y": 3}, "goal": {"x": 17, "y": 17}}',
        '{"start": {"x": 3, "y": 3}, "goal": {"x": Infinity, "y": 17}}',
        '{"start": {"x": 3, "y": 3}}',
        '{"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": {"k": 0}}',
        '{"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": {"warp": 9}}',
        '{"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": {"vehicle": 1}}',
        '{"start": {"x": 3, "y": 3, "z": 1}, "goal": {"x": 17, "y": 17}}',
        '{"start": {"x": "3", "y": 3}, "goal": {"x": 17, "y": 17}, "extra": 1}',
    ],
)
def test_plan_bad_bodies_are_422(client, hall, raw) -> None:
    assert_problem(
        client.post(f"/v1/maps/{hall}/plans", content=raw, headers=_json),
        422,
    )


def test_plan_on_unknown_map_is_404(client) -> None:
    assert_problem(client.post("/v1/maps/nope/plans", json={"start": START, "goal": GOAL}), 404)


def test_plan_deadline_gives_504(tmp_path: Path) -> None:
    with make_client(tmp_path) as c:
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        assert c.get(f"/v1/maps/{hall}/territory").status_code == 200  # prepared and cached
        # Verification alone takes far more than 50 ms: the plan itself misses the deadline.
        c.app.state.service.settings.plan_deadline_s = 0.05
        body = assert_problem(
            c.post(f"/v1/maps/{hall}/plans", json={"start": START, "goal": GOAL}), 504
        )
        assert "deadline" in body["detail"]


# ---- uploads of real third-party maps -----------------------------------------------------


def test_ros_upload_matches_the_loader(client, shared_dir: Path) -> None:
    from planner.maps import load_map, map_content_hash

    ros = shared_dir / "maps" / "ros" / "turtlebot3"
    r = client.post(
        "/v1/maps",
        files={
            "yaml": ("map.yaml", (ros / "map.yaml").read_bytes()),
            "image": ("map.pgm", (ros / "map.pgm").read_bytes()),
        },
    )
    assert r.status_code == 201, r.text
    # Same content as loading the files in place: the upload path changes nothing.
    assert r.json()["content_hash"] == map_content_hash(load_map(ros / "map.yaml"))
    info = client.get(f"/v1/maps/{r.json()['id']}").json()
    assert info["source_format"] == "ros"
    # 384 px × 0.05 m from origin (−10, −10): the boundary lies within [−10, 9.2]².
    x0, y0, x1, y1 = info["bounds_m"]
    assert x0 >= -10 - 1e-9 and y0 >= -10 - 1e-9 and x1 <= 9.2 + 1e-9 and y1 <= 9.2 + 1e-9


def test_movingai_upload_matches_the_loader(client, shared_dir: Path) -> None:
    from planner.maps import load_map, map_content_hash

    path = shared_dir / "maps" / "movingai" / "warehouse-10-20-10-2-1.map"
    r = client.post(
        "/v1/maps", files={"file": (path.name, path.read_bytes())}, data={"cell_size_m": "3"}
    )
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "warehouse-10-20-10-2-1"
    assert r.json()["content_hash"] == map_content_hash(load_map(path, cell_size_m=3.0))
    info = client.get(f"/v1/maps/{r.json()['id']}").json()
    assert info["bounds_m"] == pytest.approx([0.0, 0.0, 161 * 3.0, 63 * 3.0])
    # Without a cell size the upload is refused with the reason.
    body = assert_problem(client.post("/v1/maps", files={"file": ("w.map", b"x")}), 422)
    assert "cell_size_m" in body["detail"]


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_safe_stem_never_escapes(name: str) -> None:
    from api.worker import safe_stem

    stem = safe_stem(name)
    assert re.fullmatch(r"[A-Za-z0-9_.\-]{1,100}", stem)
    assert not stem.startswith(".")
    # Joined under a directory, the stem can never name anything outside it.
    base = Path("/srv/uploads")
    assert (base / (stem + ".map")).resolve().parent == base


def test_traversal_in_upload_name_is_neutralised(client) -> None:
    import json

    r = client.post(
        "/v1/maps",
        files={"file": ("../../../etc/evil.geojson", json.dumps(square_map()).encode())},
    )
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "square"  # the GeoJSON's own name wins over the file's


def test_busy_process_answers_503(tmp_path: Path) -> None:
    release = threading.Event()
    with make_client(tmp_path, max_queued_plans=1) as c:
        svc = c.app.state.service
        # One computation of another client already holds the only place (queued + running).
        held = svc.plans.submit("other", release.wait, 60)
        try:
            r = c.post("/v1/maps", json=square_map())
            assert_problem(r, 503)
            assert int(r.headers["retry-after"]) >= 1
            assert "OMNIPLAN_MAX_QUEUED_PLANS" in r.json()["detail"]
        finally:
            release.set()
        held.result(timeout=30)
        assert c.post("/v1/maps", json=square_map()).status_code == 201


def _assert_client_busy(r) -> dict:
    """``r`` is a 429 client-busy naming the share setting, with a Retry-After; its body."""
    body = assert_problem(r, 429)
    assert body["type"].endswith("client-busy")
    assert int(r.headers["retry-after"]) >= 1
    assert "OMNIPLAN_CLIENT_MAX_SHARE" in body["detail"]
    return body


def test_a_client_over_its_share_waits_for_a_place_then_gets_429(tmp_path: Path) -> None:
    release = threading.Event()
    # 4 places, a client's share 2: 2 queued or running and 2 more waiting.
    with make_client(tmp_path, max_queued_plans=4, client_max_share=0.5) as c:
        svc = c.app.state.service
        me = "ip:testclient"  # the TestClient's peer address
        held = [svc.plans.submit(me, release.wait, 60) for _ in range(2)]
        answers: list = []
        # Two different maps: an upload of a map already stored is answered 200, not 201, so
        # the same map twice would make the second answer depend on which finished first.
        maps = [square_map(20.0), square_map(21.0)]
        waiting = [
            threading.Thread(target=lambda m=m: answers.append(c.post("/v1/maps", json=m)))
            for m in maps
        ]
        try:
            for t in waiting:
                t.start()
            deadline = time.monotonic() + 30
            while svc.plans.waiting < 2:  # both requests wait for a place, none refused
                assert time.monotonic() < deadline and not answers, answers
                time.sleep(0.01)
            r = c.post("/v1/maps", json=square_map())
            _assert_client_busy(r)
        finally:
            release.set()
        for t in waiting:
            t.join(60)
        assert [a.status_code for a in answers] == [201, 201]
        for f in held:
            f.result(timeout=30)


def test_a_repeated_query_is_answered_without_a_worker(client, hall, monkeypatch) -> None:
    from api import worker

    body = {"start": START, "goal": GOAL}
    first = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert first.status_code == 200, first.text
    calls: list = []
    real = worker.plan_task

    def counted(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(worker, "plan_task", counted)
    again = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert again.status_code == 200 and calls == []
    a, b = first.json(), again.json()
    assert a["id"] != b["id"] and again.headers["location"] == f"/v1/plans/{b['id']}"
    assert client.get(f"/v1/plans/{b['id']}").json() == b
    same = {"id", "map_id", "compute_time_s"}
    assert {k: v for k, v in a.items() if k not in same} == {
        k: v for k, v in b.items() if k not in same
    }
    # Other options are another query: planned by a worker (which kept it among the map's
    # stored plans, so the next one is answered here again).
    other = {**body, "options": {"k": 2}}
    assert client.post(f"/v1/maps/{hall}/plans", json=other).status_code == 200
    assert len(calls) == 1
    assert client.post(f"/v1/maps/{hall}/plans", json=other).status_code == 200
    assert len(calls) == 1


def test_a_client_flooding_stored_answers_gets_429_while_another_gets_its_answer(
    tmp_path: Path,
) -> None:
    """The service process answers repeated queries itself, outside the plan pool's share: its
    own fair share (api.answers.FairGate) keeps a flooding client from holding it."""
    # Plan places 2, a client's share 1: a client may hold 2 answers in the gate (1 made, 1
    # waiting); the gate makes 2 at once, at most 1 per client.
    with make_client(
        tmp_path, max_queued_plans=2, client_max_share=0.5, client_header="X-Client-Id"
    ) as c:
        svc = c.app.state.service
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        url = f"/v1/maps/{hall}/plans"
        hammer_q = {"start": START, "goal": GOAL}
        victim_q = {"start": GOAL, "goal": START}
        hammer, victim = {"X-Client-Id": "hammer"}, {"X-Client-Id": "victim"}
        for q, who in ((hammer_q, hammer), (victim_q, victim)):  # planned once, then stored
            assert c.post(url, json=q, headers=who).status_code == 200
        release, events = threading.Event(), []
        real_add = svc.store.add_plan

        def add_plan(map_id, request_json, result_json):  # the hammer's answers hang in it
            if request_json["start"] == hammer_q["start"]:
                events.append("hammer in")
                assert release.wait(60)
            return real_add(map_id, request_json, result_json)

        svc.store.add_plan = add_plan
        flood: list = []

        def hammer_post() -> None:
            flood.append(c.post(url, json=hammer_q, headers=hammer))

        threads = [threading.Thread(target=hammer_post) for _ in range(2)]
        try:
            for t in threads:
                t.start()
            deadline = time.monotonic() + 30
            while svc.answering.in_gate("h:hammer") < 2:  # one answer made, one waiting
                assert time.monotonic() < deadline and not flood, flood
                time.sleep(0.01)
            refused = [c.post(url, json=hammer_q, headers=hammer) for _ in range(3)]
            mine = c.post(url, json=victim_q, headers=victim)
            assert mine.status_code == 200, mine.text
            assert not flood and events == ["hammer in"]  # the victim did not wait for them
            for r in refused:
                assert "stored plans" in _assert_client_busy(r)["detail"]
        finally:
            release.set()
        for t in threads:
            t.join(60)
        assert [r.status_code for r in flood] == [200, 200]
        assert events == ["hammer in"] * 2
        assert svc.answering.in_gate("h:hammer") == 0 and svc.answering.refused == 3
        assert c.post(url, json=hammer_q, headers=hammer).status_code == 200


def test_a_query_answered_while_it_waited_for_the_preparation_is_answered(
    client, hall, monkeypatch
) -> None:
    """A request that found its map not yet prepared looks for a stored answer again once it is:
    the answer kept meanwhile is written and sent, and no worker plans it."""
    from api import worker
    from api.routes import plans

    body = {"start": START, "goal": GOAL}
    first = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert first.status_code == 200 and len(client.app.state.service.answers) == 1
    monkeypatch.setattr(plans, "prepared_now", lambda *args, **kwargs: None)  # "not yet"
    preps = client.app.state.service.preparations  # nor is its key known without the map
    monkeypatch.setattr(preps, "known_token", lambda *args, **kwargs: None)
    monkeypatch.setattr(worker, "plan_task", _forbid_plan)
    again = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert again.status_code == 200, again.text
    assert again.json()["id"] != first.json()["id"]
    assert {k: v for k, v in again.json().items() if k not in ("id", "compute_time_s")} == {
        k: v for k, v in first.json().items() if k not in ("id", "compute_time_s")
    }
    assert client.get(f"/v1/plans/{again.json()['id']}").json() == again.json()


def test_a_repeated_querys_look_up_reads_neither_the_map_json_nor_the_payload(
    client, hall, monkeypatch
) -> None:
    """A kept answer's key needs only the prepared map's cache token: the look-up reads the
    map without its JSON and no prepared record (reading them was most of its CPU)."""
    from api import worker

    body = {"start": START, "goal": GOAL}
    first = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert first.status_code == 200 and len(client.app.state.service.answers) == 1
    st, reads = client.app.state.service.store, []
    real_map, real_prepared = st.get_map, st.get_prepared

    def get_map(map_id, geometry=True):
        reads.append(("map", geometry))
        return real_map(map_id, geometry)

    def get_prepared(key, geojson=True):
        reads.append(("prepared", geojson))
        return real_prepared(key, geojson)

    monkeypatch.setattr(st, "get_map", get_map)
    monkeypatch.setattr(st, "get_prepared", get_prepared)
    monkeypatch.setattr(worker, "plan_task", _forbid_plan)
    again = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert again.status_code == 200, again.text
    assert reads == [("map", False)]
    assert client.get(f"/v1/plans/{again.json()['id']}").json() == again.json()
    assert {k: v for k, v in again.json().items() if k not in ("id", "compute_time_s")} == {
        k: v for k, v in first.json().items() if k not in ("id", "compute_time_s")
    }


def test_a_changed_or_deleted_map_is_not_answered_from_its_old_answer(
    client, hall, monkeypatch
) -> None:
    """The kept answer's key is the prepared map's cache token as stored now: a graph qualified
    meanwhile (here by another store on the same database, as another process would) is planned
    again by a worker, and a deleted map is a 404, not its old answer."""
    from api import worker
    from api.preparation import stored_key
    from api.store import Store, cache_token

    body = {"start": START, "goal": GOAL}
    assert client.post(f"/v1/maps/{hall}/plans", json=body).status_code == 200
    svc = client.app.state.service
    calls: list = []
    real = worker.plan_task

    def counted(*args, **kwargs):
        calls.append(args[0])  # the prepared map's cache token
        return real(*args, **kwargs)

    monkeypatch.setattr(worker, "plan_task", counted)
    assert client.post(f"/v1/maps/{hall}/plans", json=body).status_code == 200 and calls == []
    key = stored_key(svc.store.get_map(hall))
    other = Store(svc.store.engine.url.render_as_string(hide_password=False))
    try:
        payload = other.get_prepared(key, geojson=False).payload
        assert other.set_qualification(key, payload, {"version": 1, "batch_id": "b"})
    finally:
        other.close()
    token = cache_token(svc.store.get_prepared(key, geojson=False))
    assert token != key
    qualified = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert qualified.status_code == 200, qualified.text
    assert calls == [token]
    assert client.delete(f"/v1/maps/{hall}").status_code == 204
    gone = client.post(f"/v1/maps/{hall}/plans", json=body)
    assert gone.status_code == 404 and gone.json()["type"].endswith("map-not-found")
    assert calls == [token]


def test_a_map_deleted_while_its_plan_is_made_is_a_404_not_a_500(client, hall, monkeypatch) -> None:
    """The plan row for a map deleted after the request read it fails its foreign key: the
    answer is the 404 of a missing map (review finding: the IntegrityError was a 500), and
    nothing of the map is left."""
    store = client.app.state.service.store
    real = type(store).add_plan

    def deleted_first(self, map_id, *args, **kwargs):
        assert self.delete_map(map_id)
        return real(self, map_id, *args, **kwargs)

    monkeypatch.setattr(type(store), "add_plan", deleted_first)
    r = client.post(f"/v1/maps/{hall}/plans", json={"start": START, "goal": GOAL})
    assert r.status_code == 404, r.text
    assert r.json()["type"].endswith("map-not-found") and hall in r.json()["detail"]
    assert store.get_map(hall) is None and store.count_plans(map_id=hall) == 0


def _forbid_plan(*args, **kwargs):
    raise AssertionError("a stored answer needs no worker")


def test_a_fresh_plan_kept_to_answer_again_is_serialised_once(client, hall, monkeypatch) -> None:
    """Its JSON text is made once, to keep it among the stored answers, and that text is what
    the store writes (review finding: serialised again for the plan row)."""
    import json

    real, results = json.dumps, []

    def dumps(obj, *args, **kwargs):
        if isinstance(obj, dict) and "duration_s" in obj and "status" in obj:  # a plan result
            results.append(obj["status"])
        return real(obj, *args, **kwargs)

    monkeypatch.setattr(json, "dumps", dumps)
    r = client.post(f"/v1/maps/{hall}/plans", json={"start": START, "goal": GOAL})
    monkeypatch.undo()
    assert r.status_code == 200, r.text
    assert len(client.app.state.service.answers) == 1  # kept to answer it again
    assert results == ["ok"]
    assert client.get(f"/v1/plans/{r.json()['id']}").json() == r.json()


def test_a_finished_plan_is_written_while_its_clients_places_are_taken(
    tmp_path: Path, monkeypatch
) -> None:
    """A plan the client paid a worker for is stored and answered even when, as it returns,
    the client's places in the service process's share are all taken (review finding: its
    write went through the gate and got 429, the result thrown away)."""
    from api import worker

    # The gate makes 1 of a client's calls at once and holds 2 of them (1 made, 1 waiting).
    with make_client(
        tmp_path, max_queued_plans=2, client_max_share=0.5, client_header="X-Client-Id"
    ) as c:
        svc = c.app.state.service
        hall = c.post("/v1/maps", json=square_map()).json()["id"]
        url, who = f"/v1/maps/{hall}/plans", {"X-Client-Id": "fleet"}
        stored_q = {"start": START, "goal": GOAL}
        fresh_q = {"start": GOAL, "goal": START}
        assert c.post(url, json=stored_q, headers=who).status_code == 200  # now a stored answer
        planning, plan_release, answer_release = (threading.Event() for _ in range(3))
        real_plan, real_add = worker.plan_task, svc.store.add_plan

        def held_plan(*args, **kwargs):  # the fresh plan returns once the places are taken
            planning.set()
            assert plan_release.wait(60)
            return real_plan(*args, **kwargs)

        def add_plan(map_id, request_json, result_json):  # the stored answers hang in it
            if request_json["start"] == stored_q["start"]:
                assert answer_release.wait(60)
            return real_add(map_id, request_json, result_json)

        monkeypatch.setattr(worker, "plan_task", held_plan)
        svc.store.add_plan = add_plan
        replies: dict = {}
        fresh = threading.Thread(
            target=lambda: replies.update(fresh=c.post(url, json=fresh_q, headers=who))
        )
        answers = [
            threading.Thread(target=lambda: c.post(url, json=stored_q, headers=who))
            for _ in range(2)
        ]
        try:
            fresh.start()
            assert planning.wait(60)
            for t in answers:
                t.start()
            deadline = time.monotonic() + 30
            while svc.answering.in_gate("h:fleet") < 2:  # the client's places: all taken
                assert time.monotonic() < deadline
                time.sleep(0.01)
            plan_release.set()
            fresh.join(60)
            r = replies["fresh"]
            assert r.status_code == 200, r.text
            plan = r.json()
            assert plan["status"] == "ok" and plan["start"] == fresh_q["start"]
            kept = c.get(f"/v1/plans/{plan['id']}")
            assert kept.status_code == 200 and kept.json() == plan
            assert svc.answering.in_gate("h:fleet") == 2  # it took no place of theirs
        finally:  # every request ends before the client closes, also when an assert failed
            plan_release.set()
            answer_release.set()
            for t in [fresh, *answers]:
                t.join(60)


def test_a_plan_not_among_the_stored_ones_is_not_kept(client, hall, monkeypatch) -> None:
    from api import worker

    real = worker.plan_task
    calls: list = []

    def cut_short(*args, **kwargs):  # as if its budget cut it short: not a stored plan
        calls.append(args)
        reply = real(*args, **kwargs)
        return worker.PlanReply(reply.outcome, reply.prepared, stored=False)

    monkeypatch.setattr(worker, "plan_task", cut_short)
    body = {"start": START, "goal": GOAL}
    for _ in range(2):
        assert client.post(f"/v1/maps/{hall}/plans", json=body).status_code == 200
    assert len(calls) == 2


@pytest.mark.slow
def test_dead_plan_worker_is_replaced(tmp_path: Path) -> None:
    import os
    import signal

    with make_client(tmp_path, workers=1) as c:
        assert c.post("/v1/maps", json=square_map()).status_code == 201
        pool = c.app.state.service.plan_executor
        for pid in list(pool._processes):  # the worker that parsed the map
            os.kill(pid, signal.SIGKILL)
        # The broken pool is replaced and the request retried on a fresh worker.
        r = c.post("/v1/maps", json=square_map(side_m=22.0))
        assert r.status_code == 201, r.text
        assert c.app.state.service.plan_executor is not pool


def test_readyz_reports_a_dead_database(tmp_path: Path) -> None:
    class DeadStore:
        def ping(self) -> bool:
            raise OSError("database file vanished")

    with make_client(tmp_path) as c:
        svc = c.app.state.service
        real, svc.store = svc.store, DeadStore()
        try:
            r = c.get("/readyz")
        finally:
            svc.store = real
        assert r.status_code == 503
        assert r.json() == {
            "status": "unavailable",
            "checks": {"database": "failed", "store": "failed"},
        }
        assert c.get("/livez").status_code == 200


def test_preparation_past_the_deadline_is_kept(tmp_path: Path) -> None:
    import time

    from planner.prepared_key import prepared_key

    with make_client(tmp_path) as c:
        # A map no other test uses: with workers=0 the worker cache lives in this process, and a
        # cached preparation could beat even a 1 ms deadline.
        hall = c.post("/v1/maps", json=square_map(side_m=21.5, name="late")).json()
        # Territory + skeleton take far longer than 1 ms: the request is told to come back.
        c.app.state.service.settings.plan_deadline_s = 0.001
        r = c.get(f"/v1/maps/{hall['id']}/territory")
        assert_problem(r, 503)["type"].endswith("map-preparing")
        assert int(r.headers["retry-after"]) >= 1
        # The preparation went on in its pool and was stored when it finished.
        key = prepared_key(hall["content_hash"])
        deadline = time.monotonic() + 120
        while c.app.state.service.store.get_prepared(key) is None:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        # Now cached: answered without computing, well inside even this deadline.
        assert c.get(f"/v1/maps/{hall['id']}/territory").status_code == 200
