"""The verification stage of a query: branch and bound over every path of every candidate, in
order of their lower bounds, with closed-loop verification and tightening (DESIGN §4.7)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from planner.speed.profile import Profile, binding_runs, profile_setup
from planner.verify.branch import Ranked, Trial, branch_and_bound
from planner.verify.verdict import VerifySettings

if TYPE_CHECKING:
    from dynamics.vehicle import Vehicle
    from planner.path.heading import Heading
    from planner.path.path_cache import CachedPath
    from planner.result import CandidatePlan, PathVariant
    from planner.speed.caps import SpeedZones


def verify_candidates(
    records: Sequence[CandidatePlan],
    settings: VerifySettings,
    method: str,
    exhaustive: bool,
    expired: Callable[[], bool],
) -> tuple[list[CandidatePlan], bool]:
    """Every record with its paths' branch-and-bound outcomes (``PathVariant.ranked``; at most
    one is ``chosen``), checking ``expired`` between simulations.

    The skeleton paths enter in candidate order and the bent ones after them, so that between
    equal lower bounds the skeleton path and the better-ranked route win.

    Returns:
        ``(records, whether expired() stopped the search)``.
    """
    slots = [(i, "skeleton") for i in range(len(records))]
    slots += [(i, "bent") for i, r in enumerate(records) if r.bent is not None]
    paths = [getattr(records[i], which) for i, which in slots]
    stopped: list[bool] = []

    def out_of_time() -> bool:
        if expired():
            stopped.append(True)
            return True
        return False

    _, ranked = branch_and_bound(
        [Trial(pos, v.profile, v.clearance, v.reason, v.dense) for pos, v in enumerate(paths)],
        settings,
        method=method,
        exhaustive=exhaustive,
        deadline=out_of_time,
    )
    done = list(records)
    for (i, which), v, rk in zip(slots, paths, ranked, strict=True):
        if v.path is not None:
            # The memoised profile problems are large and only the verification reuses them.
            v.path.clear()
        done[i] = replace(done[i], **{which: replace(_with_dense(v, rk), path=None, ranked=rk)})
    return done, bool(stopped)


def _with_dense(v: PathVariant, rk: Ranked) -> PathVariant:
    """``v`` with the dense profile branch and bound made for it (its lower bound is then that
    profile's time), or without a profile when none exists; else with its grid-only profile
    (``_released``)."""
    if v.dense is None:
        return v
    if rk.profile is not None:
        return replace(v, profile=rk.profile, dense=None)
    if rk.status == "no_safe_speed" and v.profile is not None:
        return replace(v, profile=None, reason=rk.reason, dense=None)
    if v.profile is None:
        return replace(v, dense=None)
    return replace(v, profile=_released(v.profile), dense=None)


def _released(profile: Profile) -> Profile:
    """An untightened grid-only ``profile`` whose binding runs no longer hold its profile
    problem (rows at every grid point, MB on a long route, alive as long as the result): on
    first use they are computed from the problem set up again, the same one (the same path,
    yaw law, vehicle, grid, default limits and zones: the same runs). Computing them here
    instead was 0.04 s of a 1.4 km plan (ten paths, one of them verified). Any other profile
    has its runs computed now."""
    untightened = bool(np.all(profile.tightening == 1.0))
    if not (untightened and math.isnan(profile.dense_min_margin_n)):
        return replace(profile, bound_by=profile.binding)
    again = partial(
        _grid_binding, profile.path, profile.heading, profile.vehicle, profile.s, profile.zones
    )
    return replace(profile, bound_by=partial(again, profile.x, profile.u))


def _grid_binding(
    path: CachedPath,
    heading: Heading,
    vehicle: Vehicle,
    s: np.ndarray,
    zones: SpeedZones | None,
    x: np.ndarray,
    u: np.ndarray,
) -> tuple[tuple[float, float, str], ...]:
    """The binding runs of the untightened grid-only profile (x, u) on grid s (``_released``)."""
    # set up without the path's memo: kept there, the problem would stay alive with the path
    # (what releasing it was for), in a memo any thread reading the result could now reach
    setup = profile_setup(path, heading, vehicle, s, dense=False, zones=zones, memo=False)
    ones = np.ones(s.size)
    return binding_runs(setup, x, u, ones, ones)
