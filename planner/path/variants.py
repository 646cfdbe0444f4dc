"""The paths of one query's candidates as ``PathVariant`` records, sharing the territory's
prepared boundary and margin region, each built on first use."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import shapely

from planner.path.optimise import STIFFNESSES_M2, Keep, keep_region
from planner.path.path_cache import CachedPath
from planner.path.splines import PathSpline
from planner.result import PathVariant
from planner.space.clearance import LazyClearance, prepared_boundary

#: Views kept (``PathVariants.view``): a route's band-search splines, one per stiffness, and
#: its own; an older one is made again if asked for (same answers, evaluated again).
MAX_VIEWS = len(STIFFNESSES_M2) + 1


class PathVariants:
    """The territory's prepared boundary and the region a bent path keeps to (``margin_m``, m,
    from the edge), built on first use and shared by the query's paths (a query none of whose
    candidates has a spline never builds them)."""

    def __init__(self, geometry: shapely.Geometry, margin_m: float) -> None:
        self.geometry, self._margin_m = geometry, margin_m
        self._boundary: Any = None
        self._keep: Keep | None = None
        self._views: OrderedDict[int, tuple[PathSpline, CachedPath]] = OrderedDict()

    @property
    def margin_m(self) -> float:
        """Distance (m) a bent path keeps from the territory edge."""
        return self._margin_m

    def boundary(self) -> Any:
        """The territory's prepared boundary (``planner.space.clearance.prepared_boundary``)."""
        if self._boundary is None:
            self._boundary = prepared_boundary(self.geometry)
        return self._boundary

    def keep(self) -> Keep:
        """The region a path bent for time keeps to (``planner.path.optimise.keep_region``)."""
        if self._keep is None:
            self._keep = keep_region(self.geometry, self._margin_m, self.boundary())
        return self._keep

    def view(self, spline: PathSpline) -> CachedPath:
        """The memoised view of ``spline``, one per spline among the last ``MAX_VIEWS`` asked
        for: a bent path scored for the band search is then yaw-searched on the evaluations its
        score made, and the query's other scored splines are not all kept to its end."""
        found = self._views.get(id(spline))
        if found is None or found[0] is not spline:
            found = (spline, CachedPath(spline))
            self._views[id(spline)] = found
            while len(self._views) > MAX_VIEWS:
                self._views.popitem(last=False)
        self._views.move_to_end(id(spline))
        return found[1]

    def variant(self, geometry: str, spline: PathSpline) -> PathVariant:
        """A path of that geometry (``clearance``: the skeleton route's; ``time``: bent) with its
        memoised view and its clearance, computed on first use: branch and bound simulates few
        candidates, and the exact distances of a long route cost more than its profile (0.3 s
        per 560 m route on the Moving AI warehouse at 3 m cells)."""
        clearance = LazyClearance(spline, self.geometry)
        return PathVariant(geometry, spline, self.view(spline), clearance)


__all__ = ["PathVariants"]
