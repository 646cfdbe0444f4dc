"""``omniplan plan``: the fastest verified non-rollover path of a query, as a summary or JSON.

Exit codes: 0 a verified path; 1 a valid query without one (``no_path``, ``no_safe_speed``); 2 bad
input (map, pose, options), reported as one line on stderr. The per-map work (territory, weighted
skeleton) is cached under ``$XDG_CACHE_HOME/omniplan`` (``--no-cache`` to skip), so repeated
queries on a map answer in about a second.
"""

from __future__ import annotations

import json
import math
import os
import pickle
from pathlib import Path
from typing import Annotated, Any

import typer

from api.cli.options import (
    CellSizeOption,
    ExampleOption,
    GoalOption,
    KeepoutMaskOption,
    MapArgument,
    MaxSpeedOption,
    NoCacheOption,
    PlotOption,
    SpeedFilterOption,
    SpeedMaskOption,
    StartOption,
    UnknownFreeOption,
    VehicleOption,
    check_max_speed,
    fail,
    flag,
    load_query_map,
    load_vehicle,
    query_poses,
    require_one_map,
    with_masks,
)
from api.cli.progress import slow_step


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "omniplan"


def cached_prepared(m: Any, vehicle: Any, use_cache: bool) -> Any:
    """``prepare_map`` result, from the on-disk cache when it holds one for this map + vehicle."""
    from planner.maps import LocalisationSettings, map_content_hash
    from planner.pipeline import PreparedMap, prepare_map
    from planner.prepared_key import prepared_key

    settings = m.localisation or LocalisationSettings()
    key = prepared_key(map_content_hash(m), vehicle, settings)
    path = _cache_dir() / f"prepared-{key[:32]}.pkl"
    if use_cache and path.is_file():
        try:
            # Written by this command into the user's own cache directory.
            prepared = pickle.loads(path.read_bytes())  # noqa: S301
            if isinstance(prepared, PreparedMap):
                return prepared
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError):
            pass
    with slow_step("preparing the map (territory, skeleton, weights)"):
        prepared = prepare_map(m, vehicle, settings)
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(prepared, protocol=pickle.HIGHEST_PROTOCOL))
            tmp.replace(path)
        except OSError:
            pass  # a read-only home only costs the next query the preparation again
    return prepared


def _summary(result: Any) -> str:
    lines = [f"status: {result.status}"]
    if result.reason:
        lines.append(f"reason: {result.reason}")
    if result.vehicle:
        lines.append(
            f"vehicle: {result.vehicle['name']} (sha256 {result.vehicle['content_hash'][:12]})"
        )
    if result.status == "ok":
        where = result.min_vertical_force_xy
        lines += [
            f"duration: {result.duration_s:.2f} s (profile lower bound "
            f"{result.lower_bound_s:.2f} s, verified by "
            f"{result.verification.controller} closed loop, "
            f"{result.verification.method} tightening)",
            f"length: {result.length_m:.2f} m",
            f"min vertical force: {result.min_vertical_force_n:.1f} N at "
            f"({where[0]:.2f}, {where[1]:.2f}) m, t = {result.min_vertical_force_time_s:.2f} s "
            f"(F_safe {result.f_safe_n:.1f} N)",
            f"traction use: max {result.max_traction_use:.2f} of μ F_z, "
            f"slip {result.slip_time_s:.3f} s",
            f"tracking error: max {1000 * result.max_tracking_error_m:.1f} mm; "
            f"min clearance {result.min_clearance_m:.2f} m",
            f"heading: {result.heading_mode} "
            f"(offset {math.degrees(result.heading_offset_rad):.0f}°)",
            _geometry_line(result),
        ]
    if result.candidates:
        lines.append("candidates:")
        for c in (cand.to_dict() for cand in result.candidates):
            lb = "-" if c["lower_bound_s"] is None else f"{c['lower_bound_s']:.2f} s"
            vt = (
                "-" if c.get("verified_duration_s") is None else f"{c['verified_duration_s']:.2f} s"
            )
            why = "" if c["chosen"] else f" — {c['rejected_reason']}"
            lines.append(
                f"  #{c['rank']} {c['status']:<13} length {c['length_m']:.1f} m, "
                f"lower bound {lb}, verified {vt}{why}"
            )
    if result.stage_times_s:
        stages = ", ".join(f"{k} {v:.3f}" for k, v in result.stage_times_s.items())
        lines.append(f"stage times (s): {stages}")
    return "\n".join(lines)


def _geometry_line(result: Any) -> str:
    if result.geometry == "time" and result.geometry_saved_s is not None:
        return (
            f"geometry: time (bent inside the territory; profile lower bound "
            f"{result.geometry_saved_s:.2f} s below the skeleton route's "
            f"{result.skeleton_lower_bound_s:.2f} s)"
        )
    return "geometry: clearance (the skeleton route's spline)"


KOption = Annotated[int, typer.Option("--k", help="Number of candidate routes.", min=1, max=50)]
ControllerOption = Annotated[
    str, typer.Option("--controller", help="Verifying controller: pid, rfpt5, rfpt6.")
]
BurdenOption = Annotated[bool, flag("--burden/--no-burden", help="Verify with the coupled burden.")]
FSafeOption = Annotated[
    float | None, typer.Option("--f-safe", help="Minimum vertical force per wheel (N).")
]
MuOption = Annotated[float | None, typer.Option("--mu", help="Traction coefficient.")]
RobustOption = Annotated[
    str | None, typer.Option("--robust", help="Scenario set every plan must pass.")
]
GeometryOption = Annotated[
    str,
    typer.Option(
        "--geometry",
        help="time: bend each route inside the territory for traversal time; "
        "clearance: keep the skeleton's centre line.",
    ),
]
ClearanceWeightOption = Annotated[
    float,
    typer.Option(
        "--clearance-weight",
        help="With --geometry time: pull back to the centre line (1/m², 0 = time only).",
    ),
]


def _emit(result: Any, prepared: Any, plot: Path | None, as_json: bool) -> None:
    """Write the plot, print the summary or JSON; exit 1 without a verified path."""
    if plot is not None:
        from api.exports.plot import plot_result

        try:
            plot_result(plot, result, prepared)
        except OSError as exc:
            fail(f"cannot write plot {str(plot)!r}: {exc.strerror}")
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
    else:
        typer.echo(_summary(result))
        if plot is not None:
            typer.echo(f"plot written to {plot}")
    if result.status != "ok":
        raise typer.Exit(1)


def plan_command(
    map_path: MapArgument = None,
    start: StartOption = "",
    goal: GoalOption = "",
    example: ExampleOption = False,
    as_json: Annotated[bool, flag("--json", help="Print the PlanResult JSON.")] = False,
    plot: PlotOption = None,
    cell_size: CellSizeOption = None,
    k: KOption = 5,
    controller: ControllerOption = "rfpt6",
    burden: BurdenOption = True,
    f_safe: FSafeOption = None,
    mu: MuOption = None,
    robust: RobustOption = None,
    geometry: GeometryOption = "time",
    clearance_weight: ClearanceWeightOption = 0.0,
    no_cache: NoCacheOption = False,
    vehicle: VehicleOption = None,
    max_speed: MaxSpeedOption = None,
    unknown_is_free: UnknownFreeOption = False,
    keepout_mask: KeepoutMaskOption = None,
    speed_mask: SpeedMaskOption = None,
    speed_filter: SpeedFilterOption = None,
) -> None:
    """Fastest non-rollover path from START to GOAL, verified by closed-loop simulation."""
    from api.compile_notice import expect_planning
    from planner.graph.skeleton import SkeletonError
    from planner.maps import MapError
    from planner.pipeline import PlanOptions, PlanTimeoutError, plan_prepared
    from planner.types import QueryError

    expect_planning()  # a first run's compile helper, forked with the planner imported

    try:
        require_one_map(map_path, example)
        profile = load_vehicle(vehicle)
        options = PlanOptions(
            vehicle=profile,
            max_speed_mps=check_max_speed(max_speed),
            k=k,
            controller=controller,
            burden=burden,
            f_safe_n=f_safe,
            mu=mu,
            robust=robust,
            geometry=geometry,
            clearance_weight=clearance_weight,
        )
        m = load_query_map(map_path, example, cell_size, unknown_is_free)
        m = with_masks(m, keepout_mask, speed_mask, speed_filter, profile.vehicle)
        prepared = cached_prepared(m, profile.vehicle, use_cache=not no_cache)
        start_pose, goal_pose = query_poses(start, goal, prepared.example_query)
        with slow_step("planning (candidates, speed profiles, closed-loop verification)"):
            result = plan_prepared(prepared, start_pose, goal_pose, options)
    except typer.BadParameter as exc:
        fail(str(exc))
    except (QueryError, MapError, SkeletonError, PlanTimeoutError, ValueError, OSError) as exc:
        fail(str(exc))
    _emit(result, prepared, plot, as_json)


def register(app: typer.Typer) -> None:
    """Add ``plan`` to the ``omniplan`` app."""
    app.command("plan")(plan_command)
