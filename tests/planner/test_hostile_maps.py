"""Hostile input at the loader level: every attack ends in a ``MapError`` with a clear message.

The attacks that would exhaust memory or time without a defence run in a child process under
hard resource limits (address space, CPU seconds), so a missing defence shows up as a
``MemoryError`` / a killed child rather than as a hung or swapping test run.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.maps import (
    Map,
    MapError,
    MapFormatError,
    MapGeometryError,
    MapLimits,
    MapSizeError,
    load_map,
    map_from_dict,
    map_from_json_bytes,
)

REPO_ROOT = Path(__file__).resolve().parents[2]

#: Hard limits of the child process: far above what a defended loader needs (~200 MB, < 2 s),
#: far below what an undefended one takes.
CHILD_ADDRESS_SPACE_BYTES = 2_500_000_000
CHILD_CPU_S = 30


def run_bounded(snippet: str) -> dict:
    """Run ``snippet`` (which sets ``result``) in a child under hard memory and CPU limits.

    Returns ``{"error": class name, "message": str}`` for an exception the snippet raised,
    ``{"ok": result}`` otherwise.
    """
    body = textwrap.indent(textwrap.dedent(snippet).strip(), "    ")
    code = "\n".join(
        [
            "import json, resource",
            f"resource.setrlimit(resource.RLIMIT_AS, ({CHILD_ADDRESS_SPACE_BYTES},) * 2)",
            f"resource.setrlimit(resource.RLIMIT_CPU, ({CHILD_CPU_S},) * 2)",
            "try:",
            body,
            '    out = {"ok": repr(result)}',
            "except BaseException as exc:",
            '    out = {"error": type(exc).__name__, "message": str(exc)[:500]}',
            "print(json.dumps(out))",
        ]
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=4 * CHILD_CPU_S,
    )
    assert proc.returncode == 0, f"child died (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def square(side_m: float, offset_m: float = 0.0) -> dict:
    o, s = offset_m, side_m
    ring = [[o, o], [o + s, o], [o + s, o + s], [o, o + s], [o, o]]
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        ],
    }


def ros_yaml(resolution: object = 0.05, image: str = "m.pgm", extra: str = "") -> str:
    return (
        f"{extra}image: {image}\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )


def write_ros(tmp_path: Path, yaml_text: str, pgm: bytes | None = None) -> Path:
    (tmp_path / "m.pgm").write_bytes(
        pgm if pgm is not None else b"P5 8 8 255\n" + bytes([254]) * 64
    )
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text)
    return path


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png(width: int, height: int, idat: bytes) -> bytes:
    """A greyscale 8-bit PNG with the given IHDR dimensions and raw IDAT payload."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", idat)
        + png_chunk(b"IEND", b"")
    )


def zero_rows(width: int, height: int) -> bytes:
    """zlib stream of ``height`` unfiltered rows of ``width`` zero bytes, compressed in chunks."""
    comp = zlib.compressobj(9)
    row = bytes(width + 1)
    parts = [comp.compress(row * 64) for _ in range(height // 64)]
    parts.append(comp.compress(row * (height % 64)))
    parts.append(comp.flush())
    return b"".join(parts)


# ---- YAML that tries to construct Python objects --------------------------------------------


@pytest.mark.parametrize(
    "tag",
    [
        "!!python/object/apply:builtins.open [{marker!r}, 'w']",
        "!!python/object/new:builtins.open [{marker!r}, 'w']",
        "!!python/name:os.system",
        "!!python/object:builtins.dict {{}}",
    ],
)
def test_yaml_python_tags_are_refused_and_never_run(tmp_path: Path, tag: str) -> None:
    marker = tmp_path / "pwned"
    path = write_ros(tmp_path, ros_yaml(extra=f"x: {tag.format(marker=str(marker))}\n"))
    with pytest.raises(MapFormatError, match="malformed YAML"):
        load_map(path)
    assert not marker.exists(), "the YAML constructed a Python object"


def test_yaml_alias_bomb_is_refused_in_bounded_time_and_memory(tmp_path: Path) -> None:
    # "Billion laughs": 12 levels of 10 aliases each expand to 1e12 elements when walked.
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 12)]
    path = write_ros(tmp_path, ros_yaml(resolution="*a11", extra="\n".join(lines) + "\n"))
    out = run_bounded(f"from planner.maps import load_map\nresult = load_map({str(path)!r})")
    assert out.get("error") == "MapFormatError", out
    assert "resolution" in out["message"] and len(out["message"]) < 300


# ---- images: decompression bombs, huge declared dimensions -----------------------------------


def test_png_declaring_huge_dimensions_is_refused_before_decoding(tmp_path: Path) -> None:
    # 100 000 × 100 000 declared, a few bytes of data: decoding would need 10 GB.
    (tmp_path / "m.png").write_bytes(png(100_000, 100_000, zlib.compress(b"\0" * 64)))
    path = tmp_path / "m.yaml"
    path.write_text(ros_yaml(image="m.png"))
    out = run_bounded(f"from planner.maps import load_map\nresult = load_map({str(path)!r})")
    # Our header check speaks before Pillow's bomb guard: the declared size and our limit.
    assert out.get("error") == "MapSizeError", out
    assert "100000 × 100000" in out["message"], out
    assert f"limit of {MapLimits().max_cells}" in out["message"], out


def test_png_decompression_bomb_is_refused_in_bounded_memory(tmp_path: Path) -> None:
    # 6000 × 6000 zero pixels compress to ~35 kB and decode to 36 M cells (> 25 M default).
    side = 6000
    data = png(side, side, zero_rows(side, side))
    assert len(data) < 100_000
    (tmp_path / "m.png").write_bytes(data)
    path = tmp_path / "m.yaml"
    path.write_text(ros_yaml(image="m.png"))
    out = run_bounded(f"from planner.maps import load_map\nresult = load_map({str(path)!r})")
    assert out.get("error") == "MapSizeError", out
    # The same image under a limit it fits is decoded (the refusal is the limit, not the file).
    small = MapLimits(max_cells=side * side)
    from planner.maps.ros import load_ros_grid

    grid, _ = load_ros_grid(path, limits=small)
    assert grid.free.shape == (side, side) and not grid.free.any()


def test_pgm_declaring_huge_dimensions_is_refused(tmp_path: Path) -> None:
    path = write_ros(tmp_path, ros_yaml(), pgm=b"P5 200000 200000 255\n" + bytes(100))
    out = run_bounded(f"from planner.maps import load_map\nresult = load_map({str(path)!r})")
    # Refused from the header by our limit, before Pillow's bomb guard looks.
    assert out.get("error") == "MapSizeError", out
    assert "200000 × 200000" in out["message"], out
    assert f"limit of {MapLimits().max_cells}" in out["message"], out


@settings(max_examples=40, deadline=None)
@given(
    width=st.integers(1, 40),
    height=st.integers(1, 40),
    comment=st.sampled_from([b"", b"# a comment\n", b"#\n# two\n"]),
    sep=st.sampled_from([b" ", b"\n", b"\t ", b"\r\n"]),
    as_png=st.booleans(),
)
def test_declared_image_shape_is_what_pillow_decodes(width, height, comment, sep, as_png):
    from io import BytesIO

    from PIL import Image

    from planner.maps.ros import declared_image_shape

    if as_png:
        data = png(width, height, zlib.compress(bytes(width + 1) * height))
    else:
        header = b"P5" + sep + comment + str(width).encode() + sep + comment
        data = header + str(height).encode() + sep + b"255\n" + bytes(width * height)
    with Image.open(BytesIO(data)) as img:
        img.load()
        truth = (img.height, img.width)
    assert declared_image_shape(data) == truth == (height, width)
    assert declared_image_shape(b"GIF89a" + data[6:]) is None


def test_movingai_header_declaring_huge_dimensions_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "m.map"
    path.write_text("type octile\nheight 1000000\nwidth 1000000\nmap\n....\n")
    with pytest.raises(MapSizeError, match="exceeds the limit"):
        load_map(path, cell_size_m=1.0)


def test_occupancy_grid_declaring_huge_dimensions_is_refused() -> None:
    doc = {
        "format": "omniplan-map",
        "version": 1,
        "occupancy_grid": {"width": 10**6, "height": 10**6, "resolution_m": 0.05, "data": []},
    }
    out = run_bounded(
        f"from planner.maps import map_from_dict\nresult = map_from_dict({json.dumps(doc)})"
    )
    assert out.get("error") == "MapSizeError", out


# ---- deeply nested or huge JSON ---------------------------------------------------------------


@pytest.mark.parametrize("opener", [b"[", b'{"a":'])
def test_deeply_nested_json_is_a_format_error(opener: bytes) -> None:
    with pytest.raises(MapFormatError):
        map_from_json_bytes(opener * 200_000)


def test_json_that_is_not_utf8_or_not_json_is_a_format_error() -> None:
    for data in (b"\xff\xfe\x00", b"{" * 3, b'{"type": "FeatureCollection", "features": 7}'):
        with pytest.raises(MapError):
            map_from_json_bytes(data)


# ---- polygons with millions of vertices -------------------------------------------------------


def circle_ring(n: int, radius_m: float = 50.0) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ring = np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a)])
    return np.vstack([ring, ring[:1]])


def test_polygon_with_millions_of_vertices_is_refused_at_the_default_limit() -> None:
    out = run_bounded(
        """
        import numpy as np, shapely
        from planner.maps import Map
        a = np.linspace(0.0, 2.0 * np.pi, 2_100_000, endpoint=False)
        result = Map(boundary=shapely.Polygon(np.column_stack([50 * np.cos(a), 50 * np.sin(a)])))
        """
    )
    assert out.get("error") == "MapSizeError", out
    assert "2100001 polygon vertices" in out["message"]


def test_vertex_limit_counts_json_polygons() -> None:
    doc = square(200.0)
    doc["features"][0]["geometry"]["coordinates"] = [(circle_ring(20_000) + 100.0).tolist()]
    data = json.dumps(doc).encode()
    with pytest.raises(MapSizeError, match="20001 polygon vertices"):
        map_from_json_bytes(data, MapLimits(max_vertices=10_000))
    assert map_from_json_bytes(data).n_vertices == 20_001


# ---- extreme coordinates ----------------------------------------------------------------------


def test_a_1e12_m_map_is_refused() -> None:
    with pytest.raises(MapError, match="beyond"):
        map_from_dict(square(1e12))


def test_a_continent_sized_map_is_refused_by_its_extent() -> None:
    # Within the coordinate range, but no skeleton or sigma grid of it fits in bounded time.
    with pytest.raises(MapSizeError, match="max_extent_m"):
        map_from_dict(square(2e6, offset_m=-1e6))


def test_a_small_map_far_from_the_origin_is_refused() -> None:
    with pytest.raises(MapGeometryError, match="beyond"):
        map_from_dict(square(20.0, offset_m=1e12))


def test_overflowing_numbers_are_refused() -> None:
    doc = square(20.0)
    text = json.dumps(doc).replace("20.0", "1e999", 1)
    with pytest.raises(MapGeometryError, match="NaN or infinite"):
        map_from_json_bytes(text.encode())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    side=st.floats(1e-6, 1e14, allow_nan=False),
    offset=st.floats(-1e14, 1e14, allow_nan=False),
)
def test_any_square_is_a_bounded_map_or_a_map_error(side: float, offset: float) -> None:
    limits = MapLimits()
    try:
        m = map_from_dict(square(side, offset))
    except MapError as exc:
        assert str(exc)
        return
    minx, miny, maxx, maxy = m.boundary.bounds
    assert max(maxx - minx, maxy - miny) <= limits.max_extent_m
    assert max(abs(minx), abs(maxx), abs(miny), abs(maxy)) <= 1e7
    assert m.boundary.area > 0


def test_limit_is_configurable() -> None:
    assert map_from_dict(square(20.0)).boundary.area == pytest.approx(400.0)
    with pytest.raises(MapSizeError, match="20 m across"):
        Map(boundary=shapely.box(0, 0, 20, 20), limits=MapLimits(max_extent_m=10.0))


# ---- zero / negative / absurd resolution --------------------------------------------------------


@pytest.mark.parametrize("resolution", ["0", "0.0", "-0.05", ".nan", ".inf", "'0.05'", "[0.05]"])
def test_ros_resolution_must_be_positive_finite(tmp_path: Path, resolution: str) -> None:
    with pytest.raises(MapFormatError, match="resolution"):
        load_map(write_ros(tmp_path, ros_yaml(resolution=resolution)))


def test_ros_resolution_so_large_the_map_is_absurd_is_refused(tmp_path: Path) -> None:
    # 8 px at 1e7 m/px: 80 000 km across.
    with pytest.raises(MapError, match="m across|beyond"):
        load_map(write_ros(tmp_path, ros_yaml(resolution="10000000.0")))


def test_ros_resolution_so_small_the_map_vanishes_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MapError):
        load_map(write_ros(tmp_path, ros_yaml(resolution="1.0e-300".replace("e-", "e-"))))


@pytest.mark.parametrize("cell", [0.0, -3.0, math.nan, math.inf])
def test_movingai_cell_size_must_be_positive_finite(tmp_path: Path, cell: float) -> None:
    path = tmp_path / "m.map"
    path.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    with pytest.raises(MapError, match="cell"):
        load_map(path, cell_size_m=cell)


@pytest.mark.parametrize("res", [0, -0.05, "0.05", None, True])
def test_occupancy_grid_resolution_must_be_positive(res: object) -> None:
    doc = {
        "format": "omniplan-map",
        "version": 1,
        "occupancy_grid": {"width": 2, "height": 2, "resolution_m": res, "data": [0, 0, 0, 0]},
    }
    with pytest.raises(MapFormatError, match="resolution"):
        map_from_dict(doc)


@pytest.mark.parametrize("res", [0, -0.5, 1e999])
def test_localisation_grid_resolution_must_be_positive(res: float) -> None:
    doc = square(20.0)
    doc["properties"] = {"localisation": {"grid_resolution_m": res}}
    with pytest.raises(MapError, match="grid_resolution_m|infinite"):
        map_from_json_bytes(json.dumps(doc).encode())


# ---- file names ---------------------------------------------------------------------------------


def test_ros_image_outside_the_yaml_directory_gives_a_map_error_naming_no_path(
    tmp_path: Path,
) -> None:
    # A local YAML may name any image (the CLI user owns their files); the service never lets an
    # uploaded name reach the file system (tests/api/test_hardening.py). Here: no crash, no
    # absolute path echoed back.
    path = write_ros(tmp_path, ros_yaml(image="../../../../../../etc/passwd"))
    with pytest.raises(MapFormatError) as info:
        load_map(path)
    assert "/etc/" not in str(info.value)
