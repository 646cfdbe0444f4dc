"""The vocabulary every stage shares: query poses, the errors a query can end in, plan statuses."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

STATUSES = ("ok", "no_path", "no_safe_speed", "invalid_query")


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


class NoPath(Exception):  # noqa: N818 - the contract's name
    """Start and goal are valid but not connected; ``.reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class PlanTimeoutError(TimeoutError):
    """The time budget ran out before any candidate could be verified (in any stage up to and
    including verification; once one candidate is verified the query answers with it)."""
