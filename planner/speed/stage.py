"""The speed stage of a query: per candidate spline, the fastest yaw law and its untightened
time-optimal profile, whose duration is the candidate's lower bound T_lb (DESIGN §4.6)."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import shapely

from dynamics.vehicle import Vehicle
from planner.path.heading import Heading, heading_options
from planner.path.path_cache import CachedPath
from planner.space.clearance import path_clearance
from planner.speed.profile import ProfileInfeasibleError, time_optimal_profile
from planner.types import Pose

if TYPE_CHECKING:
    from planner.result import CandidatePlan

#: Longest traversal time verified (s): verifying a longer one simulates more than this horizon
#: at 1 ms steps per scenario.
MAX_SIMULATION_HORIZON_S = 600.0


def choose_heading(
    path: CachedPath,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    mode: str = "auto",
    ds_m: float = 0.3,
) -> tuple[Heading, float]:
    """The yaw law that makes ``path`` fastest, by the profile time on a coarse grid.

    Returns:
        ``(heading, coarse profile time in s)``.

    Raises:
        ProfileInfeasibleError: no yaw law admits any motion.
    """
    symmetric = vehicle.payload_offset_m == (0.0, 0.0)
    options = heading_options(path, start.yaw_rad, goal.yaw_rad, n_offsets=6, symmetric=symmetric)
    if mode == "tangent":
        options = [h for h in options if h.mode == "tangent"]
    elif mode == "fixed":
        options = [h for h in options if h.mode == "fixed"]
    best: tuple[Heading, float] | None = None
    last_error: ProfileInfeasibleError | None = None
    for h in options:
        try:
            t = time_optimal_profile(path, h, vehicle, ds_m=ds_m, dense=False).duration_s
        except ProfileInfeasibleError as exc:
            last_error = exc
            continue
        if best is None or t < best[1]:
            best = (h, t)
    if best is None:
        raise last_error or ProfileInfeasibleError("no yaw law admits any motion", 0.0)
    return best


def profile_candidate(
    record: CandidatePlan,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    heading_mode: str,
    heading_ds_m: float,
    ds_m: float,
    geometry: shapely.Geometry,
    boundary: shapely.Geometry | None = None,
) -> CandidatePlan:
    """``record`` (with a spline) with its clearance, yaw law and untightened profile, or with the
    reason it has none. ``heading_ds_m`` (m) is the grid of the yaw search, ``ds_m`` (m) that of
    the profile; ``boundary``: ``planner.space.clearance.prepared_boundary(geometry)``. A record
    without a spline is returned as it is."""
    if record.spline is None:
        return record
    cached = CachedPath(record.spline)
    clearance, cmin = path_clearance(record.spline, geometry, boundary)
    record = replace(record, path=cached, clearance=clearance, min_clearance_m=cmin)
    try:
        heading, _ = choose_heading(cached, start, goal, vehicle, heading_mode, heading_ds_m)
        prof = time_optimal_profile(cached, heading, vehicle, ds_m=ds_m)
    except ProfileInfeasibleError as exc:
        return replace(record, reason=exc.reason)
    if prof.duration_s > MAX_SIMULATION_HORIZON_S:
        why = f"traversal time over the simulation horizon of {MAX_SIMULATION_HORIZON_S:g} s"
        return replace(record, reason=why)
    return replace(record, heading=heading, profile=prof)
