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
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from planner.speed.profile import Profile, time_optimal_profile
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
        simulated_profiles: how many trial profiles were simulated.
        outpaced: the search stopped because no profile left to try could beat ``bound_s`` of
            the verification (every remaining one is slower); ``profile`` is then the last one
            tried and did not pass.
        simulated_cycles: control cycles simulated over all lanes (lanes that stop at their
            first breach count only what they ran).
        pending: the bisection still to run on a passing profile (``verify_local(...,
            defer=True)``), called with the bound (s) it may prune with; ``None`` once done.
        floor_s: with ``pending``, the time of the failing trial it starts from (s): what the
            bisection returns is never faster (a milder τ than a failing one is not tried).
    """

    profile: Profile
    verdict: Verdict
    lower_bound_s: float
    method: str
    iterations: int
    simulated_profiles: int
    outpaced: bool = False
    simulated_cycles: int = 0
    pending: Callable[[float], Verified] | None = field(default=None, repr=False, compare=False)
    floor_s: float = 0.0

    @property
    def passed(self) -> bool:
        """Whether the verified profile passed."""
        return self.verdict.passed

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
        # A sweep's runs start from the checkpoints of ``parent``'s (see ``verify_many``) and
        # end at ``until(profile)`` (s; None = at the end).
        self.parent: Verdict | None = None
        self.until: Callable[[Profile], float | None] | None = None

    def check(self, profiles: Sequence[Profile], pass_fail_only: bool = False) -> list[Verdict]:
        """``verify_many`` of the profiles."""
        if not profiles:
            return []
        parents = None if self.parent is None else [self.parent] * len(profiles)
        until = None if self.until is None else [self.until(p) for p in profiles]
        verdicts = verify_many(
            profiles, self.clearance, self.settings, pass_fail_only, parents, until
        )
        self.simulated += len(profiles)
        self.cycles += sum(r.steps - r.first_cycle for v in verdicts for r in v.results)
        return verdicts

    def first_pass(
        self, first: Profile, more: Sequence[Callable[[], Profile]]
    ) -> tuple[list[Profile], list[Verdict]]:
        """``first`` then the profiles ``more`` builds, each made and simulated (pass/fail only)
        in order up to the first that passes, and their verdicts.

        The caller wants the first passing one of an order (the mildest tightening first): a
        failing lane stops at its first breach, so trying them one at a time costs about one
        full-length run per call, where running them all as parallel lanes ran every passing
        one to the end and then kept only the mildest (and made every profile first).
        """
        profiles: list[Profile] = []
        verdicts: list[Verdict] = []
        for build in [lambda: first, *more]:
            profiles.append(build())
            verdicts.extend(self.check(profiles[-1:], pass_fail_only=True))
            if verdicts[-1].passed:
                break
        return profiles, verdicts

    def in_full(self, profile: Profile, verdict: Verdict) -> Verdict:
        """``verdict`` of ``profile``, simulated again in full if some lane of it stopped at its
        first breach (its failures further on are then unknown).

        Only the trial a round without a pass goes on from is completed: running every failed
        trial again in full (as this search did before) cost one more full-length run per
        trial and round. Taking the current profile's failures beyond the stop instead placed
        windows over the cascade of an early slip (narrow-aisle route #1: 1.067 -> 1.10).
        """
        if not any(r.stopped_on_breach for r in verdict.results):
            return verdict
        full = verify_many([profile], self.clearance, self.settings)[0]
        self.cycles += sum(r.steps - r.first_cycle for r in full.results)
        return full

    def slow(self, profile: Profile) -> bool:
        """Whether ``profile`` is too slow to win against the bound, whether it passes or not."""
        return profile.duration_s >= self.bound_s

    def done(
        self, profile: Profile, verdict: Verdict, iterations: int, outpaced: bool = False
    ) -> Verified:
        """The search's result: ``profile`` with its verdict after ``iterations`` rounds (the
        verdict without its reference and checkpoints: nothing starts from them any more)."""
        results = tuple(replace(r, checkpoints=None) for r in verdict.results)
        return Verified(
            profile=profile,
            verdict=replace(verdict, reference=None, profile=None, results=results),
            lower_bound_s=float(self.base.t[-1]),
            method=self.method,
            iterations=iterations + self.rounds_before,
            simulated_profiles=self.simulated,
            outpaced=outpaced,
            simulated_cycles=self.cycles,
        )


def _bisect(
    search: _Search,
    trial: Callable[[float], Profile],
    lo: float,
    hi: float,
    best: tuple[Profile, Verdict],
    t_fail: float,
    probes: int,
    max_rounds: float = math.inf,
    time_tolerance: float | None = None,
    ok: Callable[[Verdict], bool] = lambda v: v.passed,
) -> tuple[tuple[Profile, Verdict], int, float]:
    """The mildest passing tightening factor between a passing ``lo`` and a failing ``hi``.

    Each round tries ``probes`` factors evenly inside (lo, hi), the mildest first, one at a time
    and pass or fail only, up to the first that passes (a passing run goes to the end, a failing
    one stops at its breach: at most one full-length run per round), and keeps the interval
    between it and the next milder failing probe, until it is narrower than
    ``bisect_tolerance`` × hi, ``max_rounds`` rounds ran, or (with a ``time_tolerance``) the
    passing profile is at most that fraction slower than the failing one (time ``t_fail`` s).
    Probes too slow to win (``search.slow``) are not simulated: they only narrow the interval.

    Args:
        trial: the profile of a factor.
        best: ``lo``'s profile and verdict.
        ok: what passing means (a sweep's: nothing fails up to its site's end).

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
            if search.slow(p):
                # So is every stronger probe: they only narrow the interval.
                new_lo = f
                break
            v = search.check([p], pass_fail_only=True)[0]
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


def _window_trial(
    base: Profile,
    tau: np.ndarray,
    weight: np.ndarray,
    settings: VerifySettings,
    tighten_speed: bool,
    factor: float,
) -> Profile:
    """``base`` re-solved with τ × ``factor`` inside the windows (``weight``, ``_shrunk``)."""
    return _reprofile(base, _shrunk(tau, weight, factor, settings), tighten_speed)
