"""Nominal trajectories: analytic derivatives against finite differences, smoothness, rest start,
the time-scale law, the ram-horn's stop at the critical point, and sampling into a Reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics.reference import Reference
from dynamics.trajectories import (
    SCENARIOS,
    Lissajous,
    RamHorn,
    SeedTurns,
    TrajectoryError,
    sample_reference,
    scenario,
    time_warp,
)

NAMES = sorted(SCENARIOS)


def _central_difference(traj, t: np.ndarray, field: str, h: float = 1e-5) -> np.ndarray:
    plus = getattr(traj.evaluate(t + h), field)
    minus = getattr(traj.evaluate(t - h), field)
    return (plus - minus) / (2.0 * h)


@pytest.mark.parametrize("name", NAMES)
@given(
    speed=st.floats(0.3, 2.5),
    times=st.lists(st.floats(0.01, 12.0), min_size=1, max_size=8),
)
@settings(max_examples=30, deadline=None)
def test_analytic_derivatives_match_finite_differences(name, speed, times):
    traj = scenario(name, speed=speed)
    t = np.array(times)
    sample = traj.evaluate(t)
    for lower, upper in (("pose", "velocity"), ("velocity", "accel"), ("accel", "jerk")):
        fd = _central_difference(traj, t, lower)
        exact = getattr(sample, upper)
        # Central differences err by h² f‴/6; the jerks here stay below ~1e3 (units/s³·...).
        np.testing.assert_allclose(exact, fd, atol=1e-4 * (1.0 + np.abs(exact).max()), rtol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_starts_at_rest_with_zero_accel_and_jerk(name):
    traj = scenario(name, speed=1.7)
    sample = traj.evaluate(np.array([0.0]))
    np.testing.assert_array_equal(sample.velocity, 0.0)
    np.testing.assert_array_equal(sample.accel, 0.0)
    np.testing.assert_array_equal(sample.jerk, 0.0)
    np.testing.assert_allclose(sample.pose[0], traj.path_derivatives(np.array([0.0]))[0, 0])


@pytest.mark.parametrize("name", NAMES)
def test_pose_is_c3_across_the_ramp_end(name):
    # The only place where a piecewise definition meets is t = ramp_s; velocity, accel and jerk
    # must be continuous there (jumps shrink with the gap, they do not stay finite).
    traj = scenario(name, speed=1.3, ramp_s=0.8)
    for eps in (1e-6, 1e-8):
        left = traj.evaluate(np.array([0.8 - eps]))
        right = traj.evaluate(np.array([0.8 + eps]))
        for field in ("pose", "velocity", "accel", "jerk"):
            jump = np.abs(getattr(right, field) - getattr(left, field)).max()
            assert jump < 1e3 * eps, (field, eps, jump)


def test_time_warp_closed_form():
    # ρ̇ is a smoothstep: its integral over the ramp is exactly half the ramp.
    w = time_warp(np.array([0.0, 0.5, 1.0, 3.0]), speed=2.0, ramp_s=1.0)
    np.testing.assert_allclose(
        w[0], [0.0, 2.0 * (7 / 32 - 14 / 64 + 10 / 128 - 2.5 / 256), 1.0, 5.0]
    )
    np.testing.assert_allclose(w[1], [0.0, 1.0, 2.0, 2.0])  # σ(½) = ½ by symmetry
    np.testing.assert_allclose(w[2, [0, 2, 3]], 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_speed_is_a_time_scale_after_the_ramp(name):
    slow = scenario(name, speed=1.0, ramp_s=0.5)
    fast = scenario(name, speed=2.0, ramp_s=0.5)
    tau = np.array([1.0, 2.5, 4.0])
    a = slow.evaluate(np.array([slow.time_of_phase(x) for x in tau]))
    b = fast.evaluate(np.array([fast.time_of_phase(x) for x in tau]))
    np.testing.assert_allclose(b.pose, a.pose, atol=1e-12)
    np.testing.assert_allclose(b.velocity, 2.0 * a.velocity, atol=1e-12)
    np.testing.assert_allclose(b.accel, 4.0 * a.accel, atol=1e-12)
    np.testing.assert_allclose(b.jerk, 8.0 * a.jerk, atol=1e-10)


def test_ram_horn_stops_at_the_critical_point_while_the_yaw_swings():
    traj = RamHorn(speed=1.0)
    t = np.linspace(0.0, traj.default_duration_s, 8001)
    sample = traj.evaluate(t)
    speed = np.hypot(sample.velocity[:, 0], sample.velocity[:, 1])
    at = traj.evaluate(np.array([traj.critical_time_s]))
    assert np.hypot(*at.velocity[0, :2]) == pytest.approx(0.0, abs=1e-12)
    # The yaw rate is largest exactly there: q_amp / w.
    assert at.velocity[0, 2] == pytest.approx(traj.yaw_swing_rad / traj.yaw_width_s, rel=1e-12)
    assert np.abs(sample.velocity[:, 2]).max() <= at.velocity[0, 2] + 1e-12
    # Away from the start and the critical point the centre keeps moving.
    away = (t > traj.ramp_s) & (np.abs(t - traj.critical_time_s) > 0.5)
    assert speed[away].min() > 0.05
    # A cusp: the direction of travel reverses (the velocity just before and after are opposite
    # to first order).
    before = traj.evaluate(np.array([traj.critical_time_s - 1e-3])).velocity[0, :2]
    after = traj.evaluate(np.array([traj.critical_time_s + 1e-3])).velocity[0, :2]
    cos_angle = before @ after / (np.linalg.norm(before) * np.linalg.norm(after))
    assert cos_angle < -0.99


def test_ram_horn_passes_through_its_cusp_at_the_origin():
    traj = RamHorn(speed=0.7)
    sample = traj.evaluate(np.array([traj.critical_time_s]))
    np.testing.assert_allclose(sample.pose[0], 0.0, atol=1e-12)


def test_seed_turns_has_many_small_turns():
    traj = SeedTurns()
    t = np.linspace(traj.ramp_s, traj.default_duration_s, 20001)
    s = traj.evaluate(t)
    v, a = s.velocity[:, :2], s.accel[:, :2]
    signed_curvature = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.hypot(*v.T) ** 3
    turns = np.count_nonzero(np.diff(np.sign(signed_curvature)) != 0)
    assert turns >= 8  # a turn about every 1.25 s (the 2.5 s lateral period)
    assert np.ptp(s.pose[:, 2]) > 0.5  # the yaw varies too


def test_lissajous_closes_after_one_period():
    traj = Lissajous()
    start = traj.path_derivatives(np.array([0.0]))
    end = traj.path_derivatives(np.array([traj.period_s]))
    np.testing.assert_allclose(end, start, atol=1e-12)


def test_sample_reference_matches_evaluate():
    traj = scenario("lissajous", speed=1.5)
    ref = sample_reference(traj, duration_s=2.0, dt_s=1e-3)
    assert isinstance(ref, Reference)
    assert ref.pose.shape == (2001, 3)
    assert ref.duration_s == pytest.approx(2.0)
    probe = traj.evaluate(np.array([1.234]))
    np.testing.assert_allclose(ref.pose[1234], probe.pose[0], atol=1e-12)
    np.testing.assert_allclose(ref.accel[1234], probe.accel[0], atol=1e-12)


def test_sample_reference_default_duration_covers_the_natural_run():
    traj = RamHorn(speed=2.0)
    ref = sample_reference(traj, dt_s=2e-3)
    assert ref.duration_s == pytest.approx(traj.ramp_s / 2 + 2 * traj.critical_phase_s / 2.0)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: scenario("figure-eight"), "unknown scenario"),
        (lambda: scenario("seed-turns", speed=-1.0), "speed"),
        (lambda: scenario("seed-turns", speed=math.nan), "speed"),
        (lambda: scenario("ram-horn", wobble=3), "bad parameters"),
        (lambda: sample_reference(scenario("lissajous"), duration_s=0.0), "duration_s"),
        (lambda: sample_reference(scenario("lissajous"), duration_s=1e5), "samples"),
        (lambda: scenario("lissajous").evaluate(np.array([math.inf])), "finite"),
    ],
)
def test_bad_input_raises_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
    assert issubclass(TrajectoryError, ValueError)
