"""Local tightening: where a profile fails, slow it down only around the failures.

Where it fails, the limits are tightened *locally* (factors τ < 1 of ``planner.speed.profile`` in a
window around a failing arc length; the force limits first, the speed bounds too only when that
finds nothing) and the profile is recomputed, until it passes. The search tightens one failure
site at a time, in arc-length order (``planner.verify.sweep``); this module is its entry point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from planner.speed.profile import Profile
from planner.verify.search import Verified, _Search
from planner.verify.sweep import _first_run, _sweep
from planner.verify.verdict import ClearanceFn, VerifySettings


def verify_local(
    base: Profile,
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    factors: Sequence[float] = (0.9, 0.75),
    bound_s: float = math.inf,
) -> Verified:
    """Verify ``base``; where it fails, shrink τ in a window around the first failure site and
    retry, site by site (``planner.verify.sweep._sweep``).

    Each round tries one trial per factor (τ × factor inside the site's window), mildest first
    and pass/fail only, up to the first that cures the site; it wins, refined by bisection
    between it and the next milder factor. A trial's runs start from the checkpoint before its
    site and end a settling time after it (``VerifySettings.settle_s``).

    τ tightens the force limits only (``time_optimal_profile(tighten_speed=False)``): the runs
    fail where a force limit binds (a wheel slips or unloads) and the margin is needed there;
    scaling the wheel-speed bound too slowed every cruise inside a window for nothing (verified
    / lower bound 1.022 → 1.009 median on the example map's candidates). When that search ends
    without a pass (a failure only a slower speed cures, e.g. a tracking error or the operating
    speed in a cruise), it is run again with τ on the speed bounds as well.

    ``bound_s`` (branch and bound: the best time verified so far) prunes the search: a tighter τ
    never gives a faster profile, so a trial at least that slow cannot win. Bisection probes that
    slow are not simulated (they only narrow the interval), and a round stops at its first
    trial that slow (``try_factors``: whether the factors above it can pass is all that is left
    to learn); the result is ``outpaced`` when nothing faster than ``bound_s`` can pass.
    """
    search = _Search(base, clearance, settings, "local", bound_s)
    start = _first_run(search, base.shaped(settings.reference_shaping_s))
    if start[1].passed:
        return search.done(*start, 1)
    factors = sorted((float(f) for f in factors), reverse=True)
    forces = _sweep(search, start, factors, False)
    if forces.passed or forces.outpaced:
        return forces
    search.rounds_before = forces.iterations - 1
    return _sweep(search, start, factors, True)
