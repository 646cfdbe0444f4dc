"""The verification stage of a query: branch and bound over the candidates' profiles, in order
of their lower bounds, with closed-loop verification and tightening (DESIGN §4.7)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from planner.verify.score import VerifySettings, branch_and_bound

if TYPE_CHECKING:
    from planner.result import CandidatePlan


def verify_candidates(
    records: Sequence[CandidatePlan],
    settings: VerifySettings,
    method: str,
    exhaustive: bool,
    expired: Callable[[], bool],
) -> tuple[list[CandidatePlan], int | None, bool]:
    """Every record with its branch-and-bound outcome (``ranked``), checking ``expired`` between
    candidates.

    Returns:
        ``(records, rank of the chosen one or None, whether expired() stopped the search)``.
    """
    stopped: list[bool] = []

    def out_of_time() -> bool:
        if expired():
            stopped.append(True)
            return True
        return False

    best, ranked = branch_and_bound(
        [r.trial() for r in records],
        settings,
        method=method,
        exhaustive=exhaustive,
        deadline=out_of_time,
    )
    for r in records:
        if r.path is not None:
            # The memoised profile problems are large and only the verification reuses them.
            r.path.clear()
    done = [replace(r, path=None, ranked=rk) for r, rk in zip(records, ranked, strict=True)]
    return done, best, bool(stopped)
