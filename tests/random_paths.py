"""Random smooth paths for tests: a fitted spline through a seeded random turning polyline."""

from __future__ import annotations

import numpy as np
import shapely

from planner.path.splines import PathSpline, fit_spline


def turning_spline(seed: int, max_legs: int, free: shapely.Geometry) -> PathSpline:
    """The default fit (quintic, margin 0) through a polyline from the origin of 3 to
    ``max_legs - 1`` legs of 2–6 m, each turning by up to ±1 rad more than the one before;
    ``free``: the territory the fit keeps inside (large enough for it)."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, max_legs))
    turns = np.cumsum(rng.uniform(-1.0, 1.0, k))
    steps = rng.uniform(2.0, 6.0, k)
    legs = np.column_stack([steps * np.cos(turns), steps * np.sin(turns)])
    return fit_spline(np.vstack([[0.0, 0.0], np.cumsum(legs, 0)]), free, 0.0)
