"""The vocabulary every stage shares: query poses, the errors a query can end in, plan statuses."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, get_args

#: How a query ends: a plan (``ok``), a valid query without one (``no_path``, ``no_safe_speed``),
#: a start or goal unusable in itself (``invalid_query``) or the time budget spent before any
#: candidate was verified (``timeout``).
Status = Literal["ok", "no_path", "no_safe_speed", "invalid_query", "timeout"]
STATUSES: tuple[str, ...] = get_args(Status)

#: What a service call for one query can end in: a ``Status``, or its input refused before
#: planning (``invalid_options``: the plan options; ``invalid_map``: the stored map).
OutcomeKind = Literal[Status, "invalid_options", "invalid_map"]


@dataclass(frozen=True)
class Pose:
    """A planar pose of the mass centre: position (m, map frame) and yaw (rad)."""

    x_m: float
    y_m: float
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise QueryError(f"pose {name} must be a number, got {value!r}", "invalid")
            if not math.isfinite(value):
                raise QueryError(f"pose {name} must be finite, got {value!r}", "invalid")
            object.__setattr__(self, name, float(value))


class QueryError(ValueError):
    """A start or goal that cannot be used; ``.reason`` says why, ``.nearest_valid`` where to go."""

    def __init__(self, message: str, reason: str, nearest_valid: tuple[float, float] | None = None):
        super().__init__(message)
        self.reason = reason
        self.nearest_valid = nearest_valid


def as_pose(p: Any, role: str) -> Pose:
    """A ``Pose`` from a ``Pose``, a mapping ``{x, y[, yaw]}`` or a sequence ``(x, y[, yaw])``
    (m, m, rad); ``QueryError`` naming ``role`` (``start``, ``goal``) otherwise."""
    if isinstance(p, Pose):
        return p
    if isinstance(p, Mapping):
        return Pose(float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0)))
    try:
        values = [float(v) for v in p]
    except (TypeError, ValueError):
        raise QueryError(f"{role} must be a Pose or (x, y, yaw), got {p!r}", "invalid") from None
    if len(values) not in (2, 3):
        raise QueryError(f"{role} must be (x, y[, yaw]), got {p!r}", "invalid")
    return Pose(*values)


class NoPath(Exception):  # noqa: N818 - the contract's name
    """Start and goal are valid but not connected; ``.reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class PlanTimeoutError(TimeoutError):
    """The time budget ran out before any candidate could be verified (in any stage up to and
    including verification; once one candidate is verified the query answers with it)."""


@dataclass(frozen=True)
class Outcome:
    """How one query ended, as plain picklable data (it crosses process boundaries).

    Attributes:
        kind: see ``OutcomeKind``.
        detail: the human-readable message (empty for a plan).
        reason: the machine-readable cause: ``QueryError.reason`` for ``invalid_query`` (e.g.
            ``outside_territory``), ``time_budget`` for ``timeout``.
        nearest_valid: for ``invalid_query``, the nearest usable point (m), if known.
        result: for ``ok``, ``no_path`` and ``no_safe_speed``, the ``PlanResult.to_dict()``.
    """

    kind: OutcomeKind
    detail: str = ""
    reason: str = ""
    nearest_valid: tuple[float, float] | None = None
    result: Mapping[str, Any] | None = None

    @property
    def planned(self) -> bool:
        """Whether the planner answered (``result`` is set)."""
        return self.result is not None

    @classmethod
    def of_result(cls, result: Mapping[str, Any]) -> Outcome:
        return cls(kind=result["status"], result=result)

    @classmethod
    def of_query_error(cls, exc: QueryError) -> Outcome:
        near = exc.nearest_valid
        return cls(
            "invalid_query",
            str(exc),
            str(exc.reason),
            None if near is None else (float(near[0]), float(near[1])),
        )

    @classmethod
    def of_timeout(cls, detail: str) -> Outcome:
        return cls("timeout", detail, "time_budget")

    def row(self) -> dict[str, Any]:
        """The query's row in a batch: the plan dict, or status, reason and detail."""
        if self.result is not None:
            return dict(self.result)
        return {"status": self.kind, "reason": self.reason, "detail": self.detail, "candidates": []}
