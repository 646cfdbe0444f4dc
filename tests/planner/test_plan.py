"""planner.pipeline end to end on a small loop room (two routes round a central block)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely

from dynamics import Vehicle
from dynamics.control import ControllerSpec
from dynamics.plant import Burden, Plant
from dynamics.simulate import Lane, simulate
from planner import PlanOptions, PlanResult
from planner import plan as plan_fn
from planner.maps import map_from_dict
from planner.pipeline import plan_prepared, prepare_map
from planner.types import QueryError
from planner.verify.verdict import verify
from tests.loop_room import LOOP_GOAL as GOAL
from tests.loop_room import LOOP_ROOM as ROOM
from tests.loop_room import LOOP_START as START

DESIGN_KEYS = {"status", "duration_s", "length_m", "min_vertical_force_n", "path", "candidates"}


@pytest.fixture(scope="module")
def room():
    return map_from_dict(ROOM)


@pytest.fixture(scope="module")
def prepared(room):
    return prepare_map(room)


@pytest.fixture(scope="module")
def result(prepared):
    return plan_prepared(prepared, START, GOAL, PlanOptions())


def test_plan_is_ok_with_the_design_json(result):
    assert result.status == "ok", result.reason
    d = result.to_dict()
    assert set(d) >= DESIGN_KEYS
    json.dumps(d)  # JSON-ready
    assert d["duration_s"] == pytest.approx(result.duration_s)
    assert d["duration_s"] >= d["lower_bound_s"]
    samples = d["path"]
    for key in ("t", "x", "y", "yaw", "v"):
        assert all(key in p for p in samples)
    t = np.array([p["t"] for p in samples])
    xy = np.array([[p["x"], p["y"]] for p in samples])
    step_t = np.diff(t)
    step_s = np.hypot(*np.diff(xy, axis=0).T)
    assert np.all(step_t > 0.0)
    assert np.all((step_t <= 0.1 + 1e-9) | (step_s <= 0.1 + 1e-9))
    assert samples[0]["v"] == 0.0 and samples[-1]["v"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(xy[0], START[:2], atol=1e-3)
    np.testing.assert_allclose(xy[-1], GOAL[:2], atol=1e-3)
    assert math.remainder(samples[-1]["yaw"] - GOAL[2], 2 * math.pi) == pytest.approx(0, abs=1e-3)
    assert sum(c["chosen"] for c in d["candidates"]) == 1
    assert all(c["chosen"] or c["rejected_reason"] for c in d["candidates"])
    # The path length agrees with the samples' polyline (chords are a little shorter).
    assert step_s.sum() == pytest.approx(d["length_m"], rel=2e-3)


def test_chosen_path_resimulated_with_smaller_step_is_safe_and_inside(result, prepared):
    prof = result.profile
    reference = prof.to_reference(dt_s=0.5e-3, hold_s=0.5)  # exact path evaluation, half the Δt
    lane = Lane(reference, ControllerSpec("rfpt6", "tuned"), Plant(Vehicle(), Burden()))
    (run,) = simulate([lane], record_every=1)
    assert run.completed and run.rollover_time_s is None
    assert run.min_vertical_force_n >= Vehicle().f_safe
    inside = shapely.contains_xy(prepared.territory.geometry, run.pose[:, 0], run.pose[:, 1])
    assert inside.all()


def test_returned_plan_passes_its_own_verification_again(result, prepared):
    from planner.space.clearance import path_clearance

    clearance, _ = path_clearance(result.spline, prepared.territory.geometry)
    verdict = verify(result.profile, clearance, PlanOptions().verify_settings())
    assert verdict.passed
    assert verdict.min_vertical_force_n == pytest.approx(result.min_vertical_force_n)


def test_a_plan_the_simulation_rejects_is_never_ok(prepared):
    # Without feedback and with the model's mass off by half, the burden drags the vehicle off
    # the path whatever the speed: verification must reject every candidate.
    opts = PlanOptions(controller="feedforward", model_mass_scale=0.5)
    res = plan_prepared(prepared, START, GOAL, opts)
    assert res.status == "no_safe_speed"
    assert res.duration_s is None and res.to_dict()["path"] == []
    assert all(c.to_dict()["status"] in ("rejected", "no_safe_speed") for c in res.candidates)
    assert "territory" in res.reason


def test_branch_and_bound_returns_the_same_path_as_verifying_all(prepared, result):
    full = plan_prepared(prepared, START, GOAL, PlanOptions(exhaustive=True))
    assert full.status == "ok"
    chosen = [c.rank for c in full.candidates if c.chosen]
    assert chosen == [c.rank for c in result.candidates if c.chosen]
    assert full.duration_s == pytest.approx(result.duration_s)
    np.testing.assert_allclose(full.samples.x, result.samples.x)


def test_local_tightening_no_slower_than_uniform_on_the_plan(prepared, result):
    uniform = plan_prepared(prepared, START, GOAL, PlanOptions(tightening="uniform"))
    assert uniform.status == "ok"
    assert result.duration_s <= uniform.duration_s + 1e-9


def test_no_safe_speed_when_f_safe_exceeds_the_static_load(prepared):
    res = plan_prepared(prepared, START, GOAL, PlanOptions(f_safe_n=800.0))
    assert Vehicle().static_wheel_load_n < 800.0
    assert res.status == "no_safe_speed"
    assert "standing still" in res.reason
    assert res.to_dict()["status"] == "no_safe_speed"


def test_robust_mode_runs_every_scenario(prepared):
    res = plan_prepared(prepared, START, GOAL, PlanOptions(robust="burden-wheels", k=1))
    assert res.status == "ok"
    assert list(res.verification.scenarios) == ["burden-A", "burden-B", "burden-C"]


def test_invalid_queries(room, prepared):
    inside_block = (10.0, 6.0, 0.0)
    with pytest.raises(QueryError):
        plan_prepared(prepared, inside_block, GOAL, PlanOptions())
    res = plan_fn(room, inside_block, GOAL, PlanOptions(k=1))
    assert isinstance(res, PlanResult)
    assert res.status == "invalid_query"
    assert res.to_dict()["status"] == "invalid_query"
    with pytest.raises(QueryError):
        plan_prepared(prepared, (math.nan, 1.0, 0.0), GOAL, PlanOptions())


def test_no_path_between_separate_rooms():
    two = dict(ROOM)
    two["obstacles"] = [[[[9, 0], [11, 0], [11, 12], [9, 12], [9, 0]]]]
    res = plan_fn(map_from_dict(two), (3.0, 6.0, 0.0), (17.0, 6.0, 0.0), PlanOptions(k=1))
    assert res.status == "no_path"
    assert "unconnected" in res.reason
    assert res.to_dict()["path"] == [] and res.to_dict()["duration_s"] is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 0}, "k must"),
        ({"robust": "nonsense"}, "robust"),
        ({"tightening": "global"}, "tightening"),
        ({"controller": "mpc"}, "controller"),
        ({"sample_dt_s": 0.5}, "0.1"),
        ({"burden_wheel": 5}, "burden_wheel"),
        ({"mu": -1.0}, "mu"),
    ],
)
def test_options_reject_nonsense(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlanOptions(**kwargs)
