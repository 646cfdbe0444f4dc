"""The path stage of a query: a smooth spline along each candidate route (DESIGN §4.5)."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import shapely

from planner.path.splines import SplineError, fit_spline

if TYPE_CHECKING:
    from planner.result import CandidatePlan


def fit_candidate(
    record: CandidatePlan, geometry: shapely.Geometry, margin_m: float
) -> CandidatePlan:
    """``record`` with the spline of its route, kept ``margin_m`` (m) from the territory edge, or
    with the reason there is none."""
    route = record.route
    try:
        return replace(
            record, spline=fit_spline(route.points, geometry, margin_m, route.clearance_m)
        )
    except SplineError as exc:
        return replace(record, reason=f"no smooth path: {exc}")
