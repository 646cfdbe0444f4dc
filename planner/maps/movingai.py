"""Moving AI benchmark grids (``.map``) and scenario files (``.scen``).

``.map``: a header ``type <name>``, ``height H``, ``width W``, ``map``, then H rows of W characters;
passable ``.`` ``G`` ``S``, blocked ``@`` ``O`` ``T`` ``W``. Cells have no metric size, so a cell
size in metres is required. Grid row 0 is the top row; the map frame puts the lower-left corner of
the grid at (0, 0) with y up, so cell (column c, row r) has its centre at
``x = (c + 0.5)·cell``, ``y = (H − r − 0.5)·cell``.

For the shared ``warehouse-10-20-10-2-1`` map, whose aisles are one cell wide, the recommended cell
size is ``WAREHOUSE_CELL_SIZE_M`` = 3.0 m: a one-cell aisle is then 3.0 m wide, wider than the seed
vehicle's 2R = 2.31 m plus twice the default constant localisation error (2 × 0.1 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.maps.errors import MapFormatError
from planner.maps.grid import OccupancyGrid, check_grid_size, map_from_grid
from planner.maps.model import Map, MapLimits

WAREHOUSE_CELL_SIZE_M = 3.0
PASSABLE = frozenset(".GS")
BLOCKED = frozenset("@OTW")


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MapFormatError(f"file {str(path)!r} does not exist") from None
    except OSError as exc:
        raise MapFormatError(f"cannot read {str(path)!r}: {exc.strerror}") from None
    try:
        return data.decode("ascii")
    except UnicodeDecodeError:
        raise MapFormatError(f"{path.name}: Moving AI files must be ASCII text") from None


def _header_int(line: str, key: str, name: str) -> int:
    parts = line.split()
    if len(parts) != 2 or parts[0].lower() != key:
        raise MapFormatError(f"{name}: expected header line '{key} <number>', got {line[:40]!r}")
    try:
        value = int(parts[1])
    except ValueError:
        raise MapFormatError(f"{name}: '{key}' must be an integer, got {parts[1][:20]!r}") from None
    if value < 1:
        raise MapFormatError(f"{name}: '{key}' must be >= 1, got {value}")
    return value


def parse_movingai(text: str, name: str = "map", limits: MapLimits | None = None) -> np.ndarray:
    """Passable cells of a Moving AI map. Shape (H, W) bool, row 0 at the top.

    Raises:
        MapFormatError: missing/mismatched header, wrong row count or length, unknown characters.
    """
    limits = limits or MapLimits()
    lines = text.splitlines()
    if len(lines) < 4 or not lines[0].lower().startswith("type"):
        raise MapFormatError(
            f"{name}: a Moving AI map starts with 'type', 'height', 'width', 'map'"
        )
    height = _header_int(lines[1], "height", name)
    width = _header_int(lines[2], "width", name)
    if lines[3].strip().lower() != "map":
        raise MapFormatError(f"{name}: the 4th line must be 'map', got {lines[3][:40]!r}")
    check_grid_size((height, width), limits)
    rows = lines[4:]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != height:
        raise MapFormatError(f"{name}: header says height {height} but {len(rows)} rows follow")
    bad_len = [i for i, r in enumerate(rows) if len(r) != width]
    if bad_len:
        i = bad_len[0]
        raise MapFormatError(
            f"{name}: header says width {width} but row {i} has {len(rows[i])} characters"
        )
    chars = np.frombuffer("".join(rows).encode("ascii"), dtype="S1").reshape(height, width)
    passable = np.isin(chars, [c.encode() for c in PASSABLE])
    blocked = np.isin(chars, [c.encode() for c in BLOCKED])
    unknown = ~(passable | blocked)
    if unknown.any():
        r, c = np.argwhere(unknown)[0]
        raise MapFormatError(
            f"{name}: unknown terrain {chars[r, c].decode()!r} at row {r}, column {c}; "
            "passable are . G S, blocked are @ O T W"
        )
    return passable


def _check_cell_size(cell_size_m: float | None) -> float:
    if cell_size_m is None:
        raise MapFormatError(
            "Moving AI maps have no metric scale: give cell_size_m / --cell-size in metres "
            f"(for the shared warehouse {WAREHOUSE_CELL_SIZE_M} m fits the seed vehicle)"
        )
    if isinstance(cell_size_m, bool) or not (
        isinstance(cell_size_m, int | float) and math.isfinite(cell_size_m) and cell_size_m > 0
    ):
        raise MapFormatError(f"cell size must be a positive number of metres, got {cell_size_m!r}")
    return float(cell_size_m)


def load_movingai_grid(
    path: str | Path, cell_size_m: float | None, limits: MapLimits | None = None
) -> OccupancyGrid:
    """The occupancy grid of a Moving AI ``.map`` with ``cell_size_m`` metres per cell."""
    path = Path(path)
    cell = _check_cell_size(cell_size_m)
    passable = parse_movingai(_read_text(path), path.name, limits)
    return OccupancyGrid(
        free=passable, resolution_m=cell, origin_xy_m=(0.0, 0.0), occupied=~passable
    )


def load_movingai_map(
    path: str | Path, cell_size_m: float | None, limits: MapLimits | None = None
) -> Map:
    """A ``Map`` from a Moving AI ``.map`` (lower-left grid corner at the map-frame origin)."""
    path = Path(path)
    grid = load_movingai_grid(path, cell_size_m, limits)
    meta = {"source": {"format": "movingai", "file": path.name, "cell_size_m": grid.resolution_m}}
    return map_from_grid(grid, name=path.stem, limits=limits, metadata=meta)


@dataclass(frozen=True)
class ScenarioQuery:
    """One Moving AI scenario line, with its start/goal converted to metres (cell centres, y up).

    Attributes:
        bucket: the scenario bucket number.
        map_name: the ``.map`` file the line refers to.
        width_cells, height_cells: map size stated by the line.
        start_cell, goal_cell: (column, row), row 0 at the top.
        optimal_length_cells: the benchmark's optimal octile length (cells).
        start_xy_m, goal_xy_m: cell centres in the map frame (m).
        optimal_length_m: optimal length × cell size (m).
    """

    bucket: int
    map_name: str
    width_cells: int
    height_cells: int
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    optimal_length_cells: float
    start_xy_m: tuple[float, float]
    goal_xy_m: tuple[float, float]
    optimal_length_m: float


def cell_centre_m(col: int, row: int, height_cells: int, cell_size_m: float) -> tuple[float, float]:
    """Map-frame centre (m) of Moving AI cell (column, row from the top)."""
    return ((col + 0.5) * cell_size_m, (height_cells - row - 0.5) * cell_size_m)


def load_scenarios(
    path: str | Path, cell_size_m: float = WAREHOUSE_CELL_SIZE_M, max_queries: int = 1_000_000
) -> list[ScenarioQuery]:
    """The queries of a Moving AI ``.scen`` file (``version 1`` header, 9 tab-separated columns).

    Raises:
        MapFormatError: bad header, wrong column count, non-numbers, cells outside the map.
    """
    path = Path(path)
    cell = _check_cell_size(cell_size_m)
    lines = [ln for ln in _read_text(path).splitlines() if ln.strip()]
    if not lines or not lines[0].lower().startswith("version"):
        raise MapFormatError(f"{path.name}: a .scen file starts with 'version 1'")
    if len(lines) - 1 > max_queries:
        raise MapFormatError(f"{path.name}: more than {max_queries} queries; split the file")
    out = []
    for no, line in enumerate(lines[1:], start=2):
        cols = line.split("\t") if "\t" in line else line.split()
        if len(cols) != 9:
            raise MapFormatError(f"{path.name} line {no}: expected 9 columns, got {len(cols)}")
        try:
            bucket, w, h, sx, sy, gx, gy = (int(cols[i]) for i in (0, 2, 3, 4, 5, 6, 7))
            optimal = float(cols[8])
        except ValueError:
            raise MapFormatError(f"{path.name} line {no}: non-numeric field") from None
        if not math.isfinite(optimal) or optimal < 0:
            raise MapFormatError(f"{path.name} line {no}: optimal length must be finite and >= 0")
        if w < 1 or h < 1 or not (0 <= sx < w and 0 <= gx < w and 0 <= sy < h and 0 <= gy < h):
            raise MapFormatError(
                f"{path.name} line {no}: start/goal cell outside the {w} × {h} map"
            )
        out.append(
            ScenarioQuery(
                bucket=bucket,
                map_name=cols[1],
                width_cells=w,
                height_cells=h,
                start_cell=(sx, sy),
                goal_cell=(gx, gy),
                optimal_length_cells=optimal,
                start_xy_m=cell_centre_m(sx, sy, h, cell),
                goal_xy_m=cell_centre_m(gx, gy, h, cell),
                optimal_length_m=optimal * cell,
            )
        )
    return out
