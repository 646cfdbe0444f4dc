"""``omniplan routes``: the diverse candidate routes of a query, smoothed, as a table, JSON or plot.

Exit codes: 0 candidates found; 1 no path (valid start and goal that are not connected); 2 bad
input (map, pose, options), reported as one line on stderr.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer

from api.cli.options import (
    CellSizeOption,
    GoalOption,
    KeepoutMaskOption,
    MapArgument,
    MaxSpeedOption,
    PlotOption,
    SpeedFilterOption,
    SpeedMaskOption,
    StartOption,
    UnknownFreeOption,
    VehicleOption,
    check_max_speed,
    example_pose,
    fail,
    flag,
    load_vehicle,
    parse_pose,
    with_masks,
)

#: Spacing (m) of the spline samples written as ``points``.
POINT_SPACING_M = 0.1


def _candidate_json(candidate, territory_geometry, margin_m: float) -> dict[str, Any]:
    """One candidate as DESIGN §5's JSON: points are dense samples of its spline."""
    import numpy as np

    from planner.graph.skeleton import boundary_distance
    from planner.path.splines import SplineError, fit_spline

    try:
        spline = fit_spline(candidate.points, territory_geometry, margin_m, candidate.clearance_m)
        points = spline.sample(POINT_SPACING_M)
        smoothed = True
        nurbs = spline.to_nurbs().to_dict()
        kappa = float(np.max(np.abs(spline.curvature(spline.sample_s(POINT_SPACING_M)))))
    except SplineError:
        points, smoothed, nurbs, kappa = candidate.points, False, None, None
    clearance = boundary_distance(territory_geometry, points)
    length = float(np.sum(np.hypot(*np.diff(points, axis=0).T)))
    return {
        "points": points.round(4).tolist(),
        "length_m": length,
        "min_clearance_m": float(clearance.min()),
        "weight_s": float(candidate.weight_s),
        "route_length_m": float(candidate.length_m),
        "route_min_clearance_m": float(candidate.min_clearance_m),
        "max_curvature_1pm": kappa,
        "smoothed": smoothed,
        "nodes": [int(n) for n in candidate.nodes],
        "nurbs": nurbs,
    }


def _plot(path: Path, territory, graph, candidates: list[dict], start, goal) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection

    from api.exports.plot import MapLayers, draw_layers

    fig, ax = plt.subplots(figsize=(10, 7))
    # the plan plot's layers and tints (skeleton drawn here by clearance instead)
    draw_layers(
        ax,
        MapLayers(
            territory=territory.geometry,
            ezone=getattr(territory, "ezone", None),
            obstacles=getattr(territory, "obstacles", None),
            boundary=getattr(territory, "boundary", None),
        ),
    )
    segs, cols = [], []
    for _, _, d in graph.edges(data=True):
        xy, c = d["polyline"], d["clearance_m"]
        segs.extend(np.stack([xy[:-1], xy[1:]], axis=1))
        cols.extend(0.5 * (c[:-1] + c[1:]))
    if segs:
        lc = LineCollection(segs, array=np.asarray(cols), cmap="viridis", lw=1.5, zorder=2)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="skeleton clearance (m)")
    for i, c in enumerate(candidates):
        p = np.asarray(c["points"])
        ax.plot(
            p[:, 0],
            p[:, 1],
            lw=2.2 if i == 0 else 1.3,
            zorder=3,
            label=f"#{i + 1}: {c['weight_s']:.1f} s, {c['length_m']:.1f} m, "
            f"clearance {c['min_clearance_m']:.2f} m",
        )
    ax.plot(start.x_m, start.y_m, "o", color="tab:green", zorder=4, label="start")
    ax.plot(goal.x_m, goal.y_m, "*", color="tab:red", ms=12, zorder=4, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    # below the map, so it never covers the start or the goal
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8, frameon=False)
    ax.set_title("omniplan routes: territory, skeleton (by clearance), candidates")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def routes_command(
    map_path: MapArgument = None,
    start: StartOption = "",
    goal: GoalOption = "",
    example: Annotated[
        bool, flag("--example", help="Use the bundled example map (and its query).")
    ] = False,
    k: Annotated[int, typer.Option("--k", help="Number of candidates.", min=1, max=50)] = 5,
    as_json: Annotated[bool, flag("--json", help="Print JSON (DESIGN §5).")] = False,
    plot: PlotOption = None,
    cell_size: CellSizeOption = None,
    margin: Annotated[
        float, typer.Option("--margin", help="Distance (m) splines keep from the E-zone.")
    ] = 0.1,
    vehicle_file: VehicleOption = None,
    max_speed: MaxSpeedOption = None,
    unknown_is_free: UnknownFreeOption = False,
    keepout_mask: KeepoutMaskOption = None,
    speed_mask: SpeedMaskOption = None,
    speed_filter: SpeedFilterOption = None,
) -> None:
    """Diverse candidate routes from START to GOAL over the map's skeleton, smoothed by splines."""
    from planner.graph.candidates import NoPath, QueryError, find_candidates, weight_graph
    from planner.graph.skeleton import SkeletonError, build_skeleton
    from planner.maps import MapError, load_example, load_map
    from planner.space.ezone import territory as make_territory

    try:
        if example == (map_path is not None):
            raise typer.BadParameter("give either a MAP file or --example")
        if not (math.isfinite(margin) and margin >= 0.0):
            raise typer.BadParameter(f"--margin must be a non-negative length, got {margin}")
        start_pose = parse_pose(start, "--start") if start else None
        goal_pose = parse_pose(goal, "--goal") if goal else None
        vehicle = load_vehicle(vehicle_file).vehicle
        if check_max_speed(max_speed) is not None:
            # The routing weights (time to drive an edge) honour the cap.
            op = vehicle.operating
            cap = min(op.speed_cap_mps, max_speed)
            vehicle = replace(vehicle, operating=replace(op, max_speed_mps=cap))
        m = load_example() if example else load_map(map_path, cell_size, None, unknown_is_free)
        # The map's suggested query fills what is not given, as ``plan`` does.
        suggested = m.metadata.get("example_query")
        start_pose = start_pose or example_pose(suggested, "start")
        goal_pose = goal_pose or example_pose(suggested, "goal")
    except typer.BadParameter as exc:
        fail(str(exc))
    except (MapError, ValueError, OSError) as exc:
        fail(str(exc))
    try:
        m = with_masks(m, keepout_mask, speed_mask, speed_filter, vehicle)
        terr = make_territory(m, vehicle)
        if terr.geometry.is_empty:
            fail("the map has no useful territory for this vehicle (everything is E-zone)")
        graph = weight_graph(build_skeleton(terr.geometry), vehicle)
        candidates = find_candidates(graph, terr, start_pose, goal_pose, vehicle, k=k)
    except NoPath as exc:
        if as_json:
            typer.echo(json.dumps({"status": "no_path", "reason": exc.reason, "candidates": []}))
        else:
            typer.echo(f"omniplan: no path: {exc.reason}", err=True)
        raise typer.Exit(1) from None
    except QueryError as exc:
        fail(str(exc))
    except (MapError, SkeletonError, ValueError, OSError) as exc:
        fail(str(exc))
    rows = [_candidate_json(c, terr.geometry, margin) for c in candidates]
    if plot is not None:
        try:
            _plot(plot, terr, graph, rows, start_pose, goal_pose)
        except OSError as exc:
            fail(f"cannot write plot {str(plot)!r}: {exc.strerror}")
    if as_json:
        typer.echo(json.dumps({"status": "ok", "candidates": rows}))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{len(rows)} candidate route(s)")
    for col in ("#", "weight (s)", "length (m)", "min clearance (m)", "max curvature (1/m)"):
        table.add_column(col, justify="right")
    for i, r in enumerate(rows, start=1):
        kappa = "-" if r["max_curvature_1pm"] is None else f"{r['max_curvature_1pm']:.3f}"
        table.add_row(
            str(i),
            f"{r['weight_s']:.2f}",
            f"{r['length_m']:.2f}",
            f"{r['min_clearance_m']:.3f}",
            kappa,
        )
    Console().print(table)
    if plot is not None:
        typer.echo(f"plot written to {plot}")


def register(app: typer.Typer) -> None:
    """Add ``routes`` to the ``omniplan`` app."""
    app.command("routes")(routes_command)
