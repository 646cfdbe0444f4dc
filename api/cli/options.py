"""Arguments and helpers shared by the query commands (``plan``, ``routes``).

Not a ``cmd_*`` module, so it registers no command of its own.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

#: The one prefix of every error line the CLI prints.
ERROR_PREFIX = "omniplan: error: "

MapArgument = Annotated[
    Path | None, typer.Argument(metavar="MAP", help="Map file (.json, .geojson, .yaml, .map).")
]
StartOption = Annotated[str, typer.Option("--start", help="Start pose X,Y,YAW (m, m, rad).")]
GoalOption = Annotated[str, typer.Option("--goal", help="Goal pose X,Y,YAW (m, m, rad).")]
PlotOption = Annotated[Path | None, typer.Option("--plot", help="Write a PNG plot here.")]
NoCacheOption = Annotated[
    bool,
    typer.Option("--no-cache", help="Do not read or write the per-map cache.", metavar=""),
]
CellSizeOption = Annotated[
    float | None, typer.Option("--cell-size", help="Metres per cell of a Moving AI map.")
]


def flag(*names: str, help: str) -> Any:  # noqa: A002 - typer's own keyword
    """A boolean option shown without a ``<bool>`` type column in the help."""
    return typer.Option(*names, help=help, metavar="")


def parse_pose(text: str, option: str) -> Any:
    """``X,Y[,YAW]`` (m, m, rad) → ``planner.types.Pose``; a clear ``typer.BadParameter`` else."""
    from planner.types import Pose, QueryError

    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise typer.BadParameter(
            f"{option} must be X,Y,YAW (metres, metres, radians), got {text!r}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise typer.BadParameter(f"{option} must be numbers X,Y,YAW, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(f"{option} must be finite numbers, got {text!r}")
    try:
        return Pose(*values)
    except QueryError as exc:
        raise typer.BadParameter(f"{option}: {exc}") from None


def example_pose(query: dict | None, role: str) -> Any:
    """The ``role`` (start or goal) pose of a map's suggested query (``metadata.example_query``)."""
    from planner.types import Pose

    if not query or role not in query:
        raise typer.BadParameter(f"--{role} X,Y,YAW is required (this map suggests no query)")
    p = query[role]
    return Pose(float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0)))


def fail(message: str, code: int = 2) -> None:
    """Report one line on stderr and exit (2: bad input, 1: a valid query without an answer)."""
    typer.echo(f"{ERROR_PREFIX}{message.splitlines()[0] if message else 'failed'}", err=True)
    raise typer.Exit(code)


VehicleOption = Annotated[
    Path | None,
    typer.Option(
        "--vehicle",
        help="Vehicle profile (YAML or JSON: name, vehicle, payload, limits); default the seed's.",
    ),
]
MaxSpeedOption = Annotated[
    float | None,
    typer.Option("--max-speed", help="Speed cap (m/s) on top of the vehicle's max_speed_mps."),
]
UnknownFreeOption = Annotated[
    bool,
    typer.Option(
        "--unknown-is-free", help="Occupancy grids: treat unknown cells as free.", metavar=""
    ),
]


def load_vehicle(path: Path | None, label: str = "--vehicle ") -> Any:
    """The ``dynamics.profile.VehicleProfile`` of ``--vehicle`` (the seed's when not given);
    a bad file is a ``typer.BadParameter`` naming the field."""
    from dynamics.profile import ProfileError, load_profile, seed_profile

    if path is None:
        return seed_profile()
    try:
        return load_profile(str(path))
    except ProfileError as exc:
        raise typer.BadParameter(f"{label}{path}: {exc}") from None


def check_max_speed(value: float | None) -> float | None:
    """``--max-speed`` as given, or a ``typer.BadParameter`` unless finite and > 0."""
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise typer.BadParameter(f"--max-speed must be a finite speed > 0 m/s, got {value}")
    return value


KeepoutMaskOption = Annotated[
    Path | None,
    typer.Option("--keepout-mask", help="Nav2 keepout filter mask (map_server .yaml + image)."),
]
SpeedMaskOption = Annotated[
    Path | None,
    typer.Option("--speed-mask", help="Nav2 speed filter mask (map_server .yaml + image)."),
]
SpeedFilterOption = Annotated[
    Path | None,
    typer.Option(
        "--speed-filter",
        help="Nav2 costmap_filter_info_server params .yaml of the speed mask (type 1 = percent, "
        "2 = m/s; base; multiplier). Default: type 1, base 100, multiplier -1 (Nav2's tutorial).",
    ),
]


def with_masks(
    m: Any, keepout: Path | None, speed: Path | None, speed_filter: Path | None, vehicle: Any
) -> Any:
    """``m`` with the site rules of Nav2 filter masks given on the command line. A percent
    speed mask is read against the vehicle's top speed (its speed cap, else the wheel speed)."""
    from planner.maps.nav2_masks import FilterInfo, read_filter_info, with_filter_masks

    masks: list[tuple[Path, Any]] = []
    if keepout is not None:
        masks.append((keepout, FilterInfo(0)))
    if speed is not None:
        info = read_filter_info(speed_filter) if speed_filter else FilterInfo(1, 100.0, -1.0)
        masks.append((speed, info))
    elif speed_filter is not None:
        raise typer.BadParameter("--speed-filter needs --speed-mask")
    if not masks:
        return m
    top = min(vehicle.operating.speed_cap_mps, vehicle.wheel_speed_max_mps)
    return with_filter_masks(m, masks, robot_max_speed_mps=top)
