"""The query's time budget inside the candidate loops: splines, profiles and verification stop
one candidate after the budget runs out, keep what is verified, and time out when nothing is."""

from __future__ import annotations

import math
import time
import types

import pytest

import planner.graph.stage as graph_stage
import planner.path.stage as path_stage
import planner.speed.stage as speed_stage
import planner.verify.branch as branch_mod
import planner.verify.stage as verify_stage
from planner.batch import BatchQuery, run_batch
from planner.graph.candidates import find_candidates
from planner.maps import map_from_dict
from planner.pipeline import PlanOptions, PlanTimeoutError, plan_prepared, prepare_map
from planner.types import Pose
from tests.loop_room import LOOP_GOAL as GOAL
from tests.loop_room import LOOP_ROOM as ROOM
from tests.loop_room import LOOP_START as START


@pytest.fixture(scope="module")
def prepared():
    return prepare_map(map_from_dict(ROOM))


@pytest.fixture(scope="module")
def n_candidates(prepared) -> int:
    cands = find_candidates(
        prepared.graph,
        prepared.territory,
        Pose(*START),
        Pose(*GOAL),
        prepared.vehicle,
        k=PlanOptions().k,
    )
    assert len(cands) >= 2, "the loop room must offer several candidates"
    return len(cands)


def counting(monkeypatch, module, name: str, calls: dict[str, int], before=None):
    """Replace ``module.name`` by a wrapper that counts its calls in ``calls[name]``."""
    real = getattr(module, name)

    def wrapper(*args, **kwargs):
        calls[name] += 1
        if before is not None:
            before()
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


def test_splines_stop_after_the_first_candidate(monkeypatch, prepared, n_candidates) -> None:
    calls = {"fit_spline": 0, "choose_heading": 0}
    counting(monkeypatch, path_stage, "fit_spline", calls)
    counting(monkeypatch, speed_stage, "choose_heading", calls)
    opts = PlanOptions(deadline=lambda: calls["fit_spline"] >= 1)
    with pytest.raises(PlanTimeoutError, match=f"fitting splines \\(1 of {n_candidates}"):
        plan_prepared(prepared, START, GOAL, opts)
    assert calls == {"fit_spline": 1, "choose_heading": 0}


def test_profiles_stop_after_the_first_candidate(monkeypatch, prepared, n_candidates) -> None:
    calls = {"fit_spline": 0, "choose_heading": 0}
    counting(monkeypatch, path_stage, "fit_spline", calls)
    counting(monkeypatch, speed_stage, "choose_heading", calls)
    opts = PlanOptions(deadline=lambda: calls["choose_heading"] >= 1)
    with pytest.raises(PlanTimeoutError, match=f"speed profiles \\(1 of {n_candidates}"):
        plan_prepared(prepared, START, GOAL, opts)
    # Every spline was fitted (the stage ran in time), then one profile only.
    assert calls == {"fit_spline": n_candidates, "choose_heading": 1}


def test_a_tiny_wall_time_budget_stops_the_spline_loop(monkeypatch, prepared) -> None:
    # The budget itself (not a callback): candidates come at once, each spline takes longer than
    # the whole budget, so the loop stops after the first candidate's check.
    cands = find_candidates(
        prepared.graph, prepared.territory, Pose(*START), Pose(*GOAL), prepared.vehicle, k=5
    )
    monkeypatch.setattr(graph_stage, "find_candidates", lambda *a, **k: cands)
    calls = {"fit_spline": 0}
    counting(monkeypatch, path_stage, "fit_spline", calls, before=lambda: time.sleep(1.0))
    with pytest.raises(PlanTimeoutError, match="fitting splines"):
        plan_prepared(prepared, START, GOAL, PlanOptions(time_budget_s=0.5))
    assert calls["fit_spline"] == 1 < len(cands)


def test_verification_past_the_budget_with_nothing_verified_is_a_timeout(
    monkeypatch, prepared, n_candidates
) -> None:
    calls = {"verify_local": 0}

    def failing(profile, clearance, settings, bound_s=math.inf):
        calls["verify_local"] += 1
        verdict = types.SimpleNamespace(passed=False, reasons=("forced failure",))
        return types.SimpleNamespace(
            outpaced=False,
            passed=False,
            verdict=verdict,
            duration_s=profile.duration_s,
        )

    monkeypatch.setattr(branch_mod, "verify_local", failing)
    # The message counts paths (a candidate's skeleton path and its bent one), as branch and
    # bound was given them.
    given = []
    real_bb = verify_stage.branch_and_bound

    def recorded(trials, *args, **kwargs):
        given.extend(trials)
        return real_bb(trials, *args, **kwargs)

    monkeypatch.setattr(verify_stage, "branch_and_bound", recorded)
    opts = PlanOptions(deadline=lambda: calls["verify_local"] >= 1)
    with pytest.raises(PlanTimeoutError, match="verifying candidates") as caught:
        plan_prepared(prepared, START, GOAL, opts)
    assert len(given) > n_candidates  # some candidate has a bent path too
    assert f"(1 of {len(given)} paths of the {n_candidates} candidates simulated" in str(
        caught.value
    )
    # Without the budget every candidate with a profile would have been simulated.
    assert calls["verify_local"] == 1


def test_verification_past_the_budget_keeps_the_verified_candidate(
    monkeypatch, prepared, n_candidates
) -> None:
    calls = {"verify_local": 0}
    counting(monkeypatch, branch_mod, "verify_local", calls)
    # Exhaustive: without the budget every candidate would be simulated, none pruned by bound.
    opts = PlanOptions(exhaustive=True, deadline=lambda: calls["verify_local"] >= 1)
    result = plan_prepared(prepared, START, GOAL, opts)
    assert calls["verify_local"] == 1
    assert result.status == "ok", result.reason
    rows = [c.to_dict() for c in result.candidates]
    chosen = [c for c in rows if c["chosen"]]
    assert len(chosen) == 1 and chosen[0]["verified_duration_s"] == result.duration_s
    rest = [c for c in rows if not c["chosen"] and c["lower_bound_s"] is not None]
    assert len(rest) >= 1
    assert all(c["rejected_reason"] == "time budget exhausted" for c in rest)


def test_batch_records_a_timed_out_query_as_a_result(prepared) -> None:
    # A budget that has run out for every query: each is a "timeout" result, none is lost and
    # the batch itself completes.
    queries = {"room": [BatchQuery(Pose(*START), Pose(*GOAL), f"q{i}") for i in range(2)]}
    report = run_batch({"room": prepared}, queries, PlanOptions(deadline=lambda: True), 400.0)
    assert [r["status"] for r in report.results["room"]] == ["timeout", "timeout"]
    assert all("time budget" in r["detail"] for r in report.results["room"])
    agg = report.aggregates["room"]
    assert agg.n_queries == 2 and agg.n_ok == 0 and agg.status_counts == {"timeout": 2}
