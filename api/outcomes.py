"""The one place a query's ``planner.types.Outcome`` becomes what the service answers: an HTTP
problem for a request (``problem``), a stored item for a batch (``batch_item``).

A plan (``ok``, ``no_path``, ``no_safe_speed``) is a 200 answer and a done item. An unusable
start or goal is a 422 problem for a request, but a done item of a batch (it tells about the map).
A spent deadline is a 504 problem, or a failed item whose ``kind`` says to retry with a larger
budget; refused options or a broken map are 422 problems, or failed items.
"""

from __future__ import annotations

from typing import Any

from api.problems import ProblemError
from planner.types import Outcome

#: The ``kind`` a failed batch item records (its wire name) per outcome kind.
_FAILED_ITEM_KIND = {"timeout": "timeout", "invalid_options": "options", "invalid_map": "map"}


def problem(outcome: Outcome, deadline_s: float | None) -> ProblemError:
    """The problem a request answers with when ``outcome`` is not a plan (``deadline_s``: the
    request's deadline, for the 504 detail)."""
    if outcome.kind == "invalid_query":
        near = outcome.nearest_valid
        return ProblemError(
            422,
            outcome.detail,
            kind="invalid-query",
            reason=outcome.reason,
            nearest_valid=None if near is None else [near[0], near[1]],
        )
    if outcome.kind == "invalid_options":
        return ProblemError(422, outcome.detail, kind="invalid-options")
    if outcome.kind == "timeout":
        return ProblemError(
            504,
            f"The plan did not finish within the deadline of {deadline_s:g} s: {outcome.detail}",
            kind="deadline-exceeded",
        )
    return ProblemError(422, outcome.detail, kind="invalid-map")


def batch_item(outcome: Outcome, attempts: int = 1) -> tuple[str, dict[str, Any]]:
    """``(item status, stored result)`` of a batch item that ended in ``outcome`` after
    ``attempts`` runs (more than one when a worker died under it)."""
    if outcome.planned:
        row = outcome.row()
        return "done", row if attempts == 1 else {**row, "attempts": attempts}
    if outcome.kind == "invalid_query":
        return "done", outcome.row()
    return "failed", {"error": outcome.detail, "kind": _FAILED_ITEM_KIND[outcome.kind]}


def qualify_item(reply: dict[str, Any], attempts: int = 1) -> tuple[str, dict[str, Any]]:
    """``(item status, stored result)`` of a qualification item from ``worker.qualify_task``'s
    ``{"result": ...}`` or ``{"error": {"kind", "detail"}}``."""
    if "error" in reply:
        err = reply["error"]
        return "failed", {"error": err.get("detail"), "kind": err.get("kind")}
    row = reply["result"]
    return "done", row if attempts == 1 else {**row, "attempts": attempts}
