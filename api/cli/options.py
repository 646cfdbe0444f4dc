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
    """``X,Y[,YAW]`` (m, m, rad) → ``planner.routes.Pose``; a clear ``typer.BadParameter`` else."""
    from planner.routes import Pose, QueryError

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
    from planner.routes import Pose

    if not query or role not in query:
        raise typer.BadParameter(f"--{role} X,Y,YAW is required (this map suggests no query)")
    p = query[role]
    return Pose(float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0)))


def fail(message: str, code: int = 2) -> None:
    """Report one line on stderr and exit (2: bad input, 1: a valid query without an answer)."""
    typer.echo(f"{ERROR_PREFIX}{message.splitlines()[0] if message else 'failed'}", err=True)
    raise typer.Exit(code)
