"""The speed stage of a query: per path of a candidate, the fastest yaw law on a coarse grid and
its untightened time-optimal profile, whose duration is the path's lower bound T_lb (DESIGN §4.6).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from typing import TYPE_CHECKING

from dynamics.vehicle import Vehicle
from planner.path.heading import ArcLengthPath, Heading, heading_options, make_heading
from planner.path.path_cache import CachedPath
from planner.path.splines import PathSpline
from planner.path.stage import bent_spline
from planner.speed.caps import SpeedZones
from planner.speed.profile import (
    Profile,
    ProfileInfeasibleError,
    grid_only_durations,
    ranking_grid,
    time_optimal_profile,
)
from planner.types import Pose

if TYPE_CHECKING:
    from planner.budget import Clock
    from planner.path.variants import PathVariants
    from planner.result import CandidatePlan, PathVariant

#: Longest traversal time verified (s): verifying a longer one simulates more than this horizon
#: at 1 ms steps per scenario.
MAX_SIMULATION_HORIZON_S = 600.0


@dataclass(frozen=True)
class SpeedQuery:
    """What the speed stage needs of a query: the poses, the vehicle, the yaw-law mode
    (``auto``, ``tangent``, ``fixed``), the grids of the yaw search and of the profile (m), and
    the map's speed zones."""

    start: Pose
    goal: Pose
    vehicle: Vehicle
    heading_mode: str
    heading_ds_m: float
    ds_m: float
    zones: SpeedZones | None = None


def choose_heading(
    path: CachedPath,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    mode: str = "auto",
    ds_m: float = 0.3,
    zones: SpeedZones | None = None,
) -> tuple[Heading, float]:
    """The yaw law that makes ``path`` fastest, by the grid-only profile time on the ranking
    grid of spacing ``ds_m`` (m; ``planner.speed.profile.ranking_grid``).

    Returns:
        ``(heading, coarse profile time in s)``.

    Raises:
        ProfileInfeasibleError: no yaw law admits any motion.
    """
    com = vehicle.center_of_mass_body
    symmetric = bool(com[0] == 0.0 and com[1] == 0.0)
    options = heading_options(path, start.yaw_rad, goal.yaw_rad, n_offsets=6, symmetric=symmetric)
    if mode == "tangent":
        options = [h for h in options if h.mode == "tangent"]
    elif mode == "fixed":
        options = [h for h in options if h.mode == "fixed"]
    best: tuple[Heading, float] | None = None
    last_error: ProfileInfeasibleError | None = None
    s = ranking_grid(path, ds_m, max(h.blend_m for h in options))
    for h, t in zip(options, grid_only_durations(path, options, vehicle, s, zones), strict=True):
        if isinstance(t, ProfileInfeasibleError):
            last_error = t
            continue
        if best is None or t < best[1]:
            best = (h, t)
    if best is None:
        raise last_error or ProfileInfeasibleError("no yaw law admits any motion", 0.0)
    return best


def search_heading(variant: PathVariant, q: SpeedQuery) -> PathVariant:
    """``variant`` (with a spline) with its fastest yaw law and coarse time, or the reason no yaw
    law admits any motion."""
    try:
        heading, coarse = choose_heading(
            variant.path, q.start, q.goal, q.vehicle, q.heading_mode, q.heading_ds_m, q.zones
        )
    except ProfileInfeasibleError as exc:
        return replace(variant, reason=exc.reason)
    return replace(variant, heading=heading, coarse_s=coarse)


def bound_profile(variant: PathVariant, q: SpeedQuery) -> PathVariant:
    """``variant`` (with a yaw law) with its untightened grid-only profile, the lower bound
    branch and bound orders it by, and ``dense`` to make the dense one (``dense_profile``) if
    it is to be verified; or the reason it has none (infeasible, or longer than
    ``MAX_SIMULATION_HORIZON_S``).

    The dense profile (every limit held between grid points too) was most of the speed stage's
    time and is needed only for the paths branch and bound simulates (one or two of ten on
    the bench queries); on the same grid it is never faster than the grid-only one.
    """
    prof = _untightened(variant, q, dense=False)
    if isinstance(prof, str):
        return replace(variant, reason=prof)
    return replace(variant, profile=prof, dense=partial(dense_profile, variant, q))


#: Why a path longer than the simulation horizon has no verified profile.
_OVER_HORIZON = f"traversal time over the simulation horizon of {MAX_SIMULATION_HORIZON_S:g} s"


def dense_profile(variant: PathVariant, q: SpeedQuery) -> Profile | str:
    """The untightened dense profile of ``variant`` (with a yaw law), or why it has none
    (infeasible, or longer than ``MAX_SIMULATION_HORIZON_S``)."""
    return _untightened(variant, q, dense=True)


def _untightened(variant: PathVariant, q: SpeedQuery, dense: bool) -> Profile | str:
    """The untightened profile of ``variant`` (dense or grid-only), or why it has none."""
    try:
        prof = time_optimal_profile(
            variant.path, variant.heading, q.vehicle, ds_m=q.ds_m, zones=q.zones, dense=dense
        )
    except ProfileInfeasibleError as exc:
        return exc.reason
    return _OVER_HORIZON if prof.duration_s > MAX_SIMULATION_HORIZON_S else prof


def same_heading(
    path: ArcLengthPath, like: Heading, start: Pose, goal: Pose, vehicle: Vehicle
) -> Heading:
    """``like``'s yaw law (mode and offset) rebuilt on another path between the same poses."""
    com = vehicle.center_of_mass_body
    symmetric = bool(com[0] == 0.0 and com[1] == 0.0)
    return make_heading(
        path, start.yaw_rad, goal.yaw_rad, like.mode, like.offset_rad, symmetric=symmetric
    )


def coarse_score(
    like: Heading,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    ds_m: float,
    zones: SpeedZones | None = None,
    view: Callable[[PathSpline], CachedPath] = CachedPath,
) -> Callable[[PathSpline], float]:
    """Grid-only profile time (s) of a path with ``like``'s yaw law (inf if none) on the
    ranking grid of spacing ``ds_m`` (m), as ``choose_heading`` ranks, on its memoised
    ``view``."""

    def score(path: PathSpline) -> float:
        seen = view(path)
        h = same_heading(seen, like, start, goal, vehicle)
        s = ranking_grid(seen, ds_m, h.blend_m)
        try:
            return time_optimal_profile(
                seen, h, vehicle, s_grid=s, dense=False, zones=zones
            ).duration_s
        except ProfileInfeasibleError:
            return math.inf

    return score


def profile_candidate(
    record: CandidatePlan,
    q: SpeedQuery,
    paths: PathVariants,
    geometry: str,
    clearance_weight: float,
    clock: Clock,
) -> CandidatePlan:
    """The speed stage of one candidate: the yaw law and profile of its skeleton spline and, with
    ``geometry="time"``, of its route bent for time (``clearance_weight``, 1/m²) when that is
    faster on the coarse profile."""
    if record.skeleton.spline is None:
        return record
    base = search_heading(paths.variant("clearance", record.skeleton.spline), q)
    if base.heading is not None:
        base = bound_profile(base, q)
    record = replace(record, skeleton=base)
    if base.heading is None or geometry != "time" or clock.expired():
        # Past the deadline the optional bending is skipped; the next candidate's check (or the
        # stage's) then stops the query as it would without it.
        return record
    clock.stage("profile")
    score = coarse_score(
        base.heading, q.start, q.goal, q.vehicle, q.heading_ds_m, q.zones, view=paths.view
    )
    spline = bent_spline(record, paths.keep(), score, clearance_weight)
    clock.stage("geometry")
    if spline is None:
        return record
    # The yaw law is searched again on the bent path: the skeleton's is often not its best
    # (a few % of the coarse time on the Nav2 warehouse).
    bent = search_heading(paths.variant("time", spline), q)
    clock.stage("geometry")
    if bent.heading is None:
        return record
    if bent.coarse_s >= base.coarse_s:
        return record
    return replace(record, bent=bound_profile(bent, q))
