"""The speed stage of one plan alone (``planner.speed.stage.profile_candidate``: the yaw
searches, the bending for time and the lower-bound profiles, i.e. the plan's ``profile`` and
``geometry`` stages), re-run on the inputs a plan gave it, in CPU time: the load-insensitive
figure of those two stages.
"""

from __future__ import annotations

import os
import time
from unittest import mock

from _report import result  # bench/ is on the path of every bench script

import planner.pipeline as pipeline
from planner.path.variants import PathVariants
from planner.speed.stage import profile_candidate


def capture(prepared, start, goal, options) -> list[tuple]:
    """Plan once; each candidate's speed-stage inputs (record, query, territory, spline margin,
    geometry mode, clearance weight)."""
    seen: list[tuple] = []

    def spy(record, q, paths, geometry, clearance_weight, clock):
        seen.append((record, q, paths.geometry, paths.margin_m, geometry, clearance_weight))
        return profile_candidate(record, q, paths, geometry, clearance_weight, clock)

    with mock.patch.object(pipeline, "profile_candidate", spy):
        pipeline.plan_prepared(prepared, start, goal, options)
    return seen


class _CpuClock:
    """A ``planner.budget.Clock`` stand-in charging CPU time (s) per stage, never expired."""

    def __init__(self) -> None:
        self.last = time.process_time()
        self.stages: dict[str, float] = {}

    def expired(self) -> bool:
        return False

    def stage(self, name: str) -> None:
        now = time.process_time()
        self.stages[name] = self.stages.get(name, 0.0) + now - self.last
        self.last = now


def speed_stage_cpu(seen: list[tuple], repeats: int) -> tuple[float, dict[str, float]]:
    """Least CPU time (s) over ``repeats`` runs of the speed stage on every captured
    candidate (each with the fresh per-query ``PathVariants`` a plan makes), and its split by
    stage (``profile``, ``geometry``)."""
    best: tuple[float, dict[str, float]] = (float("inf"), {})
    for _ in range(repeats):
        stages: dict[str, float] = {}
        c0 = time.process_time()
        for record, q, territory, margin_m, geometry, weight in seen:
            clock = _CpuClock()
            profile_candidate(record, q, PathVariants(territory, margin_m), geometry, weight, clock)
            clock.stage("profile")
            for name, cpu in clock.stages.items():
                stages[name] = stages.get(name, 0.0) + cpu
        total = time.process_time() - c0
        if total < best[0]:
            best = (total, stages)
    return best


def report(prepared, start, goal, options, repeats: int, plan_cpu_s: float) -> dict:
    """The speed stage's CPU time alone on this query, best of ``repeats``, as a RESULT line
    (``bench/_report.py``) against the whole plan's CPU time ``plan_cpu_s`` (s) measured in
    the same run (the ratio: the stage's share of the plan), with the load average."""
    total, stages = speed_stage_cpu(capture(prepared, start, goal, options), repeats)
    split = ", ".join(f"{k} {v:.3f} s" for k, v in stages.items())
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return result(
        "speed stage alone (profile + geometry), CPU",
        total,
        "s",
        baseline="the whole plan's CPU time, same run",
        baseline_value=plan_cpu_s,
        note=f"{split}; best of {repeats}; load {load}",
    )
