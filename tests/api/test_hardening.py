"""Hostile requests against the service: each is a 4xx problem with a clear message, in bounded
time and memory, and no error body carries a stack trace or a server file path.

Also: with an API key configured, every mutating operation in the OpenAPI document refuses
without it (401 + ``WWW-Authenticate``), and reads are open only when configured so.
"""

from __future__ import annotations

import json
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.problems import PROBLEM_MEDIA_TYPE
from tests.api.conftest import make_client, square_map

_JSON = {"content-type": "application/json"}
MUTATING = ("post", "put", "patch", "delete")
#: What must never appear in an error body: tracebacks, source files, server directories.
LEAKS = re.compile(
    r"Traceback|File \"|\.py\b|site-packages|/tmp/|/work/|/home/|/root/|/usr/|omniplan-upload-"
)


def assert_clean_problem(r, *statuses: int) -> dict:
    assert r.status_code in statuses, (r.status_code, r.text[:500])
    assert r.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE), r.headers
    body = r.json()
    assert body["status"] == r.status_code and body["title"]
    assert body.get("detail"), body
    assert not LEAKS.search(r.text), r.text[:500]
    return body


@pytest.fixture
def svc(tmp_path: Path):
    with make_client(tmp_path) as c:
        yield c


@pytest.fixture
def map_id(svc: TestClient) -> str:
    r = svc.post("/v1/maps", json=square_map())
    assert r.status_code == 201, r.text
    return r.json()["id"]


def ros_upload(yaml_text: str, image: bytes, yaml_name="m.yaml", image_name="m.pgm") -> dict:
    return {"yaml": (yaml_name, yaml_text.encode()), "image": (image_name, image)}


def ros_yaml(resolution: object = 0.5, image: str = "m.pgm", extra: str = "") -> str:
    return (
        f"{extra}image: {image}\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )


def pgm(width: int, height: int, fill: int = 254) -> bytes:
    return f"P5 {width} {height} 255\n".encode() + bytes([fill]) * (width * height)


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png(width: int, height: int, idat: bytes) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", idat)
        + (png_chunk(b"IEND", b""))
    )


# ---- API key ----------------------------------------------------------------------------------


def _operations(client: TestClient) -> list[tuple[str, str]]:
    ops = []
    for path, methods in client.app.openapi()["paths"].items():
        concrete = re.sub(r"\{[^}]+\}", "0123456789abcdef0123456789abcdef", path)
        ops += [(m, concrete) for m in methods if m in ("get", *MUTATING)]
    return ops


def test_every_mutating_operation_needs_the_key(tmp_path: Path) -> None:
    with make_client(tmp_path, api_key="k3y") as c:
        ops = _operations(c)
        mutating = [(m, p) for m, p in ops if m in MUTATING]
        assert len(mutating) >= 5  # maps, plans, batches: create and delete
        for method, path in mutating:
            for headers in ({}, {"X-API-Key": "wrong"}, {"Authorization": "Bearer wrong"}):
                r = c.request(method, path, json={}, headers=headers)
                body = assert_clean_problem(r, 401)
                assert r.headers["www-authenticate"].startswith("Bearer"), (method, path)
                assert "API key" in body["detail"]
            # With the key the request gets past the guard (whatever the route then says).
            r = c.request(method, path, json={}, headers={"X-API-Key": "k3y"})
            assert r.status_code != 401, (method, path)
        # Reads stay open by default.
        for method, path in ops:
            if method == "get":
                assert c.get(path).status_code != 401, path


def test_reads_need_the_key_when_configured_closed(tmp_path: Path) -> None:
    with make_client(tmp_path, api_key="k3y", read_open=False) as c:
        for method, path in _operations(c):
            if method != "get":
                continue
            r = c.get(path)
            if path in ("/livez", "/readyz", "/metrics"):
                assert r.status_code == 200, path  # probes and scraping stay open
                continue
            assert_clean_problem(r, 401)
            assert c.get(path, headers={"Authorization": "Bearer k3y"}).status_code != 401


def test_key_comparison_does_not_accept_prefixes_or_case(tmp_path: Path) -> None:
    with make_client(tmp_path, api_key="k3y") as c:
        for given in ("k3", "k3y ", "K3Y", "k3yk3y", ""):
            r = c.post("/v1/maps", json=square_map(), headers={"X-API-Key": given})
            assert r.status_code == 401, given
        r = c.post("/v1/maps", json=square_map(), headers={"Authorization": "bearer k3y"})
        assert r.status_code == 201


# ---- YAML that tries to construct Python objects ------------------------------------------------


@pytest.mark.parametrize(
    "tag",
    [
        "!!python/object/apply:builtins.open [{marker!r}, 'w']",
        "!!python/object/new:builtins.open [{marker!r}, 'w']",
        "!!python/name:os.system",
    ],
)
def test_yaml_object_tags_are_refused_and_never_run(svc, tmp_path: Path, tag: str) -> None:
    marker = tmp_path / "pwned"
    text = ros_yaml(extra=f"x: {tag.format(marker=str(marker))}\n")
    body = assert_clean_problem(svc.post("/v1/maps", files=ros_upload(text, pgm(8, 8))), 422)
    assert "YAML" in body["detail"]
    assert not marker.exists()


def test_yaml_alias_bomb_is_refused(svc) -> None:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 12)]
    text = ros_yaml(resolution="*a11", extra="\n".join(lines) + "\n")
    body = assert_clean_problem(svc.post("/v1/maps", files=ros_upload(text, pgm(8, 8))), 422)
    assert "resolution" in body["detail"] and len(body["detail"]) < 400


# ---- images -------------------------------------------------------------------------------------


def test_png_declaring_huge_dimensions_is_refused(svc) -> None:
    image = png(100_000, 100_000, zlib.compress(b"\0" * 64))
    r = svc.post("/v1/maps", files=ros_upload(ros_yaml(image="m.png"), image, image_name="m.png"))
    body = assert_clean_problem(r, 422)
    assert "exceeds" in body["detail"] and "limit" in body["detail"]


def test_png_decompression_bomb_is_refused(svc) -> None:
    side = 6000  # 36 M cells decoded from ~35 kB, over the 25 M cell limit
    comp = zlib.compressobj(9)
    rows = bytes(side + 1) * 100
    idat = b"".join(comp.compress(rows) for _ in range(side // 100)) + comp.flush()
    image = png(side, side, idat)
    r = svc.post("/v1/maps", files=ros_upload(ros_yaml(image="m.png"), image, image_name="m.png"))
    body = assert_clean_problem(r, 422)
    assert "36000000 cells" in body["detail"]


def test_pgm_declaring_huge_dimensions_is_refused(svc) -> None:
    image = b"P5 200000 200000 255\n" + bytes(64)
    body = assert_clean_problem(svc.post("/v1/maps", files=ros_upload(ros_yaml(), image)), 422)
    assert "exceeds" in body["detail"] and "limit" in body["detail"]


def test_movingai_header_declaring_huge_dimensions_is_refused(svc) -> None:
    text = b"type octile\nheight 1000000\nwidth 1000000\nmap\n..\n"
    r = svc.post("/v1/maps", files={"file": ("w.map", text)}, data={"cell_size_m": "1.0"})
    assert "exceeds the limit" in assert_clean_problem(r, 422)["detail"]


# ---- path traversal in upload file names -------------------------------------------------


def test_traversal_in_upload_names_never_reaches_the_file_system(svc, tmp_path: Path) -> None:
    escape = tmp_path / "escaped"
    evil = "../" * 30 + str(escape).lstrip("/")
    r = svc.post(
        "/v1/maps",
        files=ros_upload(
            ros_yaml(), pgm(40, 40), yaml_name=evil + ".yaml", image_name=evil + ".pgm"
        ),
    )
    assert r.status_code == 201, r.text
    assert not escape.with_suffix(".yaml").exists() and not escape.with_suffix(".pgm").exists()
    name = svc.get(r.headers["location"]).json()["name"]
    assert "/" not in name and ".." not in name


def test_yaml_image_entry_cannot_read_server_files(svc, tmp_path: Path) -> None:
    # The YAML names a server file; the service must use the uploaded image instead.
    secret = tmp_path / "secret.pgm"
    secret.write_bytes(pgm(40, 40, fill=0))  # all occupied: no map could be made of it
    r = svc.post("/v1/maps", files=ros_upload(ros_yaml(image=str(secret)), pgm(40, 40)))
    assert r.status_code == 201, r.text
    info = svc.get(r.headers["location"]).json()
    assert info["bounds_m"] == [0.0, 0.0, 20.0, 20.0]  # 40 px × 0.5 m of the uploaded image


@pytest.mark.parametrize("name", ["../../etc/passwd", "/etc/shadow", "..", "x.exe", "a.yaml.sh"])
def test_unsupported_upload_names_are_refused_by_suffix(svc, name: str) -> None:
    body = assert_clean_problem(svc.post("/v1/maps", files={"file": (name, b"{}")}), 422)
    assert "unsupported type" in body["detail"]


# ---- deeply nested or huge JSON ---------------------------------------------------------------


@pytest.mark.parametrize("opener", [b"[", b'{"a":'])
def test_deeply_nested_json_map_is_a_4xx(svc, opener: bytes) -> None:
    assert_clean_problem(svc.post("/v1/maps", content=opener * 500_000, headers=_JSON), 400, 422)


def test_deeply_nested_plan_options_are_a_4xx(svc, map_id: str) -> None:
    body = b'{"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": ' + (
        b'{"a":' * 100_000
    )
    r = svc.post(f"/v1/maps/{map_id}/plans", content=body, headers=_JSON)
    assert_clean_problem(r, 400, 422)


def test_huge_json_is_413_before_it_is_read(tmp_path: Path) -> None:
    with make_client(tmp_path, max_body_bytes=100_000) as c:
        big = json.dumps(square_map()).encode() + b" " * 200_000
        assert_clean_problem(c.post("/v1/maps", content=big, headers=_JSON), 413)


# ---- polygons with millions of vertices ---------------------------------------------------------


@pytest.fixture(scope="module")
def two_million_vertices() -> bytes:
    """A GeoJSON map whose boundary is a circle of 2.1 M vertices (~45 MB of JSON)."""
    n = 2_100_000
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    xy = np.column_stack([50 + 40 * np.cos(a), 50 + 40 * np.sin(a)])
    ring = np.vstack([xy, xy[:1]]).round(5).tolist()  # short numbers: faster to write and read
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        ],
    }
    return json.dumps(doc).encode()


def test_millions_of_vertices_are_refused_by_the_body_limit(svc, two_million_vertices) -> None:
    assert len(two_million_vertices) > 16 * 1024 * 1024
    r = svc.post("/v1/maps", content=two_million_vertices, headers=_JSON)
    assert_clean_problem(r, 413)


def test_millions_of_vertices_are_refused_by_the_vertex_limit(
    tmp_path: Path, two_million_vertices
) -> None:
    # With the body limit raised, the map's own vertex limit (2 M) still refuses it.
    with make_client(tmp_path, max_body_bytes=128 * 1024 * 1024) as c:
        r = c.post("/v1/maps", content=two_million_vertices, headers=_JSON)
        assert "polygon vertices" in assert_clean_problem(r, 422)["detail"]


# ---- extreme coordinates ------------------------------------------------------------------------


@pytest.mark.parametrize(("side", "offset"), [(1e12, 0.0), (20.0, 1e12), (2e6, -1e6)])
def test_extreme_map_coordinates_are_422(svc, side: float, offset: float) -> None:
    doc = square_map(20.0)
    ring = [
        [offset + side * x / 20, offset + side * y / 20]
        for x, y in [(0, 0), (20, 0), (20, 20), (0, 20), (0, 0)]
    ]
    doc["features"] = [
        {
            "type": "Feature",
            "properties": {"role": "boundary"},
            "geometry": {"type": "Polygon", "coordinates": [ring]},
        }
    ]
    body = assert_clean_problem(svc.post("/v1/maps", json=doc), 422)
    assert "beyond" in body["detail"] or "across" in body["detail"]


@pytest.mark.parametrize(
    "start",
    [{"x": 1e12, "y": 3.0}, {"x": 3.0, "y": -1e300}, {"x": 3.0, "y": 3.0, "yaw": 1e12}],
)
def test_extreme_query_coordinates_are_422(svc, map_id: str, start: dict) -> None:
    r = svc.post(f"/v1/maps/{map_id}/plans", json={"start": start, "goal": {"x": 17, "y": 17}})
    assert_clean_problem(r, 422)


def test_nan_and_infinity_tokens_are_4xx(svc, map_id: str) -> None:
    for token in (b"NaN", b"Infinity", b"-Infinity", b"1e999"):
        body = b'{"start": {"x": ' + token + b', "y": 3}, "goal": {"x": 17, "y": 17}}'
        r = svc.post(f"/v1/maps/{map_id}/plans", content=body, headers=_JSON)
        assert_clean_problem(r, 400, 422)


# ---- zero / negative resolution, grid steps ------------------------------------------------------


@pytest.mark.parametrize("resolution", ["0", "-0.05", ".nan", ".inf", "1.0e-300", "10000000.0"])
def test_bad_ros_resolution_is_422(svc, resolution: str) -> None:
    r = svc.post("/v1/maps", files=ros_upload(ros_yaml(resolution=resolution), pgm(8, 8)))
    assert_clean_problem(r, 422)


@pytest.mark.parametrize("cell", ["0", "-3", "nan", "inf", "1e9", "x"])
def test_bad_movingai_cell_size_is_422(svc, cell: str) -> None:
    text = b"type octile\nheight 4\nwidth 4\nmap\n....\n....\n....\n....\n"
    r = svc.post("/v1/maps", files={"file": ("w.map", text)}, data={"cell_size_m": cell})
    assert "cell_size_m" in assert_clean_problem(r, 422)["detail"]


@pytest.mark.parametrize(
    "options",
    [
        {"ds_m": 1e-9},
        {"ds_m": 0},
        {"ds_m": -0.1},
        {"sample_dt_s": 1e-12},
        {"heading_ds_m": 1e-9},
        {"k": 10**9},
        {"k": 0},
        {"robust": [{"name": "x"}] * 1000},
        {"controller": "__import__('os')"},
        {"vehicle": {"mass": 1}},
        {"deadline": 1},
        {"no_such_option": 1},
        {"geometry": "fastest"},
        {"clearance_weight": -1},
        {"clearance_weight": "x"},
    ],
)
def test_hostile_plan_options_are_422(svc, map_id: str, options: dict) -> None:
    r = svc.post(
        f"/v1/maps/{map_id}/plans",
        json={"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": options},
    )
    assert_clean_problem(r, 422)


# ---- no stack traces or paths in any error ------------------------------------------------


def test_error_bodies_never_leak_internals(svc, map_id: str) -> None:
    bad = "0123456789abcdef0123456789abcdef"
    responses = [
        svc.get(f"/v1/maps/{bad}"),
        svc.get(f"/v1/plans/{bad}"),
        svc.get(f"/v1/batches/{bad}"),
        svc.get("/v1/nothing-here"),
        svc.put("/v1/maps"),
        svc.post("/v1/maps", content=b"{not json", headers=_JSON),
        svc.post("/v1/maps", content=b"\xff\xfe", headers=_JSON),
        svc.post("/v1/maps", files={"file": ("m.json", b"\x00" * 100)}),
        svc.post("/v1/maps", files={"file": ("m.geojson", b'{"type": "Feature"}')}),
        svc.post("/v1/maps", files=ros_upload(ros_yaml(), b"P5 8 8 255\n" + b"\x00" * 3)),
        svc.post("/v1/maps", files=ros_upload("image: [", pgm(8, 8))),
        svc.post("/v1/maps", files=ros_upload(ros_yaml(), b"\x89PNG\r\n\x1a\n" + b"\0" * 40)),
        svc.post(f"/v1/maps/{map_id}/plans", json={"start": {"x": 10, "y": 10}, "goal": {}}),
        svc.post(
            f"/v1/maps/{map_id}/plans",
            json={"start": {"x": 10, "y": 10}, "goal": {"x": 17, "y": 17}},  # in the pillar
        ),
        svc.post("/v1/batches", json={"maps": [bad], "queries": {"random": {"n": 10**9}}}),
        svc.get("/v1/maps", params={"limit": 10**9}),
        svc.get(f"/v1/batches/{bad}/results", params={"offset": -1}),
        svc.post("/v1/maps", content=b"x", headers={"content-type": "text/plain"}),
        svc.post("/v1/maps", content=b"--x\r\n", headers={"content-type": "multipart/form-data"}),
    ]
    for r in responses:
        assert 400 <= r.status_code < 500, (r.request.method, r.request.url, r.text[:300])
        assert_clean_problem(r, r.status_code)
