"""``omniplan export``: a map's route graph (LIF, Nav2 route graph, GeoJSON) or a saved plan
(VDA 5050 order, nav_msgs/Path JSON, GeoJSON) written to a file (``-``: standard output).

What the input is comes from its content: a JSON object with a plan's ``status`` is a saved plan
(``omniplan plan --json > PLAN.json``); anything else is loaded as a map (own JSON, GeoJSON, ROS
yaml, Moving AI .map). Exit code 2 with one ``omniplan: error:`` line for bad input.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

import typer

from api.cli.options import CellSizeOption, NoCacheOption, fail

MAP_FORMATS = ("lif", "nav2-route", "geojson")
PLAN_FORMATS = ("vda5050", "nav-path", "geojson")


def _saved_plan(path: Path) -> dict[str, Any] | None:
    """The plan dict in ``path``, or ``None`` when the file is not a saved plan."""
    if path.suffix.lower() != ".json":
        return None
    try:
        doc = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if isinstance(doc, dict) and "status" in doc and "path" in doc:
        return doc
    return None


def _plan_export(plan: dict[str, Any], fmt: str, vda_version: str) -> dict[str, Any]:
    from api.exports.geojson import plan_to_geojson
    from api.exports.nav_path import plan_to_nav_path
    from api.exports.vda5050 import Vda5050Options, plan_to_order

    if fmt == "vda5050":
        options = Vda5050Options(version=vda_version)
        return plan_to_order(plan, timestamp=datetime.now(UTC), options=options)
    if fmt == "nav-path":
        return plan_to_nav_path(plan)
    return plan_to_geojson(plan)


def _map_export(source: Path, fmt: str, cell_size_m: float | None, use_cache: bool) -> dict:
    from api.cli.cmd_plan import cached_prepared
    from api.exports.route_graph import export_route_graph
    from dynamics import Vehicle
    from planner.maps import load_map

    m = load_map(source, cell_size_m=cell_size_m)
    prepared = cached_prepared(m, Vehicle(), use_cache)
    return export_route_graph(prepared, fmt, metadata=dict(m.metadata), timestamp=datetime.now(UTC))


def export_command(
    source: Annotated[
        Path,
        typer.Argument(
            metavar="MAP|PLAN.json",
            help="A map file (.json, .geojson, .yaml, .map) or a saved plan (plan --json).",
        ),
    ],
    out: Annotated[str, typer.Argument(metavar="OUT", help="Output file; '-' for stdout.")],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="Map: lif, nav2-route, geojson (the skeleton graph). "
            "Plan: vda5050, nav-path, geojson.",
        ),
    ],
    cell_size: CellSizeOption = None,
    vda_version: Annotated[
        str, typer.Option("--vda-version", help="VDA 5050 order version: 2.0 or 2.1.")
    ] = "2.1",
    no_cache: NoCacheOption = False,
) -> None:
    """Write a map's route graph or a saved plan in a fleet tool's format."""
    from api.exports import ExportError
    from planner.graph.skeleton import SkeletonError
    from planner.maps import MapError

    if not source.exists():
        fail(f"{str(source)!r} does not exist")
    plan = _saved_plan(source)
    allowed = PLAN_FORMATS if plan is not None else MAP_FORMATS
    if fmt not in allowed:
        what = "a saved plan" if plan is not None else "a map"
        fail(f"--format {fmt!r} does not apply to {what}; use one of {', '.join(allowed)}")
    try:
        if plan is not None:
            doc = _plan_export(plan, fmt, vda_version)
        else:
            doc = _map_export(source, fmt, cell_size, use_cache=not no_cache)
    except (ExportError, MapError, SkeletonError, ValueError, OSError) as exc:
        fail(str(exc))
    text = json.dumps(doc, indent=1)
    if out == "-":
        typer.echo(text)
        return
    try:
        Path(out).write_text(text + "\n")
    except OSError as exc:
        fail(f"cannot write {out!r}: {exc.strerror}")
    typer.echo(f"{fmt} written to {out}", err=True)


def register(app: typer.Typer) -> None:
    """Add ``export`` to the ``omniplan`` app."""
    app.command("export")(export_command)
