"""One machine-readable line per benchmark figure, read by ``bench/run_all.py``.

A bench script prints human-readable text freely and, for each figure, one line
``RESULT {json}`` with the figure, its baseline measured in the same run, their ratio and the
goal, so the runner never has to parse prose.
"""

from __future__ import annotations

import json
import math
import operator

_OPS = {"<=": operator.le, "<": operator.lt, ">=": operator.ge, ">": operator.gt}


def result(
    name: str,
    value: float,
    unit: str,
    *,
    baseline: str = "",
    baseline_value: float | None = None,
    ratio: float | None = None,
    goal: str = "",
    note: str = "",
) -> dict:
    """Print and return one figure.

    Args:
        name: what was measured ("skeleton build, Nav2 warehouse").
        value: the figure, in ``unit``.
        baseline: what it is compared with; ``baseline_value`` its figure in the same unit.
        ratio: the compared quantity (defaults to value / baseline_value); the goal applies to it.
        goal: ``"<= 1.0"``, ``">= 1.7"``, ... on the ratio (on the value when there is no
            baseline); empty when the figure is reported without a goal.
    """
    if ratio is None and baseline_value not in (None, 0):
        ratio = value / baseline_value
    passed = None
    if goal:
        op, _, bound = goal.partition(" ")
        subject = ratio if ratio is not None else value
        if subject is not None and math.isfinite(subject):
            passed = bool(_OPS[op](subject, float(bound)))
        else:
            passed = False
    rec = {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "ratio": ratio,
        "goal": goal,
        "pass": passed,
        "note": note,
    }
    print("RESULT " + json.dumps(rec), flush=True)
    return rec
