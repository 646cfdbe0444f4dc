"""Closed-loop verification: failure detection, local vs uniform tightening, branch and bound."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics import Vehicle
from planner.path.analytic_paths import ArcPath, StraightPath
from planner.path.heading import make_heading
from planner.speed.profile import time_optimal_profile
from planner.verify.branch import Trial, branch_and_bound
from planner.verify.local import verify_local
from planner.verify.uniform import verify_uniform
from planner.verify.verdict import Scenario, VerifySettings, verify

WIDE = 0.5  # m of clearance everywhere: tracking errors of a few mm never matter


def _clearance(_s):
    return np.full(np.size(_s), WIDE)


@pytest.fixture(scope="module")
def arc_profile():
    """A traction-limited cruise on an 8 m arc: the untightened profile slips under the burden."""
    arc = ArcPath((0.0, 0.0), 3.0, 0.0, 8.0)
    heading = make_heading(arc, math.pi / 2, math.pi / 2 + 8.0 / 3.0, "tangent", 0.0)
    return time_optimal_profile(arc, heading, Vehicle(), ds_m=0.05)


def test_untightened_traction_limited_profile_is_rejected_for_slip(arc_profile):
    verdict = verify(arc_profile, _clearance)
    assert not verdict.passed
    assert any("slip" in r for r in verdict.reasons)
    assert verdict.slip_time_s > VerifySettings().slip_tolerance_s
    # The failures are located along the path (they drive the local tightening).
    assert len(verdict.fail_s) > 0
    assert min(verdict.fail_s) >= 0.0 and max(verdict.fail_s) <= arc_profile.length_m + 1e-9


def test_profile_ignoring_traction_slips_in_a_plant_with_traction():
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    heading = make_heading(path, 0.0, 0.0, "fixed", 0.0)
    reckless = time_optimal_profile(path, heading, Vehicle(mu=None), ds_m=0.05)
    # Same motion, verified on the real vehicle (μ = 0.8): it must slip.
    verdict = verify(replace(reckless, vehicle=Vehicle()), _clearance)
    assert not verdict.passed
    assert verdict.max_traction_use >= 1.0 - 1e-9


def test_local_tightening_is_never_slower_than_uniform_baseline(arc_profile):
    cfg = VerifySettings()
    local = verify_local(arc_profile, _clearance, cfg)
    uniform = verify_uniform(arc_profile, _clearance, cfg)
    assert local.passed and uniform.passed
    assert local.duration_s <= uniform.duration_s + 1e-9
    # Both respect the lower bound, and re-verifying the returned profile passes again.
    assert local.duration_s >= arc_profile.duration_s
    assert uniform.duration_s >= arc_profile.duration_s
    assert verify(local.profile, _clearance).passed
    # Uniform tightening is a pure time scaling: τ is the same everywhere.
    assert np.ptp(uniform.profile.tightening) == 0.0


def test_tracking_error_beyond_clearance_fails(arc_profile):
    slow = time_optimal_profile(
        arc_profile.path, arc_profile.heading, arc_profile.vehicle, ds_m=0.05, tightening=0.5
    )
    assert verify(slow, _clearance).passed
    # No room at all: the same run fails because the error leaves the territory.
    verdict = verify(slow, lambda s: np.full(np.size(s), 1e-7))
    assert not verdict.passed
    assert any("territory" in r for r in verdict.reasons)


def test_robust_scenarios_must_all_pass(arc_profile):
    slow = time_optimal_profile(
        arc_profile.path, arc_profile.heading, arc_profile.vehicle, ds_m=0.05, tightening=0.6
    )
    nominal = VerifySettings()
    sloppy = VerifySettings(
        controller_kind="feedforward",
        scenarios=(Scenario("no-burden", False), Scenario("burden-A", True, 0, 0.5)),
    )
    assert verify(slow, _clearance, nominal).passed
    verdict = verify(slow, _clearance, sloppy)
    assert len(verdict.results) == 2
    # Without feedback, a model off by half and the burden drift the vehicle: not all pass.
    assert not verdict.passed
    assert any("[burden-A]" in r for r in verdict.reasons)


def test_branch_and_bound_equals_verifying_everything(arc_profile):
    arcs = [ArcPath((0.0, 0.0), r, 0.0, 6.0) for r in (2.0, 3.0, 5.0)]
    trials = []
    for i, arc in enumerate(arcs):
        heading = make_heading(arc, math.pi / 2, math.pi / 2 + 6.0 / arc.radius_m, "tangent", 0.0)
        trials.append(Trial(i, time_optimal_profile(arc, heading, Vehicle(), ds_m=0.1), _clearance))
    trials.append(Trial(3, None, None, "no admissible speed"))
    best_bb, ranked_bb = branch_and_bound(trials)
    best_all, ranked_all = branch_and_bound(trials, exhaustive=True)
    assert best_bb == best_all
    assert [r.status for r in ranked_all].count("chosen") == 1
    chosen_bb = next(r for r in ranked_bb if r.status == "chosen")
    chosen_all = next(r for r in ranked_all if r.status == "chosen")
    assert chosen_bb.verified.duration_s == pytest.approx(chosen_all.verified.duration_s)
    assert ranked_bb[3].status == "no_safe_speed"
    for r in ranked_bb:
        if r.status == "pruned":
            # Pruned only when its lower bound exceeds the best verified time.
            assert trials[r.key].lower_bound_s > chosen_bb.verified.duration_s
        if r.status != "chosen":
            assert r.reason


def test_branch_and_bound_makes_dense_profiles_only_for_what_it_verifies():
    """Trials entering with grid-only lower bounds (``Trial.dense`` makes the profile to verify)
    choose what verifying every dense profile chooses, making no more dense profiles than
    trials verified; a pruned trial's grid-only bound exceeds the best verified time."""
    arcs = [ArcPath((0.0, 0.0), r, 0.0, 6.0) for r in (2.0, 3.0, 5.0, 8.0)]
    made: list[int] = []

    def make(i, arc, heading):
        made.append(i)
        return time_optimal_profile(arc, heading, Vehicle(), ds_m=0.1)

    dense_trials, lazy_trials = [], []
    for i, arc in enumerate(arcs):
        heading = make_heading(arc, math.pi / 2, math.pi / 2 + 6.0 / arc.radius_m, "tangent", 0.0)
        dense = time_optimal_profile(arc, heading, Vehicle(), ds_m=0.1)
        grid = time_optimal_profile(arc, heading, Vehicle(), ds_m=0.1, dense=False)
        # The grid-only profile is a lower bound: the dense one holds every limit it holds.
        assert grid.duration_s <= dense.duration_s + 1e-12
        dense_trials.append(Trial(i, dense, _clearance))
        lazy_trials.append(Trial(i, grid, _clearance, dense=partial(make, i, arc, heading)))
    # A bound below every other (so it comes first) whose dense profile does not exist.
    first = min((t.profile for t in lazy_trials), key=lambda p: p.duration_s)
    first = replace(first, duration_s=0.5 * first.duration_s)
    lazy_trials.append(Trial(4, first, _clearance, dense=lambda: "no way"))
    best_dense, ranked_dense = branch_and_bound(dense_trials)
    best_lazy, ranked_lazy = branch_and_bound(lazy_trials)
    assert best_lazy == best_dense
    verified = [r for r in ranked_lazy if r.verified is not None]
    chosen = next(r for r in ranked_lazy if r.status == "chosen")
    want = next(r for r in ranked_dense if r.status == "chosen")
    assert chosen.verified.duration_s == want.verified.duration_s
    assert sorted(made) == sorted(r.key for r in verified)
    for r in verified:
        # What was verified is the dense profile, reported back as the trial's profile.
        assert r.profile is not None and r.verified.lower_bound_s == r.profile.duration_s
    pruned = [r for r in ranked_lazy if r.status == "pruned"]
    assert pruned and len(made) < len(arcs)  # some dense profile was never made
    for r in pruned:
        assert lazy_trials[r.key].lower_bound_s > chosen.verified.duration_s
    assert ranked_lazy[4].status == "no_safe_speed" and ranked_lazy[4].reason == "no way"
    every = branch_and_bound(lazy_trials, exhaustive=True)[1]
    assert [r.status for r in every].count("chosen") == 1
    assert every[best_dense].verified.duration_s == want.verified.duration_s


def test_settings_reject_nonsense():
    with pytest.raises(ValueError, match="burden_wheel"):
        Scenario("x", True, 3)
    with pytest.raises(ValueError, match="model_mass_scale"):
        Scenario("x", True, 0, -1.0)
    with pytest.raises(ValueError, match="scenario"):
        VerifySettings(scenarios=())
    with pytest.raises(ValueError, match="shrink"):
        VerifySettings(shrink=1.5)


def test_a_bound_prunes_the_search_but_never_changes_a_winner(arc_profile):
    cfg = VerifySettings()
    full = verify_local(arc_profile, _clearance, cfg)
    assert full.passed and not full.outpaced
    steps_per_run = math.ceil((full.duration_s + cfg.hold_s) / cfg.dt_s) + 1
    assert 0 < full.simulated_cycles <= full.simulated_profiles * 2 * steps_per_run
    # A bound just above its verified time: the same profile is found, with no more work.
    above = verify_local(arc_profile, _clearance, cfg, bound_s=full.duration_s + 1e-6)
    assert above.passed and above.duration_s == pytest.approx(full.duration_s, rel=1e-12)
    assert above.simulated_cycles <= full.simulated_cycles
    # A bound below it: nothing faster than the bound can be returned as passing, and what an
    # outpaced search returns (its last trial) is no faster than the bound either.
    bound = full.duration_s * 0.999
    below = verify_local(arc_profile, _clearance, cfg, bound_s=bound)
    assert below.duration_s >= bound
    assert below.simulated_cycles <= full.simulated_cycles
    uniform = verify_uniform(arc_profile, _clearance, cfg)
    same = verify_uniform(arc_profile, _clearance, cfg, bound_s=uniform.duration_s + 1e-6)
    assert same.passed and same.duration_s == pytest.approx(uniform.duration_s, rel=1e-12)
    assert same.simulated_cycles <= uniform.simulated_cycles


def test_the_time_tolerance_stops_refining_only_where_no_probe_could_gain(arc_profile):
    cfg = VerifySettings()
    exact = replace(cfg, refine_time_tolerance=0.0)
    full = verify_local(arc_profile, _clearance, exact)
    assert full.passed
    # A tolerance wider than the whole gap to the lower bound: no bisection probe is run, and
    # the result passes, no faster than the refined one and within the tolerance of it
    # (refining could only reach times between the passing and the failing trial's).
    wide = replace(exact, refine_time_tolerance=0.5)
    coarse = verify_local(arc_profile, _clearance, wide)
    assert coarse.passed and verify(coarse.profile, _clearance).passed
    assert coarse.simulated_profiles < full.simulated_profiles
    assert full.duration_s <= coarse.duration_s + 1e-9
    assert coarse.duration_s <= full.duration_s * 1.5
    # The default: the same answer as the exact refinement whenever the passing trial is more
    # than 0.2 % slower than the failing one (as on this short arc, where the window is most of
    # the path).
    default = verify_local(arc_profile, _clearance, cfg)
    assert default.duration_s <= full.duration_s * (1.0 + cfg.refine_time_tolerance)
    with pytest.raises(ValueError, match="refine_time_tolerance"):
        VerifySettings(refine_time_tolerance=-0.1)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 9.0, allow_nan=False), max_size=6))
def test_window_weight_marks_every_point_of_every_window(arc_profile, fail_s):
    """The windows, from their definition point by point: 1 inside each failure's window."""
    from planner.verify.search import _window_weight

    cfg = VerifySettings()
    weight = _window_weight(arc_profile, fail_s, cfg)
    s = arc_profile.s
    assert weight.shape == s.shape and np.all((weight >= 0.0) & (weight <= 1.0))
    for sf in fail_s:
        half = cfg.window_m + cfg.window_time_s * float(arc_profile.speed_at(np.array([sf]))[0])
        inside = (s >= sf - 1.5 * half) & (s <= sf + 0.5 * half)
        assert np.all(weight[inside] == 1.0)
    # Far from every window (beyond the merge gap and the ramp) nothing is slowed.
    reach = (
        max(
            cfg.window_m + cfg.window_time_s * float(arc_profile.speed_at(np.array([f]))[0])
            for f in fail_s
        )
        if fail_s
        else 0.0
    )
    gaps = np.abs(s[:, None] - np.asarray(fail_s, dtype=float).reshape(1, -1))
    far = np.all(gaps > 1.5 * reach + 3.5 * cfg.window_m, axis=1)
    assert np.all(weight[far] == 0.0)


def test_searches_return_the_shaped_motion_they_verified_against_the_unshaped_bound(arc_profile):
    cfg = VerifySettings()
    assert cfg.reference_shaping_s > 0.0
    for search in (verify_local, verify_uniform):
        ver = search(arc_profile, _clearance, cfg)
        assert ver.passed and ver.profile.shaping_s == cfg.reference_shaping_s
        assert ver.lower_bound_s == arc_profile.duration_s
        assert ver.duration_s >= ver.lower_bound_s + cfg.reference_shaping_s
        # The returned profile's own reference is the one that passed.
        assert verify(ver.profile, _clearance, cfg).passed
    plain = verify_local(arc_profile, _clearance, replace(cfg, reference_shaping_s=0.0))
    assert plain.profile.shaping_s == 0.0
    assert plain.duration_s == pytest.approx(float(plain.profile.t[-1]), abs=1e-12)
    with pytest.raises(ValueError, match="reference_shaping_s"):
        VerifySettings(reference_shaping_s=-1.0)


def test_local_search_tightens_the_speed_too_only_when_force_margins_cannot_pass(arc_profile):
    """No clearance at all fails every run. The force-only rounds end without a pass, so the
    search goes on with τ on the speed bounds too: the profile it returns is that one (its
    cruise is slower than the same τ on the forces alone gives). With room, the force-only
    rounds pass and their profile is returned."""
    cfg = VerifySettings()
    cfg = replace(cfg, max_iterations=3)
    stuck = verify_local(arc_profile, lambda s: np.full(np.size(s), 1e-7), cfg)
    assert not stuck.passed and not stuck.outpaced
    assert stuck.iterations > cfg.max_iterations + 1  # the rounds of both searches
    p = arc_profile
    again = dict(s_grid=p.s, tightening=stuck.profile.tightening)
    forces_only = time_optimal_profile(p.path, p.heading, p.vehicle, **again, tighten_speed=False)
    both = time_optimal_profile(p.path, p.heading, p.vehicle, **again)
    assert stuck.profile.duration_s == pytest.approx(both.duration_s + cfg.reference_shaping_s)
    assert forces_only.duration_s < both.duration_s
    wide = verify_local(arc_profile, _clearance, cfg)
    assert wide.passed and wide.iterations <= cfg.max_iterations + 1
    tau = wide.profile.tightening
    kept = time_optimal_profile(p.path, p.heading, p.vehicle, s_grid=p.s, tightening=tau,
                                tighten_speed=False)  # fmt: skip
    assert wide.profile.duration_s == pytest.approx(kept.duration_s + cfg.reference_shaping_s)


_RUN_SERIES = ("t", "pose", "velocity", "vertical", "drive", "slipping", "position_error_m")


def _assert_same_runs(a, b) -> None:
    """Bit for bit the same closed-loop runs (every scenario's series and summaries)."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for name in _RUN_SERIES:
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)
        assert x.summary() == y.summary()


def test_a_trial_started_from_its_parents_checkpoint_is_its_run_from_the_start(arc_profile):
    """A profile tightened late on the path shares the parent's reference up to there: its run
    starts from the parent's checkpoint there, on a reference whose leading rows are the
    parent's, and is the run (and the reference) of the profile started at rest."""
    from planner.verify.search import _reprofile
    from planner.verify.verdict import verify_many

    cfg = VerifySettings(scenarios=(Scenario(), Scenario("B", burden_wheel=1)))
    base = arc_profile.shaped(cfg.reference_shaping_s)
    tau = np.where(base.s > 5.0, 0.8, 1.0)
    trial = _reprofile(base, tau, tighten_speed=False)
    assert trial.duration_s > base.duration_s  # the late window binds
    (parent,) = verify_many([base], _clearance, cfg)
    (restarted,) = verify_many([trial], _clearance, cfg, parents=[parent])
    (truth,) = verify_many([trial], _clearance, cfg)
    assert all(r.first_cycle > 1000 for r in restarted.results)  # it did start late
    whole = trial.to_reference(cfg.dt_s, cfg.hold_s, cfg.reference_table_ds_m)
    first = restarted.reference_from
    assert 1000 < first == min(r.first_cycle for r in restarted.results)
    for name in ("pose", "velocity", "accel"):
        np.testing.assert_array_equal(
            getattr(restarted.reference, name), getattr(whole, name)[first:]
        )
    _assert_same_runs(restarted.results, truth.results)
    assert (restarted.passed, restarted.fail_s) == (truth.passed, truth.fail_s)
    # Ended early, the verdict says so; went on from there, it is the whole run again.
    (cut,) = verify_many([trial], _clearance, cfg, parents=[parent], until_s=[2.0])
    assert cut.partial and all(r.steps == 2000 for r in cut.results)
    # Only the rows it ran, the whole reference's.
    assert cut.reference_from + cut.reference.n_steps == 2000
    np.testing.assert_array_equal(cut.reference.accel, whole.accel[cut.reference_from : 2001])
    (on,) = verify_many([trial], _clearance, cfg, parents=[cut])
    assert not on.partial
    _assert_same_runs(on.results, truth.results)


def test_a_sweep_returns_a_closed_loop_run_from_start_to_goal(arc_profile):
    """The site-by-site search returns a passing profile whose verdict, stitched from restarted
    runs, is that profile's run from the start."""
    cfg = VerifySettings(settle_s=0.5)
    swept = verify_local(arc_profile, _clearance, cfg)
    assert swept.passed and not swept.verdict.partial
    assert swept.duration_s >= arc_profile.duration_s
    # It did restart: a later round's runs began from a checkpoint, not from rest.
    assert swept.iterations > 1
    assert any(r.first_cycle > 0 for r in swept.verdict.results)
    truth = verify(swept.profile, _clearance, cfg)
    assert truth.passed
    _assert_same_runs(swept.verdict.results, truth.results)
    # A bound it cannot beat: outpaced, never a pass slower than the bound.
    bounded = verify_local(arc_profile, _clearance, cfg, bound_s=arc_profile.duration_s + 0.01)
    assert bounded.outpaced and not bounded.passed


def test_a_run_restarts_only_from_checkpoints_of_the_same_vehicle_and_settings(arc_profile):
    """A parent's stored loop states belong to its vehicle and lanes: a profile with the same
    arrays for another vehicle, or verified under other settings, runs from rest, and its
    verdict is that of the run from rest."""
    from planner.verify.verdict import verify_many

    cfg = VerifySettings()
    base = arc_profile.shaped(cfg.reference_shaping_s)
    (parent,) = verify_many([base], _clearance, cfg)
    (same,) = verify_many([base], _clearance, cfg, parents=[parent], until_s=[3.0])
    assert all(r.first_cycle > 0 for r in same.results)  # the guard lets the same system on
    heavy = replace(
        base, vehicle=replace(base.vehicle, body_mass_kg=2.0 * base.vehicle.body_mass_kg)
    )
    (restarted,) = verify_many([heavy], _clearance, cfg, parents=[parent])
    (truth,) = verify_many([heavy], _clearance, cfg)
    assert all(r.first_cycle == 0 for r in restarted.results)
    _assert_same_runs(restarted.results, truth.results)
    other = replace(cfg, scenarios=(Scenario("B", burden_wheel=1),))
    (moved,) = verify_many([base], _clearance, other, parents=[parent])
    (rest,) = verify_many([base], _clearance, other)
    assert all(r.first_cycle == 0 for r in moved.results)
    _assert_same_runs(moved.results, rest.results)


def test_a_run_ended_early_restarts_from_a_checkpoint_before_its_end(arc_profile):
    """A run ended before the parent's last checkpoint still starts from one of the parent's
    (the last before its end), not from rest, and is the run from rest up to there."""
    from planner.verify.verdict import verify_many

    cfg = VerifySettings()
    base = arc_profile.shaped(cfg.reference_shaping_s)
    (parent,) = verify_many([base], _clearance, cfg)
    (cut,) = verify_many([base], _clearance, cfg, parents=[parent], until_s=[2.05])
    (truth,) = verify_many([base], _clearance, cfg, until_s=[2.05])
    assert [r.first_cycle for r in cut.results] == [2000]
    _assert_same_runs(cut.results, truth.results)


def test_searches_count_every_run_they_simulate(arc_profile, monkeypatch):
    """``simulated_profiles`` and ``simulated_cycles`` count every profile run and every
    control cycle simulated, the runs gone on past a breach included (counted here at
    ``verify_many``, independently of the search's own bookkeeping)."""
    import planner.verify.search as search_mod

    real = search_mod.verify_many
    seen = {"profiles": 0, "cycles": 0, "restarted": 0}

    def counted(profiles, *args, **kwargs):
        out = real(profiles, *args, **kwargs)
        seen["profiles"] += len(profiles)
        seen["cycles"] += sum(r.steps - r.first_cycle for v in out for r in v.results)
        seen["restarted"] += sum(r.first_cycle > 0 for v in out for r in v.results)
        return out

    monkeypatch.setattr(search_mod, "verify_many", counted)
    few = replace(VerifySettings(), max_iterations=3)
    # The defaults; factors too mild to cure the slip in one round; no room at all (the
    # force-only rounds end without a pass and the speed bounds are tightened too).
    cases = (
        (VerifySettings(), _clearance, (0.9, 0.75)),
        (few, _clearance, (0.99, 0.98)),
        (few, lambda s: np.full(np.size(s), 1e-7), (0.9, 0.75)),
    )
    for cfg, clearance, factors in cases:
        seen.update(profiles=0, cycles=0, restarted=0)
        ver = verify_local(arc_profile, clearance, cfg, factors)
        assert ver.iterations > 1
        assert (ver.simulated_profiles, ver.simulated_cycles) == (
            seen["profiles"],
            seen["cycles"],
        )
        assert seen["restarted"]  # some run started from a checkpoint, counted from there


def test_a_trial_too_slow_to_win_is_not_run_on(arc_profile, monkeypatch):
    """Once the trial a search would go on from is at least ``bound_s`` slow, the search is
    outpaced there: that trial is not run on (to the goal, or past its breach), so no profile
    that slow is simulated twice (counted at ``verify_many``), and nothing is a pass."""
    import planner.verify.search as search_mod

    real = search_mod.verify_many
    runs: dict[int, list] = {}

    def counted(profiles, *args, **kwargs):
        for p in profiles:
            runs.setdefault(id(p), [p, 0])[1] += 1
        return real(profiles, *args, **kwargs)

    monkeypatch.setattr(search_mod, "verify_many", counted)
    cfg = VerifySettings()
    # Every trial that tightens anything is slower than the shaped, untightened profile.
    bound = arc_profile.shaped(cfg.reference_shaping_s).duration_s + 1e-9
    no_room = lambda s: np.full(np.size(s), 1e-7)  # noqa: E731
    cases = (
        (cfg, _clearance, (0.9, 0.75)),  # the sweep: a slow trial cures the slip's site
        (cfg, no_room, (0.9, 0.75)),  # the sweep: a slow trial fails on tracking, not stopped
    )
    for settings_, clearance, factors in cases:
        runs.clear()
        ver = verify_local(arc_profile, clearance, settings_, factors, bound_s=bound)
        assert ver.outpaced and not ver.passed
        slow = [n for p, n in runs.values() if p.duration_s >= bound]
        assert slow and max(slow) == 1


@pytest.fixture(scope="module")
def restarted_trial(arc_profile):
    """A trial tightened from 2 m on, run from its parent's checkpoint before there: its
    verdict, its restart arc length (``_restart_m``) and the settings."""
    from planner.verify.search import _reprofile
    from planner.verify.sweep import _restart_m
    from planner.verify.verdict import verify_many

    cfg = VerifySettings()
    base = arc_profile.shaped(cfg.reference_shaping_s)
    trial = _reprofile(base, np.where(base.s > 2.0, 0.8, 1.0), tighten_speed=True)
    (parent,) = verify_many([base], _clearance, cfg)
    (run,) = verify_many([trial], _clearance, cfg, parents=[parent], until_s=[3.0])
    from_m = _restart_m(run, cfg.dt_s)
    cycle = min(r.first_cycle for r in run.results)
    assert cycle > 0  # it did restart
    # Up to the restart the two motions are the same; from the first differing grid point on
    # they are not, and the restart lies before it.
    t0 = cycle * cfg.dt_s
    assert base.states_at(np.array([t0]))[0][0] == trial.states_at(np.array([t0]))[0][0]
    differ = int(np.argmax((base.t != trial.t) | (base.sdot != trial.sdot)))
    assert 0.0 < from_m <= float(trial.s[differ]) <= 2.0 + 1e-9
    return run, from_m, cfg


def test_a_sweep_sees_a_failure_a_later_window_makes_before_the_sites_it_cured(restarted_trial):
    """A failure of a trial's own run (timed from its restart on) counts, even before the end
    of a site cured earlier: the later window reaches back and changes the run there. It keeps
    the site uncured, and it is the next site; a failure before the restart is the parent's
    (identical, tolerated) and does not keep a site uncured."""
    from planner.verify.sweep import _cures, _known_m, _new, _site

    run, from_m, cfg = restarted_trial
    end_m = 3.0  # the site's end
    cured_before_m = from_m + 0.6  # where the sites cured earlier ended (the old rule's bound)
    own = from_m + 0.2  # the trial's own failure, before cured_before_m
    failing = replace(run, passed=False, fail_s=(own, end_m - 0.1))
    assert not _cures(end_m, cfg.dt_s, failing)
    next_from = _known_m((run.profile, failing), False, end_m, cfg.dt_s)
    assert next_from <= own < cured_before_m
    weight = _site(run.profile, _new(failing.fail_s, next_from), cfg)
    assert weight[np.searchsorted(run.profile.s, own)] > 0.0  # the next site covers it
    # Only the parent's failures (before the restart) and some beyond the site: cured.
    inherited = replace(run, passed=False, fail_s=(from_m - 0.3, end_m + 0.5))
    assert _cures(end_m, cfg.dt_s, inherited)
    assert not _cures(end_m, cfg.dt_s, replace(inherited, fail_s=(from_m - 0.3, end_m - 0.5)))


def test_a_tolerated_slip_before_a_cured_site_is_not_the_next_site(restarted_trial):
    """Once a site is cured (nothing of the trial's own failed up to its end), a slipping
    instant there, listed again when a later slip exceeds the total tolerance, is not the next
    site: the later failure is."""
    from planner.verify.sweep import _cures, _known_m, _new, _site

    run, from_m, cfg = restarted_trial
    end_m, later_m = 3.0, 7.5
    cured = replace(run, passed=False, fail_s=(end_m + 0.5,))
    assert _cures(end_m, cfg.dt_s, cured)
    next_from = _known_m((run.profile, cured), True, end_m, cfg.dt_s)
    assert next_from == end_m
    slip_m = from_m + 0.1  # tolerated when the site was cured, after the trial's restart
    run_on = (slip_m, later_m)  # the run gone on: the total slip is exceeded at later_m
    weight = _site(run.profile, _new(run_on, next_from), cfg)
    s = run.profile.s
    assert weight[np.searchsorted(s, later_m)] > 0.0
    assert weight[np.searchsorted(s, slip_m)] == 0.0
