"""Branch and bound over routes: verify candidates in order of their lower bound, stop once the
next bound exceeds the best verified time.

A profile is only a lower bound on the traversal time (``planner.verify.verdict``), and a
verified (tightened, ``planner.verify.local`` or ``planner.verify.uniform``) one is never
faster, so the best verified time prunes every route whose lower bound exceeds it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from planner.speed.profile import Profile
from planner.verify.local import verify_local
from planner.verify.search import Verified
from planner.verify.uniform import verify_uniform
from planner.verify.verdict import ClearanceFn, VerifySettings


@dataclass(frozen=True)
class Trial:
    """A route to verify in branch and bound: its profile (lower bound) and clearance.

    Attributes:
        key: the caller's label (e.g. the candidate's rank).
        profile: the untightened profile; ``None`` when none exists (``reason`` says why).
        clearance: local clearance along the path.
        reason: why no profile exists (``profile is None``).
        dense: when given, ``profile`` is only a lower bound on the profile to verify (e.g. the
            grid-only one, admissible at its grid points: the dense one on the same grid obeys
            every limit it obeys, and more, so it is never faster), and this makes that profile,
            or returns why there is none. Branch and bound calls it only for a trial it
            would otherwise verify.
    """

    key: int
    profile: Profile | None
    clearance: ClearanceFn | None
    reason: str = ""
    dense: Callable[[], Profile | str] | None = field(default=None, repr=False, compare=False)

    @property
    def lower_bound_s(self) -> float:
        """Traversal time of the untightened profile (s), inf when there is none."""
        return math.inf if self.profile is None else self.profile.duration_s


@dataclass(frozen=True)
class Ranked:
    """Branch-and-bound outcome of one trial.

    Attributes:
        key: the trial's key.
        status: ``chosen``, ``slower`` (verified but slower, or shown unable to beat the best
            because every profile of it left to try was slower: ``verified.outpaced``),
            ``pruned`` (its lower bound exceeds the best verified time, so it was not simulated),
            ``rejected`` (no verified profile within the tightening budget) or
            ``no_safe_speed`` (no profile at all).
        reason: why it lost (empty for the chosen one).
        verified: the verification record (None when not simulated).
        profile: the profile ``Trial.dense`` made (the trial's untightened profile, whose time
            is its lower bound), ``None`` when it was not made.
    """

    key: int
    status: str
    reason: str
    verified: Verified | None
    profile: Profile | None = field(default=None, repr=False)


def branch_and_bound(
    trials: Sequence[Trial],
    settings: VerifySettings = VerifySettings(),
    method: str = "local",
    exhaustive: bool = False,
    deadline: Callable[[], bool] | None = None,
) -> tuple[int | None, list[Ranked]]:
    """Verify trials in order of their lower bound; stop once the next bound exceeds the best.

    Verified times are never below their lower bounds (tightening only slows a profile), so the
    result equals verifying every trial (``exhaustive=True``), at a fraction of the simulations.
    A trial with ``Trial.dense`` enters with its lower bound; when it comes first, its profile
    is made and it goes back in order with that profile's time, so only the trials that would
    be verified are made dense (the others stay pruned on their lower bound).

    Args:
        method: ``"local"`` (default) or ``"uniform"`` tightening.
        deadline: called between trials; True stops the search (remaining trials are pruned with
            the reason "time budget exhausted").

    Returns:
        ``(key of the chosen trial or None, one Ranked per trial in the given order)``.
    """
    if method not in ("local", "uniform"):
        raise ValueError(f"method must be 'local' or 'uniform', got {method!r}")
    # (bound, position, dense profile or None): equal bounds go in the given order.
    queue = [(tr.lower_bound_s, k, None) for k, tr in enumerate(trials)]
    heapq.heapify(queue)
    out: dict[int, Ranked] = {}
    best_t = math.inf
    while queue:
        bound, k, made = heapq.heappop(queue)
        tr = trials[k]
        if tr.profile is None:
            out[k] = Ranked(tr.key, "no_safe_speed", tr.reason or "no admissible speed", None)
            continue
        if not exhaustive and bound > best_t:
            why = f"its lower bound {bound:.2f} s exceeds the best verified {best_t:.2f} s"
            out[k] = Ranked(tr.key, "pruned", why, None, made)
            continue
        if deadline is not None and deadline():
            for _, k2, made2 in [(bound, k, made), *queue]:
                out.setdefault(
                    k2, Ranked(trials[k2].key, "pruned", "time budget exhausted", None, made2)
                )
            break
        if made is None and tr.dense is not None:
            dense = tr.dense()
            if isinstance(dense, str):
                out[k] = Ranked(tr.key, "no_safe_speed", dense, None)
            else:
                heapq.heappush(queue, (dense.duration_s, k, dense))
            continue
        ver = _verify(tr, made, settings, method, math.inf if exhaustive else best_t)
        out[k] = replace(_ranked(tr.key, ver, best_t), profile=made)
        if out[k].status == "chosen":
            best_t = min(best_t, ver.duration_s)
    return _rank_all(trials, out)


def _verify(
    tr: Trial, made: Profile | None, settings: VerifySettings, method: str, bound_s: float
) -> Verified:
    """The verification of a trial's profile (``made``, else the trial's) by ``method``."""
    profile = tr.profile if made is None else made
    if method == "uniform":
        return verify_uniform(profile, tr.clearance, settings, bound_s=bound_s)
    return verify_local(profile, tr.clearance, settings, bound_s=bound_s)


def _rank_all(trials: Sequence[Trial], out: dict[int, Ranked]) -> tuple[int | None, list[Ranked]]:
    """The chosen trial (the fastest passing; the first in order on a tie) and every trial's
    outcome in the given order: the other passing ones become ``slower``."""
    passing = [k for k in sorted(out) if out[k].status == "chosen"]
    best_k = min(passing, key=lambda k: out[k].verified.duration_s) if passing else None
    for k in passing:
        if k != best_k:
            r = out[k]
            best = out[best_k].verified.duration_s
            why = f"verified {r.verified.duration_s:.2f} s > best {best:.2f} s"
            out[k] = replace(r, status="slower", reason=why)
    ranked = [out[k] for k in range(len(trials))]
    return (trials[best_k].key if best_k is not None else None), ranked


def _ranked(key: int, ver: Verified, best_t: float) -> Ranked:
    """One verified trial's outcome against the best verified time so far (``best_t`` s):
    ``chosen`` when it passed (until a faster one comes), else why not."""
    if ver.outpaced:
        why = (
            f"cannot beat the best verified {best_t:.2f} s: the tightened profiles of it "
            "left to try are all slower or fail (a tighter limit is never faster)"
        )
        return Ranked(key, "slower", why, ver)
    if not ver.passed:
        why = "; ".join(ver.verdict.reasons) or "verification failed"
        return Ranked(key, "rejected", f"no verified speed profile: {why}", ver)
    return Ranked(key, "chosen", "", ver)
