"""Local tightening site by site: one failure site at a time, in arc-length order.

The local search (``planner.verify.local``) tightens one failure site at a time,
in arc-length order, each trial's runs starting from the stored state of the run it refines just
before the trial's reference departs from that run's (``dynamics.simulate.Checkpoint``): the
verdict returned is still one closed-loop run from start to goal, bit for bit.

Failures lie apart (the launch, the arrival): tightening every failing window at once each round
(the search this one replaced) made every trial's reference differ from the start, so every
trial ran the whole route again. Swept instead, the example query's plan simulated 0.063 M
control cycles instead of 0.187 M (and verified 26.01 s instead of 26.05); verified / T_lb of the
example's candidates median 1.018, max 1.020 instead of 1.029, 1.033, of the narrow-aisle plans
median 1.011, max 1.088 (one route's arrival) instead of 1.012, 1.062
(``bench/verification_ratio.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial

import numpy as np
from scipy import ndimage

from planner.speed.profile import Profile
from planner.verify.search import (
    Verified,
    _Search,
    _shrunk,
    _window_weight,
    refine,
    try_factors,
    windowed_trial,
)
from planner.verify.verdict import Verdict, VerifySettings


def _time_at(profile: Profile, s_m: float) -> float:
    """When ``profile``'s (shaped) motion reaches arc length ``s_m`` (s; at most its end)."""
    return float(np.interp(s_m, profile.s, profile.t)) + profile.shaping_s


def _site(profile: Profile, fail_s: Sequence[float], settings: VerifySettings) -> np.ndarray:
    """``_window_weight`` of the failures kept only over the first failure's window (its
    connected stretch of weight > 0), Shape (N + 1,): the site a sweep's round tightens."""
    weight = _window_weight(profile, fail_s, settings)
    inside = weight > 0.0
    if not fail_s or not np.any(inside):
        return np.ones(profile.s.size)
    labels, _ = ndimage.label(inside)
    at = int(np.searchsorted(profile.s, min(fail_s)).clip(0, profile.s.size - 1))
    label = labels[at] if labels[at] else labels[np.flatnonzero(inside)[0]]
    return np.where(labels == label, weight, 0.0)


def _new(fail_s: Sequence[float], from_m: float) -> tuple[float, ...]:
    """The failures at or beyond ``from_m`` (m, ``_known_m``); all of them if there are none.

    Before it the run's failures are known to be tolerated: nothing failed there but the
    wheels' slip, whose tolerance is a total over the run, so a later slip that exceeds it lists
    the earlier, tolerated slipping instants too. Taking the first of those as the next site
    tightened a cured site again and again (the example's route #2, swept: verified / T_lb
    1.050, 1.016 with only the new failures).
    """
    later = tuple(f for f in fail_s if f >= from_m)
    return later or tuple(fail_s)


def _restart_m(verdict: Verdict, dt_s: float) -> float:
    """Arc length (m, rounded as ``Verdict.fail_s``) of ``verdict``'s profile at the earliest
    control cycle its runs restarted at (``dt_s`` s each; 0 for runs from rest).

    A failure before it is the parent run's, bit for bit (``dynamics.simulate.Checkpoint``);
    every one from it on is this profile's. The arc length grows with time and the rounding is
    monotone, so every failure timed from the restart on lies at or beyond it (one timed just
    before it within the rounding counts as this profile's too).
    """
    cycle = min((r.first_cycle for r in verdict.results), default=0)
    if cycle <= 0 or verdict.profile is None:
        return 0.0
    return round(float(verdict.profile.states_at(np.array([cycle * dt_s]))[0][0]), 3)


def _cures(end_m: float, dt_s: float, verdict: Verdict) -> bool:
    """Whether a trial's ``verdict`` cures the site ending at ``end_m`` (m): none of the
    failures of its own runs (``_restart_m``) lies up to there. Those before its restart are
    its parent's, which the trial cannot change (tolerated slipping instants, listed again once
    a later slip exceeds the total)."""
    own = (f for f in verdict.fail_s if f >= _restart_m(verdict, dt_s))
    return verdict.passed or min(own, default=math.inf) > end_m


def _known_m(best: tuple[Profile, Verdict], cured: bool, end_m: float, dt_s: float) -> float:
    """Up to where (m) the failures of the run a round went on from (``best``, run on) are known
    to be tolerated: to its site's end ``end_m`` when the site is cured (``_cures``: nothing of
    the trial's own failed up to there, and what is before its restart was tolerated in its
    parent), else only to the trial's restart (``_restart_m``).

    Not to the end of the sites cured before: a later site's window reaches back about
    1.5 × its half-width + ``window_m`` (3.4 m at 2 m/s), and its re-solve may brake earlier,
    so the run before their end can change, and a failure there is the next site."""
    return end_m if cured else _restart_m(best[1], dt_s)


def _site_failures(search: _Search, current: tuple[Profile, Verdict], from_m: float) -> Verdict:
    """``current``'s verdict with every failure up to ``settle_s`` × 2 after its first new one
    (``_new``): the runs stopped at their breach go on (from their last checkpoint) without
    stopping up to there, so the site's window covers all it has to (in the search this one
    replaced, taking instead the failures of the profile it refined beyond the stop placed
    windows over the cascade of an early slip: narrow-aisle route #1, 1.067 -> 1.10)."""
    profile, verdict = current
    if not verdict.fail_s or not any(r.stopped_on_breach for r in verdict.results):
        return verdict
    end_s = _time_at(profile, min(_new(verdict.fail_s, from_m))) + 2.0 * search.settings.settle_s
    return search.check([profile], parent=verdict, until_s=end_s)[0]


def _sweep(
    search: _Search,
    start: tuple[Profile, Verdict],
    factors: list[float],
    tighten_speed: bool,
) -> Verified:
    """``verify_local``'s rounds: one failure site at a time, in arc-length order.

    A round tightens τ by each factor (mildest first) over the first new failure's window only
    (``_site``, ``_new``) and runs each trial from the current run's last checkpoint before the
    trial's reference departs from it, up to ``settle_s`` after the window: the prefix is the
    current run's, already passed. The first trial that cures the site (nothing fails up to the
    window's end) is refined by bisection on the factor (``refine``), then run on to the end of
    the route (from its own last checkpoint); its first new failure, if any, is the next round's
    site. If no factor cures the site, the round goes on from the strongest trial (going on from
    the mildest that got further instead gave the same plans but on narrow-aisle route #1, 1.088
    instead of 1.086). The verdict returned is of a run from start to goal, stitched from
    restarted runs that are bit-identical to one uninterrupted run of the profile
    (``dynamics.simulate.Checkpoint``). A site's bisection costs only runs over that site.
    """
    settings, base, current = search.settings, start[0], start
    tau = np.ones(base.s.size)
    from_m = 0.0  # failures before it are known to be tolerated (``_known_m``)
    it = 1
    for it in range(2, 3 * settings.max_iterations + 2):
        verdict = _site_failures(search, current, from_m)
        site = _site(current[0], _new(verdict.fail_s, from_m), settings)
        end_m = float(current[0].s[np.flatnonzero(site > 0.0)[-1]])
        until = lambda p, end_m=end_m: _time_at(p, end_m) + settings.settle_s  # noqa: E731
        cured = partial(_cures, end_m, settings.dt_s)
        # The trials differ from the current profile (solved under τ) only around the site:
        # each is re-solved over a window there (``windowed_trial``; the same profile).
        trial = partial(windowed_trial, current[0], tau, site, settings, tighten_speed)
        trials, verdicts = try_factors(search, trial, factors, cured, verdict, until)
        k = len(verdicts) - 1
        site_cured = cured(verdicts[k])
        if site_cured:
            tried = (trials, verdicts)
            best, f_best = refine(
                search, trial, factors, tried, current[0], search.bound_s, cured, verdict, until
            )
            tau = _shrunk(tau, site, f_best, settings)
        else:  # on from the strongest
            best, tau = (trials[k], verdicts[k]), trials[k].tightening
        from_m = _known_m(best, site_cured, end_m, settings.dt_s)
        if search.slow(best[0]):
            # Later rounds only tighten its τ further: nothing left can beat the bound, and
            # running it on to the goal would tell nothing more.
            return search.done(*best, it, outpaced=True)
        current = _run_on(search, best)
        if current[1].passed:
            return search.done(*current, it)
        if float(tau.min()) <= settings.min_tightening:
            break
    return search.done(*current, it)


#: A sweep's first run of the untightened profile goes this far (s) before it goes on to the goal
#: (from its checkpoint there): a long route usually fails first at its launch, and the rest of
#: its reference is then evaluated only once, for the run that has cured it.
FIRST_STRETCH_S = 10.0


def _first_run(search: _Search, base: Profile) -> tuple[Profile, Verdict]:
    """``base`` run pass/fail up to its first failure (a sweep needs only that one: the rest of
    its site's are found by ``_site_failures``), in two stretches (``FIRST_STRETCH_S``)."""
    return _run_on(search, (base, search.check([base], True, until_s=FIRST_STRETCH_S)[0]))


def _run_on(search: _Search, run: tuple[Profile, Verdict]) -> tuple[Profile, Verdict]:
    """``run`` with its runs, ended before the reference's end, gone on to it (pass/fail, from
    their last checkpoint)."""
    profile, verdict = run
    if not verdict.partial or any(r.stopped_on_breach for r in verdict.results):
        return run
    return profile, search.check([profile], True, parent=verdict)[0]
