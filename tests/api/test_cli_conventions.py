"""CLI conventions: ``--version``, ``-h``, no ``<bool>`` in help, one error prefix, ``python -m
api.cli``, ``routes --example`` on the example's query, plain progress lines off a terminal, and
Moving AI scenario fields in ``batch`` results."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from api.cli import app, main
from planner.maps import load_example

ROOT = Path(__file__).resolve().parents[2]
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
COMMANDS = [[], ["plan"], ["routes"], ["export"], ["batch"], ["serve"], ["simulate"], ["maps"]]


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"omniplan {VERSION}"


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "omniplan")
def test_short_help_and_no_bool_type_column(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "120")
    assert main([*command, "-h"]) == 0
    out = capsys.readouterr().out
    assert "Usage: omniplan" in out and "--help" in out
    assert "<bool>" not in out


def test_usage_errors_and_own_errors_share_one_prefix(capsys, tmp_path):
    assert main(["plan", "--no-such-flag"]) == 2
    usage = capsys.readouterr().err.strip().splitlines()
    assert len(usage) == 1 and usage[0].startswith("omniplan: error: No such option")
    assert main(["plan", str(tmp_path / "missing.json"), "--start", "1,1,0"]) == 2
    own = capsys.readouterr().err.strip().splitlines()
    assert len(own) == 1 and own[0].startswith("omniplan: error: ")


def test_python_dash_m_runs_the_cli():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-m", "api.cli", "--version"],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
        check=True,
    )
    assert out.stdout.strip() == f"omniplan {VERSION}"


def test_routes_example_uses_the_example_query(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    res = CliRunner().invoke(app, ["routes", "--example", "--k", "1", "--json"])
    assert res.exit_code == 0, res.output
    (route,) = json.loads(res.stdout)["candidates"]
    query = load_example().metadata["example_query"]
    first, last = route["points"][0], route["points"][-1]
    # The routes run from the example's start to its goal (the spline starts at the poses).
    assert math.dist(first, (query["start"]["x"], query["start"]["y"])) < 0.05
    assert math.dist(last, (query["goal"]["x"], query["goal"]["y"])) < 0.05


MOVINGAI_MAP = "type octile\nheight 10\nwidth 24\nmap\n" + "\n".join(
    ["@" * 24] + ["@" + "." * 22 + "@"] * 8 + ["@" * 24]
)


def test_batch_results_carry_the_scenario_and_log_progress_off_a_terminal(tmp_path):
    (tmp_path / "hall.map").write_text(MOVINGAI_MAP + "\n")
    # bucket, map, width, height, start col, row, goal col, row, optimal length (cells)
    rows = ["3\thall.map\t24\t10\t4\t5\t19\t5\t15.0", "7\thall.map\t24\t10\t4\t4\t18\t6\t14.8"]
    (tmp_path / "hall.scen").write_text("version 1\n" + "\n".join(rows) + "\n")
    args = ["batch", str(tmp_path / "hall.map"), "--scen", str(tmp_path / "hall.scen")]
    res = CliRunner().invoke(app, [*args, "--cell-size", "1.0", "--workers", "0", "--json"])
    assert res.exit_code == 0, res.output
    results = json.loads(res.stdout)["results"]["hall"]
    assert [(r["label"], r["bucket"], r["optimal_length_m"]) for r in results] == [
        ("scen-3-0", 3, 15.0),
        ("scen-7-1", 7, 14.8),
    ]
    # the straight line between the cell centres is the shortest any path can be
    straight_m = (15.0, math.hypot(14.0, 2.0))
    for r, straight in zip(results, straight_m, strict=True):
        assert r["status"] == "ok", r
        assert r["length_ratio"] == pytest.approx(r["length_m"] / r["optimal_length_m"])
        assert r["length_ratio"] >= straight / r["optimal_length_m"] - 1e-6
    # stderr is not a terminal here: plain lines, the last one the whole batch
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines[0].startswith("omniplan: preparing maps")
    assert lines[-1].startswith("omniplan: planned 2/2 (100 %)")


def test_a_slow_step_says_so_and_a_quick_one_stays_silent():
    import io
    import time

    from api.cli.progress import slow_step

    quick = io.StringIO()
    with slow_step("preparing the map", after_s=5.0, stream=quick):
        pass
    assert quick.getvalue() == ""
    slow = io.StringIO()
    with slow_step("preparing the map", after_s=0.05, stream=slow):
        time.sleep(0.3)
    lines = slow.getvalue().splitlines()
    assert lines[0] == "omniplan: preparing the map …"
    assert lines[1].startswith("omniplan: preparing the map: done in ")
    assert float(lines[1].split("done in ")[1].removesuffix(" s")) >= 0.3 - 1e-3
    assert len(lines) == 2


@pytest.mark.parametrize("command", ["plan", "routes"])
def test_the_k_option_range_is_plan_options_own(command):
    # the CLI imports the planner lazily, so click's --k range is written out beside
    # PlanOptions' declaration; it must say exactly what the declaration says
    import typer.main

    from planner.constraints import bounds, field_types
    from planner.pipeline import PlanOptions

    declared = bounds(field_types(PlanOptions)["k"])
    group = typer.main.get_command(app)
    option = next(p for p in group.commands[command].params if p.name == "k")
    assert (option.min, option.max) == (declared["ge"], declared["le"])
