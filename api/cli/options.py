"""Arguments and helpers shared by the query commands (``plan``, ``routes``).

Not a ``cmd_*`` module, so it registers no command of its own.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

MapArgument = Annotated[
    Path | None, typer.Argument(metavar="MAP", help="Map file (.json, .geojson, .yaml, .map).")
]
StartOption = Annotated[str, typer.Option("--start", help="Start pose X,Y,YAW (m, m, rad).")]
GoalOption = Annotated[str, typer.Option("--goal", help="Goal pose X,Y,YAW (m, m, rad).")]
PlotOption = Annotated[Path | None, typer.Option("--plot", help="Write a PNG plot here.")]
CellSizeOption = Annotated[
    float | None, typer.Option("--cell-size", help="Metres per cell of a Moving AI map.")
]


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


def fail(message: str, code: int = 2) -> None:
    """Report one line on stderr and exit (2: bad input, 1: a valid query without an answer)."""
    typer.echo(f"error: {message.splitlines()[0] if message else 'failed'}", err=True)
    raise typer.Exit(code)
