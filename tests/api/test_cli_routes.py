"""``omniplan routes`` via CliRunner: DESIGN §5 JSON, table, plot, errors as one line + exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from typer.testing import CliRunner

from api.cli import app

runner = CliRunner()
START, GOAL = "3,2.5,0", "57,36.5,1.5708"


def _run(*args: str):
    return runner.invoke(app, ["routes", *args])


@pytest.fixture(scope="module")
def example_json():
    result = _run("--example", "--start", START, "--goal", GOAL, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_json_shape_of_design_section_5(example_json):
    cands = example_json["candidates"]
    assert 1 <= len(cands) <= 5
    for c in cands:
        assert {"points", "length_m", "min_clearance_m", "weight_s"} <= c.keys()
        pts = np.asarray(c["points"])
        assert pts.ndim == 2 and pts.shape[1] == 2 and len(pts) > 10
        # dense samples: spacing at most 0.1 m, and the length is theirs
        seg = np.hypot(*np.diff(pts, axis=0).T)
        assert seg.max() <= 0.1 + 1e-3
        assert c["length_m"] == pytest.approx(seg.sum(), rel=1e-3)
        assert np.allclose(pts[0], (3.0, 2.5), atol=1e-3)
        assert np.allclose(pts[-1], (57.0, 36.5), atol=1e-3)
    weights = [c["weight_s"] for c in cands]
    assert weights == sorted(weights)


def test_points_stay_in_the_territory(example_json):
    from dynamics import Vehicle
    from planner.maps import load_example
    from planner.space.ezone import territory

    terr = territory(load_example(), Vehicle())
    for c in example_json["candidates"]:
        pts = np.asarray(c["points"])
        assert np.all(shapely.intersects_xy(terr.geometry, pts[:, 0], pts[:, 1]))
        dist = shapely.distance(terr.geometry.boundary, shapely.points(pts))
        assert dist.min() == pytest.approx(c["min_clearance_m"], abs=1e-3)


def test_k1_gives_the_best_candidate(example_json):
    result = _run("--example", "--start", START, "--goal", GOAL, "--json", "--k", "1")
    assert result.exit_code == 0, result.output
    one = json.loads(result.stdout)["candidates"]
    assert len(one) == 1
    assert one[0]["weight_s"] == pytest.approx(example_json["candidates"][0]["weight_s"])


def test_table_and_plot(tmp_path):
    out = tmp_path / "routes.png"
    result = _run("--example", "--start", START, "--goal", GOAL, "--k", "2", "--plot", str(out))
    assert result.exit_code == 0, result.output
    assert "candidate" in result.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--example", "--start", "a,b", "--goal", GOAL), "--start"),
        (("--example", "--start", "1,2,3,4", "--goal", GOAL), "X,Y,YAW"),
        (("--example", "--start", "nan,1,0", "--goal", GOAL), "finite"),
        (("--example", "--start", "0.2,0.2,0", "--goal", GOAL), "E-zone"),
        (("--example", "--start", START, "--goal", "-40,-40,0"), "outside the map"),
        (("--start", START, "--goal", GOAL), "MAP"),
        (("/nonexistent/map.json", "--start", START, "--goal", GOAL), "exist"),
    ],
)
def test_errors_are_one_line_and_exit_2(args, fragment):
    result = _run(*args)
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert fragment in lines[0]
    assert "Traceback" not in result.output


def test_no_path_is_exit_1_with_reason(tmp_path):
    # two rooms joined by nothing: a valid start and goal that are not connected
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[0, 0], [30, 0], [30, 10], [0, 10], [0, 0]]],
                },
            },
            {
                "type": "Feature",
                "properties": {"role": "obstacle"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[14, 0], [16, 0], [16, 10], [14, 10], [14, 0]]],
                },
            },
        ],
    }
    path = tmp_path / "two_rooms.geojson"
    path.write_text(json.dumps(geo))
    result = _run(str(path), "--start", "5,5,0", "--goal", "25,5,0", "--json")
    assert result.exit_code == 1, result.output
    body = json.loads(result.stdout)
    assert body["status"] == "no_path" and body["candidates"] == []
    assert "unconnected" in body["reason"]


def test_moving_ai_needs_and_uses_cell_size(shared_dir):
    mapfile = shared_dir / "maps/movingai/warehouse-10-20-10-2-1.map"
    result = _run(str(mapfile), "--start", "31.5,139.5,0", "--goal", "430.5,16.5,0")
    assert result.exit_code == 2
    assert "cell" in result.stderr.lower()
