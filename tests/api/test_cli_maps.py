"""``omniplan maps convert`` / ``maps show``: outputs that load back, one-line errors, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from api.cli import app
from planner.maps import load_example, load_map, map_content_hash, map_to_json
from tests.synthetic_maps import write_movingai_map

runner = CliRunner()
MOVINGAI = "maps/movingai/warehouse-10-20-10-2-1.map"


def run(*args: str):
    return runner.invoke(app, list(args))


@pytest.fixture(scope="module")
def example_json(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("maps") / "example.json"
    out.write_text(json.dumps(map_to_json(load_example())))
    return out


@pytest.mark.parametrize("suffix", [".json", ".geojson"])
def test_convert_round_trips(example_json: Path, tmp_path: Path, suffix: str) -> None:
    out = tmp_path / f"copy{suffix}"
    result = run("maps", "convert", str(example_json), str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    if suffix == ".geojson":
        assert doc["type"] == "FeatureCollection"
        assert {f["properties"]["role"] for f in doc["features"]} == {
            "boundary",
            "obstacle",
            "marker",
        }
    else:
        assert doc["format"] == "omniplan-map"
    assert map_content_hash(load_map(out)) == map_content_hash(load_example())


def test_convert_movingai_with_cell_size(shared_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "wh.geojson"
    result = run("maps", "convert", str(shared_dir / MOVINGAI), str(out), "--cell-size", "3")
    assert result.exit_code == 0, result.output
    m = load_map(out)
    assert m.free_space.area == pytest.approx(5699 * 9.0)


def test_convert_movingai_without_cell_size_is_a_one_line_error(tmp_path: Path) -> None:
    src = write_movingai_map(tmp_path / "hall.map")
    result = run("maps", "convert", str(src), str(tmp_path / "x.json"))
    assert result.exit_code == 2
    assert "cell" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "content",
    [b"{not json", b'{"format": "omniplan-map", "boundary": [[[0,0],[1,1],[1,0],[0,1]]]}'],
)
def test_bad_input_exit_2(tmp_path: Path, content: bytes) -> None:
    src = tmp_path / "bad.json"
    src.write_bytes(content)
    result = run("maps", "show", str(src))
    assert result.exit_code == 2
    assert result.output.startswith("omniplan: error:")
    assert "Traceback" not in result.output


def test_convert_rejects_unknown_output_suffix(example_json: Path, tmp_path: Path) -> None:
    result = run("maps", "convert", str(example_json), str(tmp_path / "x.svg"))
    assert result.exit_code == 2


def test_show_example_json_and_plot(tmp_path: Path) -> None:
    png = tmp_path / "ex.png"
    result = run("maps", "show", "--example", "--json", "--plot", str(png))
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["n_markers"] == len(load_example().markers)
    assert summary["n_components"] >= 1 and summary["territory_area_m2"] > 0
    with Image.open(png) as img:
        assert img.format == "PNG" and img.width > 500
        pixels = np.asarray(img.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20  # something was drawn


def test_show_needs_exactly_one_map() -> None:
    assert run("maps", "show").exit_code == 2
