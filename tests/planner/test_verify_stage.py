"""The verification stage's records: a path branch and bound did not simulate keeps its
grid-only profile, whose binding runs (computed on first use, from its problem set up again) are
those of the same profile solved afresh."""

from __future__ import annotations

import pytest

from planner import PlanOptions
from planner.maps import load_example
from planner.path.path_cache import CachedPath
from planner.pipeline import plan_prepared, prepare_map
from planner.speed.profile import time_optimal_profile


@pytest.fixture(scope="module")
def planned():
    prepared = prepare_map(load_example())
    q = prepared.example_query
    options = PlanOptions()
    return plan_prepared(prepared, q["start"], q["goal"], options), options


def _unsimulated(result) -> list:
    """The ranked path variants the verification did not simulate."""
    return [
        v
        for record in result.candidates
        for v in record.variants
        if v.profile is not None and v.ranked is not None and v.ranked.verified is None
    ]


def test_unsimulated_paths_bind_as_their_profile_solved_afresh(planned):
    result, options = planned
    variants = _unsimulated(result)
    for v in variants:
        prof = v.profile
        assert callable(prof.bound_by)  # not computed until asked for
        fresh = time_optimal_profile(
            CachedPath(v.spline), prof.heading, prof.vehicle, s_grid=prof.s, dense=False,
            zones=prof.zones,
        )  # fmt: skip
        assert prof.duration_s == fresh.duration_s
        assert prof.binding == fresh.binding
        assert prof.binding and prof.binding[0][0] == 0.0
    assert len(variants) >= 3


def test_binding_runs_computed_on_first_use_keep_no_problem_on_the_path(planned):
    # the problem set up again for them is not memoised on the path: the memory releasing it
    # freed stays free (and no memo is written from whichever thread reads the result)
    result, _ = planned
    variants = _unsimulated(result)
    for v in variants:
        assert v.profile.binding
        assert not [k for k in v.profile.path._memo if k[0][0] == "profile-setup"]
    assert len(variants) >= 3
