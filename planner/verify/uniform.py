"""The uniform baseline: one tightening factor τ for the whole path, by bisection.

The uniform speed-scale bisection (one τ for the whole path) is kept as the baseline of the local
search (``planner.verify.local``) with the same criterion (``planner.verify.verdict``).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from planner.speed.profile import Profile
from planner.verify.search import Verified, _bisect, _reprofile, _Search
from planner.verify.verdict import ClearanceFn, Verdict, VerifySettings


def _uniform_trial(base: Profile, tau: float) -> Profile:
    """``base`` re-solved with one τ everywhere."""
    return _reprofile(base, np.full(base.s.size, tau))


def verify_uniform(
    base: Profile,
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    lanes_per_round: int = 3,
    bound_s: float = math.inf,
) -> Verified:
    """Baseline: the largest uniform τ that passes, by bisection (several τ as lanes per round).

    Uniform τ scales the time by 1/√τ exactly (before the shaping), so this is the uniform
    speed-scale baseline.
    ``bound_s`` (branch and bound): τ whose profile is at least that slow cannot win. When the
    bracketing reaches them, only the largest is simulated (pass/fail): if it fails the search
    stops (``outpaced``), else the refinement above it goes on; refinement probes that slow are
    not simulated.
    """
    search = _Search(base, clearance, settings, "uniform", bound_s)
    base = base.shaped(settings.reference_shaping_s)
    last = (base, search.check([base])[0])  # the mildest trial known to fail
    if last[1].passed:
        return search.done(*last, 1)
    trial = partial(_uniform_trial, base)
    lo, hi = settings.min_tightening, 1.0  # lo: not known to pass; hi fails
    best: tuple[Profile, Verdict] | None = None
    it = 1
    # Bracket first: shrink geometrically until a τ passes.
    tau = 1.0
    while best is None and it <= settings.max_iterations:
        it += 1
        taus = [
            max(tau * settings.shrink**k, settings.min_tightening)
            for k in range(1, lanes_per_round + 1)
        ]
        trials = [trial(t) for t in taus]
        slow = search.slow(trials[0])
        if slow:
            # Every τ from here down is slower than the bound: only τ above the largest one
            # can still win, and only if it passes.
            taus, trials = taus[:1], trials[:1]
        verdicts = search.check(trials, pass_fail_only=slow)
        if slow and not verdicts[0].passed:
            return search.done(*last, it, outpaced=True)
        for t, p, v in zip(taus, trials, verdicts, strict=True):
            if v.passed:
                best, lo = (p, v), t
                break
            hi, last = t, (p, v)
        tau = taus[-1]
        if tau <= settings.min_tightening:
            break
    if best is None:
        return search.done(*last, it)
    # Refine between the passing lo and the failing hi (to the τ tolerance alone).
    best, rounds, _ = _bisect(
        search, trial, lo, hi, best, last[0].duration_s, lanes_per_round, bound_s,
        max_rounds=settings.max_iterations - it + 1,
    )  # fmt: skip
    return search.done(*best, it + rounds)
