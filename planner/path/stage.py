"""The path stage of a query: a smooth spline along each candidate route (DESIGN §4.5) and, for
``geometry="time"``, the route bent inside the territory for traversal time
(``planner.path.optimise``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import shapely

from planner.path.optimise import Keep, optimise_route
from planner.path.splines import PathSpline, SplineError, fit_spline

if TYPE_CHECKING:
    from planner.result import CandidatePlan


def fit_candidate(
    record: CandidatePlan, geometry: shapely.Geometry, margin_m: float
) -> CandidatePlan:
    """``record`` with the spline of its route, kept ``margin_m`` (m) from the territory edge, or
    with the reason there is none."""
    route, skeleton = record.route, record.skeleton
    try:
        spline = fit_spline(route.points, geometry, margin_m, route.clearance_m)
    except SplineError as exc:
        return replace(record, skeleton=replace(skeleton, reason=f"no smooth path: {exc}"))
    return replace(record, skeleton=replace(skeleton, spline=spline))


def bent_spline(
    record: CandidatePlan,
    keep: Keep,
    score: Callable[[PathSpline], float],
    clearance_weight: float,
) -> PathSpline | None:
    """The route of ``record`` bent inside ``keep`` to minimise ``score`` (coarse profile time,
    s), pulled back to the centre line by ``clearance_weight`` (1/m²); ``None`` if none is
    found."""
    route = record.route
    found = optimise_route(
        route.points, route.clearance_m, keep, score, clearance_weight=clearance_weight
    )
    return None if found is None else found.spline
