"""``omniplan plan``: JSON of DESIGN §5, readable summary, plot, one-line errors with exit 2."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from api.cli import app
from tests.loop_room import LOOP_ROOM

ROOM = {
    **LOOP_ROOM,
    "metadata": {
        "example_query": {
            "start": {"x": 2.5, "y": 6.0, "yaw": 0.0},
            "goal": {"x": 17.5, "y": 6.0, "yaw": 1.5708},
        }
    },
}


@pytest.fixture()
def runner(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return CliRunner()


@pytest.fixture()
def room_file(tmp_path):
    path = tmp_path / "room.json"
    path.write_text(json.dumps(ROOM))
    return path


def test_json_output_has_the_design_keys(runner, room_file):
    res = runner.invoke(
        app, ["plan", str(room_file), "--start", "2.5,6,0", "--goal", "17.5,6,1.5708", "--json"]
    )
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["status"] == "ok"
    for key in ("duration_s", "length_m", "min_vertical_force_n", "path", "candidates"):
        assert key in d
    assert {"t", "x", "y", "yaw", "v"} <= set(d["path"][0])
    assert d["path"][-1]["x"] == pytest.approx(17.5, abs=1e-3)
    assert d["min_vertical_force_n"] >= d["f_safe_n"]


def test_map_suggested_query_summary_and_plot(runner, room_file, tmp_path):
    png = tmp_path / "plan.png"
    res = runner.invoke(app, ["plan", str(room_file), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    out = res.stdout
    for word in ("duration:", "length:", "min vertical force:", "candidates:", "#0"):
        assert word in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The per-map work was cached and the second query reuses it with the same answer.
    cached = list((tmp_path / "cache" / "omniplan").glob("prepared-*.pkl"))
    assert len(cached) == 1
    again = runner.invoke(app, ["plan", str(room_file), "--json"])
    first = runner.invoke(app, ["plan", str(room_file), "--json", "--no-cache"])
    assert json.loads(again.stdout)["duration_s"] == pytest.approx(
        json.loads(first.stdout)["duration_s"]
    )


def test_no_safe_speed_exits_1_with_a_reason(runner, room_file):
    res = runner.invoke(app, ["plan", str(room_file), "--f-safe", "900", "--json"])
    assert res.exit_code == 1
    d = json.loads(res.stdout)
    assert d["status"] == "no_safe_speed"
    assert "standing still" in d["reason"]


@pytest.mark.parametrize(
    "args",
    [
        ["--start", "10,6,0", "--goal", "17.5,6,0"],  # inside the block
        ["--start", "nan,6,0", "--goal", "17.5,6,0"],
        ["--start", "2.5,6", "--goal", "17.5,six,0"],
        ["--k", "3", "--robust", "nonsense"],
        ["--geometry", "fast"],
        ["--clearance-weight", "-1"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(runner, room_file, args):
    res = runner.invoke(app, ["plan", str(room_file), *args])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("omniplan: error:"), res.stderr


def test_missing_map_and_both_sources_are_errors(runner, room_file, tmp_path):
    res = runner.invoke(app, ["plan", str(tmp_path / "nope.json"), "--start", "1,1,0"])
    assert res.exit_code == 2
    assert res.stderr.startswith("omniplan: error:")
    res = runner.invoke(app, ["plan", str(room_file), "--example"])
    assert res.exit_code == 2
    assert "either" in res.stderr


def test_pose_yaw_is_used(runner, room_file):
    res = runner.invoke(app, ["plan", str(room_file), "--goal", "17.5,6,-1.0", "--json"])
    assert res.exit_code == 0, res.output
    yaw = json.loads(res.stdout)["path"][-1]["yaw"]
    assert math.remainder(yaw + 1.0, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)


def test_geometry_option_reaches_the_plan(runner, room_file):
    args = ["plan", str(room_file), "--start", "2.5,6,0", "--goal", "17.5,6,1.5708"]
    centred = runner.invoke(app, [*args, "--geometry", "clearance", "--json"])
    timed = runner.invoke(app, [*args, "--json"])
    assert centred.exit_code == 0 == timed.exit_code, centred.output + timed.output
    c, t = json.loads(centred.stdout), json.loads(timed.stdout)
    assert c["geometry"] == "clearance" and c["geometry_saved_s"] == 0.0
    assert t["geometry"] in ("time", "clearance")
    assert t["duration_s"] <= c["duration_s"] + 1e-9
    summary = runner.invoke(app, [*args, "--geometry", "clearance"])
    assert "geometry: clearance" in summary.stdout
