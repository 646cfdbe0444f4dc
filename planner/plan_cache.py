"""Reuse of verified plans across queries on one prepared map (a fleet repeats station to station).

A ``PlanCache`` belongs to one ``PreparedMap`` instance, so it is dropped with it: a changed map
(new content hash), a map prepared for another vehicle or settings, or a re-weighted graph
(``dataclasses.replace`` builds a new ``PreparedMap`` with an empty cache) never sees another
map's plans. Within a map the key is everything a plan depends on: the query poses as parsed (x,
y, yaw to the bit: station coordinates repeat exactly), the query's vehicle after ``f_safe`` and
μ are applied, and every option that enters the plan. The time budget and the deadline callback
are left out of the key, but a plan they may have cut short (the call outlived its budget, or the
callback answered True) is never stored: a stored plan is exactly what an unhurried fresh plan of
the same query returns, and a hit returns that very result.

Results are shared between hits; their arrays are made read-only when stored.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import fields, replace
from typing import Any

import numpy as np

#: Plans kept per prepared map before the least recently used one is dropped.
DEFAULT_MAX_PLANS = 128


class PlanCache:
    """A bounded, thread-safe LRU map from a query key to its ``PlanResult``.

    Attributes:
        max_plans: how many plans are kept (least recently used dropped first).
        hits, misses: lookups answered and not answered so far.
    """

    def __init__(self, max_plans: int = DEFAULT_MAX_PLANS) -> None:
        if isinstance(max_plans, bool) or not isinstance(max_plans, int) or max_plans < 0:
            raise ValueError(f"max_plans must be an integer >= 0, got {max_plans!r}")
        self.max_plans = max_plans
        self.hits = 0
        self.misses = 0
        self._plans: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._plans)

    def __contains__(self, key: object) -> bool:
        """Whether a plan is stored for ``key`` (neither a hit nor a miss, nor a use)."""
        with self._lock:
            return key in self._plans

    def get(self, key: Hashable) -> Any | None:
        """The stored plan for ``key`` (and mark it recently used), or ``None``."""
        with self._lock:
            found = self._plans.get(key)
            if found is None:
                self.misses += 1
                return None
            self._plans.move_to_end(key)
            self.hits += 1
            return found

    def put(self, key: Hashable, plan: Any) -> None:
        """Store ``plan`` under ``key`` (its arrays become read-only), evicting the oldest."""
        if self.max_plans == 0:
            return
        _freeze_arrays(plan)
        with self._lock:
            self._plans[key] = plan
            self._plans.move_to_end(key)
            while len(self._plans) > self.max_plans:
                self._plans.popitem(last=False)

    def clear(self) -> None:
        """Drop every stored plan."""
        with self._lock:
            self._plans.clear()


def _freeze_arrays(plan: Any) -> None:
    # The stored result is handed to every later hit: a caller writing into its samples would
    # change what the next hit returns, so such a write fails instead.
    samples = getattr(plan, "samples", None)
    if samples is None:
        return
    for f in fields(samples):
        value = getattr(samples, f.name)
        if isinstance(value, np.ndarray):
            value.setflags(write=False)


def query_key(start: Any, goal: Any, vehicle: Any, options: Any) -> tuple:
    """The cache key of a query: poses ``(x, y, yaw)``, the resolved vehicle, and the options
    without ``time_budget_s`` and ``deadline`` (their ``vehicle`` too: a profile's name is
    reported in the result)."""
    plan_options = replace(options, time_budget_s=None, deadline=None)
    return (
        (start.x_m, start.y_m, start.yaw_rad),
        (goal.x_m, goal.y_m, goal.yaw_rad),
        vehicle,
        plan_options,
    )


class Hurry:
    """Whether a plan may have been cut short by its budget or deadline (then it is not stored).

    ``deadline`` wraps the caller's callback and notes a True answer; ``cut(elapsed_s)`` is True
    when the callback answered True or ``elapsed_s`` (measured from before the plan started, so
    at least what the planner's own clock saw) reached the budget.
    """

    def __init__(self, budget_s: float | None, deadline: Callable[[], bool] | None) -> None:
        self.budget_s = budget_s
        self._deadline = deadline
        self.fired = False

    def deadline(self) -> bool:
        """The caller's deadline callback, remembering whether it ever answered True."""
        if self._deadline is not None and self._deadline():
            self.fired = True
        return self.fired

    def cut(self, elapsed_s: float) -> bool:
        """Whether the plan that took ``elapsed_s`` may have been shortened."""
        return self.fired or (self.budget_s is not None and elapsed_s >= self.budget_s)
