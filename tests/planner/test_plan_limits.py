"""The compute limits a query cannot get around: grid steps, robust scenarios, simulation horizon.

Each is a bound on memory or time that a single query could otherwise blow up (a 1e-9 s sample
step asked numpy for 62 GiB); the bounds are ``planner.pipeline`` constants, documented in
``docs/operations.md``.
"""

from __future__ import annotations

import math

import pytest

import planner.speed.stage as speed_stage
from planner.maps import map_from_dict
from planner.pipeline import (
    MAX_ROBUST_SCENARIOS,
    MIN_GRID_STEP,
    PlanOptions,
    plan_prepared,
    prepare_map,
)

HALL = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "properties": {"role": "boundary"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[0, 0], [16, 0], [16, 8], [0, 8], [0, 0]]],
            },
        }
    ],
}
START, GOAL = (3.0, 4.0, 0.0), (13.0, 4.0, 0.0)


@pytest.fixture(scope="module")
def prepared():
    return prepare_map(map_from_dict(HALL))


@pytest.mark.parametrize("name", sorted(MIN_GRID_STEP))
def test_grid_steps_below_the_minimum_are_refused(name: str) -> None:
    floor = MIN_GRID_STEP[name]
    with pytest.raises(ValueError, match=f"{name} must be at least"):
        PlanOptions(**{name: floor / 10})
    PlanOptions(**{name: floor})  # the floor itself is allowed


def test_robust_scenarios_are_capped() -> None:
    one = {"name": "s", "burden": True, "burden_wheel": 0, "model_mass_scale": 1.0}
    PlanOptions(robust=[one] * MAX_ROBUST_SCENARIOS)
    with pytest.raises(ValueError, match=f"at most {MAX_ROBUST_SCENARIOS}"):
        PlanOptions(robust=[one] * (MAX_ROBUST_SCENARIOS + 1))


def test_candidates_beyond_the_horizon_are_rejected_with_the_reason(
    prepared, monkeypatch: pytest.MonkeyPatch
) -> None:
    ok = plan_prepared(prepared, START, GOAL, PlanOptions(k=2))
    assert ok.status == "ok" and math.isfinite(ok.duration_s)
    # A horizon shorter than the fastest traversal: nothing may be simulated, and the answer
    # says why instead of running a simulation longer than allowed.
    monkeypatch.setattr(speed_stage, "MAX_SIMULATION_HORIZON_S", 0.5 * ok.lower_bound_s)
    res = plan_prepared(prepared, START, GOAL, PlanOptions(k=2))
    assert res.status == "no_safe_speed"
    assert "simulation horizon" in res.reason
    assert all(not c["chosen"] for c in res.to_dict()["candidates"])
