"""Reuse of verified plans across queries: a hit is the fresh plan's result, and the cache forgets
what a changed map, vehicle or option would plan differently."""

from __future__ import annotations

import contextlib
import pickle
from dataclasses import replace

import numpy as np
import pytest

from dynamics import Vehicle
from planner import PlanOptions
from planner.maps import map_from_dict
from planner.pipeline import plan_prepared, prepare_map
from planner.plan_cache import PlanCache
from planner.types import PlanTimeoutError
from tests.loop_room import LOOP_GOAL as GOAL
from tests.loop_room import LOOP_ROOM as ROOM
from tests.loop_room import LOOP_START as START

FAST = PlanOptions(k=2)


@pytest.fixture(scope="module")
def room():
    return map_from_dict(ROOM)


@pytest.fixture(scope="module")
def prepared(room):
    return prepare_map(room)


def _same_plan(a, b) -> None:
    """Every figure and array of two plans agrees exactly (timings aside)."""
    da, db = a.to_dict(), b.to_dict()
    for d in (da, db):
        d.pop("stage_times_s")
    assert da == db
    for name in ("t", "x", "y", "yaw", "v", "s"):
        np.testing.assert_array_equal(getattr(a.samples, name), getattr(b.samples, name))
    np.testing.assert_array_equal(a.profile.sdot, b.profile.sdot)


def test_a_hit_returns_the_fresh_plan_of_the_same_query(room, prepared) -> None:
    first = plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    assert first.status == "ok", first.reason
    hits = prepared.plans.hits
    again = plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    assert prepared.plans.hits == hits + 1
    assert again is first
    # Fresh, on a map prepared anew (no cache shared): the same verified result.
    fresh = plan_prepared(prepare_map(room), START, GOAL, FAST)
    _same_plan(again, fresh)
    assert fresh.duration_s >= fresh.lower_bound_s


def test_other_poses_vehicles_and_options_miss(prepared) -> None:
    plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    misses = prepared.plans.misses
    moved = (START[0] + 1e-3, START[1], START[2])
    other = [
        (moved, GOAL, FAST),
        (START, GOAL, replace(FAST, f_safe_n=prepared.vehicle.f_safe + 50.0)),
        (START, GOAL, replace(FAST, vehicle=replace(Vehicle(), body_mass_kg=120.0))),
        (START, GOAL, replace(FAST, heading="tangent")),
    ]
    results = [plan_prepared(prepared, s, g, o, reuse=True) for s, g, o in other]
    assert prepared.plans.misses == misses + len(other)
    assert results[0].start.x_m == pytest.approx(moved[0])
    assert results[1].f_safe_n == pytest.approx(prepared.vehicle.f_safe + 50.0)
    # The budget is not part of the key: an unhurried plan answers a budgeted query.
    hits = prepared.plans.hits
    plan_prepared(prepared, START, GOAL, replace(FAST, time_budget_s=60.0), reuse=True)
    assert prepared.plans.hits == hits + 1


def test_a_plan_cut_short_by_its_deadline_is_not_stored(prepared) -> None:
    calls = {"n": 0}

    def late() -> bool:
        calls["n"] += 1
        return calls["n"] > 3  # stops once the candidates are found

    opts = replace(FAST, k=3, exhaustive=True, deadline=late)
    goal = (GOAL[0], GOAL[1] - 0.5, GOAL[2])
    size = len(prepared.plans)
    with contextlib.suppress(PlanTimeoutError):  # or a result with candidates left unverified
        plan_prepared(prepared, START, goal, opts, reuse=True)
    assert len(prepared.plans) == size
    # The same query unhurried is planned (a miss), then stored.
    misses = prepared.plans.misses
    plan_prepared(prepared, START, goal, replace(opts, deadline=None), reuse=True)
    assert prepared.plans.misses == misses + 1 and len(prepared.plans) == size + 1


def test_a_changed_or_reloaded_map_starts_empty(prepared) -> None:
    plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    assert len(prepared.plans) >= 1
    assert len(replace(prepared, graph=prepared.graph).plans) == 0
    assert len(pickle.loads(pickle.dumps(prepared)).plans) == 0
    small = prepare_map(map_from_dict(ROOM), replace(Vehicle(), side_m=1.6))
    assert len(small.plans) == 0


def test_stored_samples_are_read_only(prepared) -> None:
    result = plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    with pytest.raises(ValueError):
        result.samples.x[0] = 0.0


def test_the_cache_keeps_the_most_recently_used() -> None:
    cache = PlanCache(max_plans=2)
    for k in "abc":
        cache.put(k, k.upper())
        if k == "b":
            assert cache.get("a") == "A"  # a is now newer than b
    assert cache.get("b") is None and cache.get("a") == "A" and cache.get("c") == "C"
    assert len(cache) == 2
    with pytest.raises(ValueError, match="max_plans"):
        PlanCache(max_plans=-1)


def test_is_stored_names_the_plans_a_later_query_gets_and_counts_nothing(room) -> None:
    from planner.pipeline import is_stored

    prepared = prepare_map(room)
    assert not is_stored(prepared, START, GOAL, FAST)
    plan_prepared(prepared, START, GOAL, FAST, reuse=True)
    counts = (prepared.plans.hits, prepared.plans.misses)
    assert is_stored(prepared, START, GOAL, FAST)
    # The budget and deadline are not part of the query; another option is another query.
    assert is_stored(prepared, START, GOAL, replace(FAST, time_budget_s=30.0))
    assert not is_stored(prepared, START, GOAL, replace(FAST, k=3))
    assert not is_stored(prepared, GOAL, START, FAST)
    assert (prepared.plans.hits, prepared.plans.misses) == counts
