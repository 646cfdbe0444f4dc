"""A query's wall-time budget and the time each stage took (``PlanResult.stage_times_s``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from planner.types import PlanTimeoutError

T = TypeVar("T")


@dataclass
class Clock:
    """The budget of one query: ``budget_s`` (s) counted from ``t0``, and/or a ``deadline``
    callback returning True when the caller wants the query to stop.

    Attributes:
        stages: wall time per stage so far (s), by stage name.
    """

    budget_s: float | None
    deadline: Callable[[], bool] | None
    t0: float = field(default_factory=time.perf_counter)
    last: float = field(default_factory=time.perf_counter)
    stages: dict[str, float] = field(default_factory=dict)

    def stage(self, name: str) -> None:
        """Charge the time since the last call to stage ``name`` (summed over repeated calls)."""
        now = time.perf_counter()
        self.stages[name] = round(self.stages.get(name, 0.0) + now - self.last, 6)
        self.last = now

    def done(self, name: str, where: str) -> None:
        """``stage(name)``, then ``check(where)``: the end of a stage that verified nothing yet."""
        self.stage(name)
        self.check(where)

    def expired(self) -> bool:
        over = self.budget_s is not None and time.perf_counter() - self.t0 > self.budget_s
        return bool(over or (self.deadline is not None and self.deadline()))

    def check(self, where: str) -> None:
        """``PlanTimeoutError`` once the budget is spent (``where`` says at which point)."""
        if self.expired():
            raise PlanTimeoutError(f"the time budget ran out {where}")

    def each(self, items: list[T], doing: str, stage: Callable[[T], T]) -> list[T]:
        """``stage`` applied to every item, checking the budget between items: nothing is
        verified yet, so running out here is a timeout, and the worker is freed one candidate
        after the deadline instead of k candidates after it."""
        out = []
        for i, item in enumerate(items):
            if i:
                self.check(f"{doing} ({i} of {len(items)} candidates done)")
            out.append(stage(item))
        return out

    def with_total(self) -> dict[str, float]:
        """The stage times and their ``total`` (s, since ``t0``)."""
        return {**self.stages, "total": round(time.perf_counter() - self.t0, 6)}
