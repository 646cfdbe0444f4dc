"""Local tightening: where a profile fails, slow it down only around the failures.

Where it fails, the limits are tightened *locally* (factors τ < 1 of ``planner.speed.profile`` in a
window around each failing arc length; the force limits first, the speed bounds too only when that
finds nothing) and the profile is recomputed, until it passes. The search tries its trial
profiles one at a time, mildest first (a failing run stops at its breach, so only a passing one
runs to the end). By default a route is tightened one failure site at a time
(``planner.verify.sweep``, ``VerifySettings.sweep_from_s``); the rounds here tighten every
failing window at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from functools import partial

import numpy as np

from planner.speed.profile import Profile
from planner.verify.search import (
    Verified,
    _Search,
    _window_trial,
    _window_weight,
    milder,
    refine,
    try_factors,
)
from planner.verify.sweep import _first_run, _sweep
from planner.verify.verdict import ClearanceFn, Verdict, VerifySettings


def verify_local(
    base: Profile,
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    factors: Sequence[float] = (0.9, 0.75),
    bound_s: float = math.inf,
    defer: bool = False,
) -> Verified:
    """Verify ``base``; where it fails, shrink τ in windows around the failures and retry.

    Each round tries one trial per factor (τ × factor inside the failing windows), mildest
    first and pass/fail only, up to the first that passes; it wins, refined by bisection between
    it and the next milder factor. If none passes, the round continues from the mildest trial
    that cured the failures inside the windows (else ``_progressed``'s), run on past its breach
    (from its last checkpoint) for the failures found elsewhere.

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

    ``defer``: return at the first passing trial, its bisection left in ``Verified.pending``
    (branch and bound runs it only if its ``floor_s`` can still beat the best verified time).

    A profile at least ``settings.sweep_from_s`` long (by default every one) is tightened site
    by site instead (``_sweep``; ``defer`` does not apply): its trials run only from the
    checkpoint before their site to a settling time after it (see ``VerifySettings``
    for what that changed).
    """
    search = _Search(base, clearance, settings, "local", bound_s)
    base = base.shaped(settings.reference_shaping_s)
    sweep = base.duration_s >= settings.sweep_from_s
    start = _first_run(search, base) if sweep else (base, search.check([base])[0])
    if start[1].passed:
        return search.done(*start, 1)
    factors = sorted((float(f) for f in factors), reverse=True)
    rounds = _sweep if sweep else partial(_tighten_locally, defer=defer)
    forces = rounds(search, start, factors, False)
    if forces.passed or forces.outpaced:
        return forces
    search.rounds_before = forces.iterations - 1
    return rounds(search, start, factors, True)


def _tighten_locally(
    search: _Search,
    start: tuple[Profile, Verdict],
    factors: list[float],
    tighten_speed: bool,
    defer: bool,
) -> Verified:
    """``verify_local``'s rounds from the failing (shaped) profile and verdict ``start``."""
    settings, base, current = search.settings, start[0], start
    tau = np.ones(base.s.size)
    it = 1
    for it in range(2, settings.max_iterations + 2):
        weight = _window_weight(current[0], current[1].fail_s, settings)
        if not np.any(weight > 0.0):
            weight[:] = 1.0
        trial = partial(_window_trial, base, tau, weight, settings, tighten_speed)
        # Mildest first, pass/fail only, up to the first pass (``try_factors``). When none
        # passes, the next round's windows need every failure of the trial it goes on from: that
        # one trial is run on past its breach (``_Search.in_full``).
        trials, verdicts = try_factors(search, trial, factors)
        if verdicts[-1].passed:
            # Bisect the window factor between the passing one and the milder failing one (1 when
            # the mildest passed), to the uniform baseline's precision.
            k = len(verdicts) - 1
            args = (search, trial, factors, (trials, verdicts), current[0])
            finish = partial(_finish, args, it)
            if not defer:
                return finish(search.bound_s)
            ver = search.done(trials[k], verdicts[k], it)
            floor = milder(factors, trials, current[0])[1]
            return replace(ver, pending=finish, floor_s=float(floor.duration_s))
        k = _next_trial(base, weight > 0.0, verdicts, current[1])
        if search.slow(trials[k]):
            # Later rounds only tighten its τ further: nothing left can beat the bound, and
            # running it on past its breach would tell nothing more.
            return search.done(trials[k], verdicts[k], it, outpaced=True)
        tau, current = trials[k].tightening, (trials[k], search.in_full(trials[k], verdicts[k]))
        if float(tau.min()) <= settings.min_tightening:
            break
    return search.done(*current, it)


def _finish(args: tuple, it: int, bound_s: float) -> Verified:
    """The bisection ``refine(*args, bound_s)`` of a round that passed (``it``: the rounds so
    far), pruned by ``bound_s`` (s): what a deferred search leaves in ``Verified.pending``."""
    best, _ = refine(*args, bound_s)
    return args[0].done(*best, it)


def _next_trial(
    base: Profile, window: np.ndarray, verdicts: Sequence[Verdict], current: Verdict
) -> int:
    """The trial a round without a pass goes on from: the mildest that cured every failure
    inside the ``window`` (grid points, Shape (N + 1,) bool), else ``_progressed``'s choice."""
    for k, v in enumerate(verdicts):
        at = np.searchsorted(base.s, v.fail_s).clip(0, base.s.size - 1)
        if not np.any(window[at]):
            return k
    return _progressed(verdicts, current, len(verdicts) - 1)


def _progressed(verdicts: Sequence[Verdict], current: Verdict, fallback: int) -> int:
    """The mildest trial whose first failure lies further along the path than ``current``'s,
    else ``fallback``.

    A run that slips or tips early fails everywhere after (the error and the burden's swing carry
    on), so one round's windows cover much of the path and a trial that still fails inside them
    may have cured what it could: the next failure is further on. Continuing from the strongest
    trial instead compounded the factors over the whole stretch each round (τ 0.42 where the
    uniform baseline needs 0.66, on a 28 m narrow-aisle route of a 0.6 m vehicle).
    """
    first = min(current.fail_s, default=-math.inf)
    for k, v in enumerate(verdicts):
        if v.fail_s and min(v.fail_s) > first:
            return k
    return fallback
