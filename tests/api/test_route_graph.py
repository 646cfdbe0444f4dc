"""Route graphs out: the skeleton as a VDA 5050 LIF 1.0.0 layout and a Nav2 Route Server graph.

Truth: the official LIF JSON schema (../shared/vda5050/lif-1.0.0), the rules nav2_route's GeoJSON
loader applies (FORMATS.md: unsigned ids unique across nodes and edges, both edge ends node ids in
the file, directed edges), the NURBS rules of VDA 5050 (clamped knots, ends on the nodes), and the
skeleton graph itself (every aisle both ways, node coordinates unchanged).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline
from typer.testing import CliRunner

from api.cli import app
from api.exports import ExportError
from api.exports.route_graph import (
    PRECISION_DIGITS,
    export_route_graph,
    graph_to_nav2_route,
    map_stations,
)
from tests.api.conftest import square_map
from tests.api.export_rules import nav2_route_violations
from tests.api.synthetic_plan import synthetic_plan

TOL_M = 10.0**-PRECISION_DIGITS
NOW = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)


@pytest.fixture(scope="module")
def lif_schema(shared_dir: Path) -> dict:
    path = shared_dir / "vda5050" / "lif-1.0.0" / "LIF.schema"
    if not path.is_file():
        pytest.skip("the LIF 1.0.0 schema is not in ../shared")
    return json.loads(path.read_text())


@pytest.fixture(scope="module", params=["example", "nav2_warehouse"])
def prepared(request):
    from planner.maps import load_example, load_map
    from planner.pipeline import prepare_map

    if request.param == "example":  # bundled: runs without ../shared
        m = load_example()
    else:
        shared = request.getfixturevalue("shared_dir")
        path = shared / "maps" / "ros" / "nav2_warehouse" / "warehouse.yaml"
        if not path.is_file():
            pytest.skip("the Nav2 warehouse map is not in ../shared")
        m = load_map(path)
    return m, prepare_map(m)


def _undirected(graph) -> set[tuple[int, int]]:
    return {(min(u, v), max(u, v)) for u, v in graph.edges}


def test_lif_passes_the_official_schema_and_keeps_the_graph(prepared, lif_schema):
    import jsonschema

    m, prep = prepared
    doc = export_route_graph(prep, "lif", metadata=m.metadata, timestamp=NOW)
    jsonschema.Draft7Validator(lif_schema).validate(doc)
    layout = doc["layouts"][0]
    pos = {n["nodeId"]: (n["nodePosition"]["x"], n["nodePosition"]["y"]) for n in layout["nodes"]}
    assert len(pos) == prep.graph.number_of_nodes()
    for n, d in prep.graph.nodes(data=True):
        assert pos[f"n{n}"] == pytest.approx(d["pos"], abs=TOL_M)
    directed = {(e["startNodeId"], e["endNodeId"]) for e in layout["edges"]}
    # every aisle both ways, nothing else
    assert directed == {
        (f"n{a}", f"n{b}") for u, v in prep.graph.edges for a, b in ((u, v), (v, u))
    }
    assert len({e["edgeId"] for e in layout["edges"]}) == len(layout["edges"])


def test_lif_trajectories_are_clamped_b_splines_from_node_to_node(prepared):
    m, prep = prepared
    layout = export_route_graph(prep, "lif", metadata=m.metadata, timestamp=NOW)["layouts"][0]
    pos = {n["nodeId"]: (n["nodePosition"]["x"], n["nodePosition"]["y"]) for n in layout["nodes"]}
    top = 0.0
    for e in layout["edges"]:
        (props,) = e["vehicleTypeEdgeProperties"]
        assert props["rotationAllowed"] is True
        assert 0.0 < props["maxSpeed"] <= 3.0 + 1e-9  # the seed vehicle's rim-speed cap
        top = max(top, props["maxSpeed"])
        tr = props["trajectory"]
        p = tr["degree"]
        knots = np.asarray(tr["knotVector"])
        cps = np.array([[c["x"], c["y"]] for c in tr["controlPoints"]])
        assert all(c["weight"] == 1.0 for c in tr["controlPoints"])
        assert knots.size == len(cps) + p + 1
        assert np.all(np.diff(knots) >= 0) and knots[0] == 0.0 and knots[-1] == 1.0
        assert np.all(knots[: p + 1] == 0.0) and np.all(knots[-(p + 1) :] == 1.0)
        curve = BSpline(knots, cps, p)
        assert curve(0.0) == pytest.approx(pos[e["startNodeId"]], abs=TOL_M)
        assert curve(1.0) == pytest.approx(pos[e["endNodeId"]], abs=TOL_M)
    assert top > 1.0  # straight aisles are not limited to a crawl


def test_lif_stations_are_the_named_poses_at_their_nearest_node(lif_schema):
    from planner.maps import load_example
    from planner.pipeline import prepare_map

    m = load_example()
    query = m.metadata["example_query"]
    meta = {**m.metadata, "stations": {"dock": {"x": 30.0, "y": 20.0, "yaw": 1.0}}}
    prep = prepare_map(m)
    doc = export_route_graph(prep, "lif", metadata=meta, timestamp=NOW)
    stations = {s["stationId"]: s for s in doc["layouts"][0]["stations"]}
    assert set(stations) == {"dock", "example_start", "example_goal"}
    nodes = {n: d["pos"] for n, d in prep.graph.nodes(data=True)}
    for name, pose in (
        ("dock", (30.0, 20.0)),
        ("example_goal", (query["goal"]["x"], query["goal"]["y"])),
    ):
        nearest = min(nodes, key=lambda n: np.hypot(nodes[n][0] - pose[0], nodes[n][1] - pose[1]))
        assert stations[name]["interactionNodeIds"] == [f"n{nearest}"]
        assert (
            stations[name]["stationPosition"]["x"],
            stations[name]["stationPosition"]["y"],
        ) == pose
    assert stations["dock"]["stationPosition"]["theta"] == 1.0


def test_a_malformed_station_pose_names_the_station():
    with pytest.raises(ExportError, match="dock"):
        map_stations({"stations": {"dock": {"x": "here"}}})


def test_nav2_route_graph_loads_by_nav2_route_rules(prepared):
    m, prep = prepared
    doc = export_route_graph(prep, "nav2-route", metadata=m.metadata, timestamp=NOW)
    assert nav2_route_violations(doc) == []
    nodes = {f["properties"]["id"]: f for f in doc["features"] if f["geometry"]["type"] == "Point"}
    edges = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    ids = [f["properties"]["id"] for f in doc["features"]]
    assert len(ids) == len(set(ids)) and all(isinstance(i, int) and i >= 0 for i in ids)
    assert set(nodes) == set(prep.graph.nodes)
    for n, f in nodes.items():
        assert f["properties"]["frame"] == "map"
        assert f["geometry"]["coordinates"] == pytest.approx(prep.graph.nodes[n]["pos"], abs=TOL_M)
    pairs = set()
    for f in edges:
        p = f["properties"]
        a, b = p["startid"], p["endid"]
        pairs.add((a, b))
        # a straight line from node to node, in the map frame
        assert f["geometry"]["coordinates"][0] == nodes[a]["geometry"]["coordinates"]
        assert f["geometry"]["coordinates"][-1] == nodes[b]["geometry"]["coordinates"]
        assert p["cost"] > 0
        assert 0 < p["metadata"]["speed_limit"] <= 100
        assert p["metadata"]["abs_speed_limit_mps"] == pytest.approx(
            3.0 * p["metadata"]["speed_limit"] / 100, abs=2e-3
        )
    assert pairs == {(a, b) for u, v in _undirected(prep.graph) for a, b in ((u, v), (v, u))}


def test_nav2_checker_refuses_what_nav2_route_refuses():
    node = {"type": "Feature", "properties": {"id": 0}, "geometry": {"type": "Point"}}
    edge = {
        "type": "Feature",
        "properties": {"id": 1, "startid": 0, "endid": 7},
        "geometry": {"type": "LineString"},
    }
    dup = {"type": "Feature", "properties": {"id": 0}, "geometry": {"type": "Point"}}
    assert any("endid 7" in p for p in nav2_route_violations({"features": [node, edge]}))
    assert any("not unique" in p for p in nav2_route_violations({"features": [node, dup, edge]}))
    assert nav2_route_violations({"features": [node]})  # no edges


def test_an_empty_graph_is_an_export_error():
    import networkx as nx

    with pytest.raises(ExportError, match="no skeleton"):
        graph_to_nav2_route(nx.Graph(), name="x", vehicle_max_mps=3.0)


def test_http_route_graphs(client, lif_schema):
    import jsonschema

    created = client.post("/v1/maps", json=square_map())
    map_id = created.json()["id"]
    lif = client.get(f"/v1/maps/{map_id}/lif")
    assert lif.status_code == 200, lif.text
    jsonschema.Draft7Validator(lif_schema).validate(lif.json())
    nav = client.get(f"/v1/maps/{map_id}/nav2-route")
    assert nav.status_code == 200
    assert nav.headers["content-type"].startswith("application/geo+json")
    assert nav2_route_violations(nav.json()) == []
    assert client.get("/v1/maps/nope/lif").status_code == 404
    assert client.get("/v1/maps/nope/nav2-route").status_code == 404


@pytest.fixture()
def runner(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return CliRunner()


def test_cli_exports_a_map_route_graph(runner, tmp_path, lif_schema):
    import jsonschema

    src = tmp_path / "square.geojson"
    src.write_text(json.dumps(square_map()))
    out = tmp_path / "layout.lif.json"
    res = runner.invoke(app, ["export", str(src), "--format", "lif", str(out)])
    assert res.exit_code == 0, res.output
    jsonschema.Draft7Validator(lif_schema).validate(json.loads(out.read_text()))
    res = runner.invoke(app, ["export", str(src), "--format", "nav2-route", "-"])
    assert res.exit_code == 0
    assert nav2_route_violations(json.loads(res.stdout)) == []
    res = runner.invoke(app, ["export", str(src), "--format", "vda5050", "-"])
    assert res.exit_code == 2 and res.stderr.startswith("omniplan: error: --format 'vda5050'")


@pytest.mark.parametrize("fmt", ["vda5050", "nav-path", "geojson"])
def test_cli_exports_a_saved_plan(runner, tmp_path, fmt):
    plan = synthetic_plan()
    src = tmp_path / "plan.json"
    src.write_text(json.dumps(plan))
    res = runner.invoke(app, ["export", str(src), "--format", fmt, "-"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    end = [plan["path"][-1]["x"], plan["path"][-1]["y"]]
    if fmt == "vda5050":
        last = doc["nodes"][-1]["nodePosition"]
        assert [last["x"], last["y"]] == pytest.approx(end, abs=1e-6)
    elif fmt == "nav-path":
        p = doc["poses"][-1]["pose"]["position"]
        assert [p["x"], p["y"]] == pytest.approx(end, abs=1e-6)
    else:
        goal = next(f for f in doc["features"] if f["properties"]["role"] == "goal")
        assert goal["geometry"]["coordinates"] == pytest.approx(end, abs=1e-6)
    res = runner.invoke(app, ["export", str(src), "--format", "lif", "-"])
    assert res.exit_code == 2 and "saved plan" in res.stderr


SLOW = {"name": "slow-agv", "limits": {"max_speed_mps": 0.5}}


def _lif_speeds(doc: dict) -> list[float]:
    return [
        p["maxSpeed"] for e in doc["layouts"][0]["edges"] for p in e["vehicleTypeEdgeProperties"]
    ]


def _nav2_speeds(doc: dict) -> list[float]:
    return [
        f["properties"]["metadata"]["abs_speed_limit_mps"]
        for f in doc["features"]
        if f["geometry"]["type"] == "LineString"
    ]


def test_http_route_graphs_for_a_stored_vehicle(client, lif_schema):
    import jsonschema

    from tests.api.test_app import assert_problem

    map_id = client.post("/v1/maps", json=square_map()).json()["id"]
    vid = client.post("/v1/vehicles", json=SLOW).json()["id"]
    seed_lif = client.get(f"/v1/maps/{map_id}/lif").json()
    assert max(_lif_speeds(seed_lif)) > 0.5  # the seed's export is faster: the cap bites
    lif = client.get(f"/v1/maps/{map_id}/lif?vehicle={vid}")
    assert lif.status_code == 200, lif.text
    jsonschema.Draft7Validator(lif_schema).validate(lif.json())
    assert max(_lif_speeds(lif.json())) <= 0.5
    types = {
        p["vehicleTypeId"]
        for e in lif.json()["layouts"][0]["edges"]
        for p in e["vehicleTypeEdgeProperties"]
    }
    assert types == {"slow-agv"}
    nav = client.get(f"/v1/maps/{map_id}/nav2-route?vehicle={vid}").json()
    assert nav2_route_violations(nav) == []
    assert max(_nav2_speeds(nav)) <= 0.5
    for f in nav["features"]:
        if f["geometry"]["type"] == "LineString":
            meta = f["properties"]["metadata"]
            # percent of this vehicle's top speed (0.5 m/s)
            assert meta["speed_limit"] == pytest.approx(200.0 * meta["abs_speed_limit_mps"])
    for path in ("lif", "nav2-route"):
        assert_problem(client.get(f"/v1/maps/{map_id}/{path}?vehicle=nope"), 404)


def test_cli_export_for_a_vehicle_caps_every_edge(runner, tmp_path):
    import yaml

    src = tmp_path / "square.geojson"
    src.write_text(json.dumps(square_map()))
    slow = tmp_path / "slow.yaml"
    slow.write_text(yaml.safe_dump(SLOW))
    speeds = {}
    for fmt, read in (("lif", _lif_speeds), ("nav2-route", _nav2_speeds)):
        for who in ("seed", "slow"):
            extra = ["--vehicle", str(slow)] if who == "slow" else []
            res = runner.invoke(app, ["export", str(src), "--format", fmt, "-", *extra])
            assert res.exit_code == 0, res.output
            speeds[fmt, who] = read(json.loads(res.stdout))
        assert max(speeds[fmt, "seed"]) > 0.5 >= max(speeds[fmt, "slow"])
    res = runner.invoke(
        app, ["export", str(src), "--format", "geojson", "-", "--vehicle", str(slow)]
    )
    assert res.exit_code == 0, res.output
    edges = [
        f for f in json.loads(res.stdout)["features"] if f["properties"]["role"] == "skeleton_edge"
    ]
    assert edges and all(0 < f["properties"]["max_speed_mps"] <= 0.5 for f in edges)
