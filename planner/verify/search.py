"""The parts every tightening search shares: a search's simulations and its result, the
bisection of a tightening factor, and the re-solved trial profiles.

Where a profile fails verification (``planner.verify.verdict``), a search re-solves it under
tightening factors τ < 1 of ``planner.speed.profile`` (locally, ``planner.verify.local`` and
``planner.verify.sweep``, or uniformly, ``planner.verify.uniform``) until it passes. Every search
verifies the profile's motion shaped by a short moving average
(``VerifySettings.reference_shaping_s``), so the controller never tracks a step of the path
acceleration; that shaped motion is what it returns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from planner.speed.profile import Profile, time_optimal_profile
from planner.speed.window import windowed_profile
from planner.verify.verdict import ClearanceFn, Verdict, VerifySettings, verify_many


@dataclass(frozen=True)
class Verified:
    """A profile that passed verification (or the last attempt, when none did).

    Attributes:
        profile: the verified (possibly tightened) profile.
        verdict: its simulation verdict.
        lower_bound_s: traversal time of the untightened profile (s).
        method: ``"local"`` or ``"uniform"``.
        iterations: verification rounds used.
        simulated_profiles: how many runs were simulated (a profile's runs gone on from
            their checkpoints count again: each is a ``verify_many`` of it).
        outpaced: the search stopped because no profile left to try could beat ``bound_s`` of
            the verification (every remaining one is slower); ``profile`` is then the last one
            tried and did not pass.
        simulated_cycles: control cycles simulated over all lanes (lanes that stop at their
            first breach count only what they ran).
    """

    profile: Profile
    verdict: Verdict
    lower_bound_s: float
    method: str
    iterations: int
    simulated_profiles: int
    outpaced: bool = False
    simulated_cycles: int = 0

    @property
    def passed(self) -> bool:
        """Whether the verified profile passed (an ``outpaced`` search's never did: its last
        trial was not run to the goal, so its verdict may say only that nothing failed up to
        where it was run)."""
        return self.verdict.passed and not self.outpaced

    @property
    def duration_s(self) -> float:
        """Traversal time of the verified profile (s)."""
        return self.profile.duration_s


class _Search:
    """One tightening search of ``base``: it simulates trial profiles (counting the profiles and
    the control cycles) and builds the ``Verified`` record that ends it.

    ``bound_s`` (branch and bound): a trial at least this slow cannot win (``slow``).
    """

    def __init__(
        self,
        base: Profile,
        clearance: ClearanceFn,
        settings: VerifySettings,
        method: str,
        bound_s: float,
    ) -> None:
        self.base = base
        self.clearance = clearance
        self.settings = settings
        self.method = method
        self.bound_s = bound_s
        self.simulated = 0
        self.cycles = 0
        # Rounds of an earlier tightening pass, counted into every result's iterations.
        self.rounds_before = 0

    def check(
        self,
        profiles: Sequence[Profile],
        pass_fail_only: bool = False,
        parent: Verdict | None = None,
        until_s: float | None = None,
    ) -> list[Verdict]:
        """``verify_many`` of the profiles, counted: each run starts from the checkpoints of
        ``parent`` (a verdict of this search; ``None`` = at rest) where it can, and ends at
        ``until_s`` (s; ``None`` = at the end)."""
        if not profiles:
            return []
        n = len(profiles)
        verdicts = verify_many(
            profiles, self.clearance, self.settings, pass_fail_only, [parent] * n, [until_s] * n
        )
        self.simulated += n
        self.cycles += sum(r.steps - r.first_cycle for v in verdicts for r in v.results)
        return verdicts

    def slow(self, profile: Profile, bound_s: float | None = None) -> bool:
        """Whether ``profile`` is too slow to win against the bound (``bound_s`` s, else the
        search's), whether it passes or not."""
        return profile.duration_s >= (self.bound_s if bound_s is None else bound_s)

    def done(
        self, profile: Profile, verdict: Verdict, iterations: int, outpaced: bool = False
    ) -> Verified:
        """The search's result: ``profile`` with its verdict after ``iterations`` rounds (the
        verdict without its reference and checkpoints: nothing starts from them any more)."""
        results = tuple(replace(r, checkpoints=None) for r in verdict.results)
        return Verified(
            profile=profile,
            verdict=replace(verdict, reference=None, profile=None, settings=None, results=results),
            lower_bound_s=float(self.base.t[-1]),
            method=self.method,
            iterations=iterations + self.rounds_before,
            simulated_profiles=self.simulated,
            outpaced=outpaced,
            simulated_cycles=self.cycles,
        )


def _to_the_end(_profile: Profile) -> float | None:
    return None


def try_factors(
    search: _Search,
    trial: Callable[[float], Profile],
    factors: Sequence[float],
    ok: Callable[[Verdict], bool] = lambda v: v.passed,
    parent: Verdict | None = None,
    until: Callable[[Profile], float | None] = _to_the_end,
) -> tuple[list[Profile], list[Verdict]]:
    """The trials of one round: ``trial(f)`` for each factor, mildest first, each made and
    simulated pass/fail only (from ``parent``'s checkpoints, up to ``until(profile)`` s) in
    order up to the first that is ``ok`` or too slow to win (``search.slow``; it is still
    run: if it is ok, the bisection's milder probes may beat the bound, so pruning it unrun
    would make branch and bound's answer differ from verifying every route; every stronger
    one is slower still).

    One at a time, mildest first: a failing lane stops at its first breach, so a round costs
    about one run of the stretch judged, where running them all as parallel lanes ran every
    passing one to the end and then kept only the mildest.

    Returns:
        ``(profiles, verdicts)``; the caller tells whether the trial it goes on from is too
        slow to win (``search.slow``) before running it any further.
    """
    profiles: list[Profile] = []
    verdicts: list[Verdict] = []
    for f in factors:
        profiles.append(trial(f))
        verdicts.extend(search.check(profiles[-1:], True, parent, until(profiles[-1])))
        if search.slow(profiles[-1]) or ok(verdicts[-1]):
            break
    return profiles, verdicts


def refine(
    search: _Search,
    trial: Callable[[float], Profile],
    factors: Sequence[float],
    tried: tuple[list[Profile], list[Verdict]],
    failing: Profile,
    bound_s: float,
    ok: Callable[[Verdict], bool] = lambda v: v.passed,
    parent: Verdict | None = None,
    until: Callable[[Profile], float | None] = _to_the_end,
) -> tuple[tuple[Profile, Verdict], float]:
    """The bisection of a round (``try_factors``) whose last trial is ``ok``: between its
    factor and the next milder one (1, the round's ``failing`` profile, when the mildest
    was ok), to ``refine_time_tolerance`` (``_bisect``), pruned by ``bound_s`` (s).

    Returns:
        ``((profile, verdict) of the mildest ok factor, that factor)``.
    """
    profiles, verdicts = tried
    k = len(verdicts) - 1
    f_fail, failed = milder(factors, profiles, failing)
    best, _, f_best = _bisect(
        search, trial, factors[k], f_fail, (profiles[k], verdicts[k]), failed.duration_s,
        probes=2, bound_s=bound_s, time_tolerance=search.settings.refine_time_tolerance,
        ok=ok, parent=parent, until=until,
    )  # fmt: skip
    return best, f_best


def milder(
    factors: Sequence[float], profiles: Sequence[Profile], failing: Profile
) -> tuple[float, Profile]:
    """The factor and the failing profile next milder than a round's last trial (of
    ``profiles``, tried with ``factors`` in order): the one before it, else 1 and the
    round's ``failing`` profile."""
    k = len(profiles) - 1
    return (factors[k - 1], profiles[k - 1]) if k > 0 else (1.0, failing)


def _bisect(
    search: _Search,
    trial: Callable[[float], Profile],
    lo: float,
    hi: float,
    best: tuple[Profile, Verdict],
    t_fail: float,
    probes: int,
    bound_s: float,
    max_rounds: float = math.inf,
    time_tolerance: float | None = None,
    ok: Callable[[Verdict], bool] = lambda v: v.passed,
    parent: Verdict | None = None,
    until: Callable[[Profile], float | None] = _to_the_end,
) -> tuple[tuple[Profile, Verdict], int, float]:
    """The mildest passing tightening factor between a passing ``lo`` and a failing ``hi``.

    Each round tries ``probes`` factors evenly inside (lo, hi), the mildest first, one at a time
    and pass or fail only, up to the first that passes (a passing run goes to the end, a failing
    one stops at its breach: at most one full-length run per round), and keeps the interval
    between it and the next milder failing probe, until it is narrower than
    ``bisect_tolerance`` × hi, ``max_rounds`` rounds ran, or (with a ``time_tolerance``) the
    passing profile is at most that fraction slower than the failing one (time ``t_fail`` s).
    Probes at least ``bound_s`` slow cannot win and are not simulated: they only narrow the
    interval.

    Args:
        trial: the profile of a factor.
        best: ``lo``'s profile and verdict.
        ok: what passing means (a sweep's: nothing fails up to its site's end).
        parent, until: where the probes' runs start and end (``_Search.check``).

    Returns:
        ``((profile, verdict) of the mildest passing factor, rounds run, that factor)``.
    """
    rounds = 0
    best_f = lo
    while (
        rounds < max_rounds
        and hi - lo > search.settings.bisect_tolerance * hi
        and (time_tolerance is None or best[0].duration_s - t_fail > time_tolerance * t_fail)
    ):
        rounds += 1
        new_lo, new_hi = lo, hi
        for f in np.linspace(lo, hi, probes + 2)[-2:0:-1].tolist():
            p = trial(f)
            if search.slow(p, bound_s):
                # So is every stronger probe: they only narrow the interval.
                new_lo = f
                break
            v = search.check([p], True, parent, until(p))[0]
            if ok(v):
                new_lo, best, best_f = f, (p, v), f
                break
            new_hi, t_fail = f, p.duration_s
        lo, hi = new_lo, new_hi
    return best, rounds, best_f


def _window_weight(
    profile: Profile, fail_s: Sequence[float], settings: VerifySettings
) -> np.ndarray:
    """Where to slow down, in [0, 1] per grid point, Shape (N + 1,).

    1 inside the windows around the failures, windows closer than ``2 window_m`` merged (a short
    gap at full speed between two slowed stretches is where the next failure would be), then a
    linear ramp of ``window_m`` on either side so the slow-down does not start as a step.
    """
    s = profile.s
    sf = np.asarray(fail_s, dtype=float).reshape(-1)
    half = settings.window_m + settings.window_time_s * profile.speed_at(sf)
    # The cause of a failure lies mostly before it (the error builds up while driving in).
    # Grid points with lo <= s <= hi of some failure, marked through a difference array.
    first = np.searchsorted(s, sf - 1.5 * half, side="left")
    stop = np.searchsorted(s, sf + 0.5 * half, side="right")
    marks = np.zeros(s.size + 1, dtype=np.int64)
    np.add.at(marks, first, 1)
    np.add.at(marks, stop, -1)
    mask = np.cumsum(marks[:-1]) > 0
    if not np.any(mask):
        return mask.astype(float)
    ds = float(np.mean(np.diff(s)))
    gap = max(int(round(2.0 * settings.window_m / ds)), 1)
    mask = ndimage.binary_closing(np.pad(mask, gap), structure=np.ones(gap + 1))[gap:-gap]
    dist = ndimage.distance_transform_edt(~mask) * ds
    return np.clip(1.0 - dist / settings.window_m, 0.0, 1.0)


def _shrunk(tau: np.ndarray, weight: np.ndarray, factor: float, settings: VerifySettings):
    return np.maximum(tau * (1.0 - (1.0 - factor) * weight), settings.min_tightening)


def _reprofile(base: Profile, tau: np.ndarray, tighten_speed: bool = True) -> Profile:
    """``base`` re-solved under tightening factors τ (Shape (N + 1,); on the speed bounds too
    with ``tighten_speed``), shaped as ``base``."""
    return time_optimal_profile(
        base.path,
        base.heading,
        base.vehicle,
        s_grid=base.s,
        tightening=tau,
        zones=base.zones,
        tighten_speed=tighten_speed,
    ).shaped(base.shaping_s)


def windowed_trial(
    parent: Profile,
    tau: np.ndarray,
    weight: np.ndarray,
    settings: VerifySettings,
    tighten_speed: bool,
    factor: float,
) -> Profile:
    """``parent`` re-solved with τ × ``factor`` inside the windows (``weight``, ``_shrunk``; on
    the speed bounds too with ``tighten_speed``) and shaped as ``parent``, re-solved from
    ``parent`` (solved under τ, Shape (N + 1,), with the same ``tighten_speed``) only over a
    window around where the new factors differ from τ (``planner.speed.window``): the profile
    ``_reprofile`` would solve whole, to float rounding."""
    return windowed_profile(parent, _shrunk(tau, weight, factor, settings), tighten_speed)
