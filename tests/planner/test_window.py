"""The windowed re-solve (``planner.speed.window``) against the full re-solve it stands for."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dynamics import Vehicle
from planner.path.analytic_paths import ArcPath, StraightPath
from planner.path.heading import make_heading
from planner.speed import window
from planner.speed.profile import profile_setup, time_optimal_profile
from planner.speed.window import windowed_profile


def _arc():
    arc = ArcPath((0.0, 0.0), 3.0, 0.0, 8.0)
    return arc, make_heading(arc, math.pi / 2, math.pi / 2 + 8.0 / 3.0, "tangent", 0.0)


def _straight():
    path = StraightPath((1.0, -2.0), 0.3, 30.0)
    return path, make_heading(path, 0.3, 0.3, "fixed", 0.3)


def _sideways():
    path = StraightPath((0.0, 0.0), -0.5, 12.0)
    return path, make_heading(path, -0.5 - math.pi / 2, -0.5 - math.pi / 2, "fixed", 0.0)


ROUTES = {"arc": _arc, "straight": _straight, "sideways": _sideways}


def _full(parent, tau, tighten_speed):
    """The reference: the whole profile re-solved under τ."""
    return time_optimal_profile(
        parent.path, parent.heading, parent.vehicle, s_grid=parent.s, tightening=tau,
        zones=parent.zones, tighten_speed=tighten_speed,
    ).shaped(parent.shaping_s)  # fmt: skip


def _ramp(s, lo_m, hi_m, factor):
    """τ = factor on [lo_m, hi_m] (m), 1 elsewhere, Shape like s."""
    return np.where((s >= lo_m) & (s <= hi_m), factor, 1.0)


def _assert_same(a, b):
    assert np.allclose(a.x, b.x, rtol=1e-7, atol=1e-9)
    assert np.allclose(a.u, b.u, rtol=1e-6, atol=1e-7)
    assert np.allclose(a.t, b.t, rtol=1e-9, atol=1e-9)
    assert a.duration_s == pytest.approx(b.duration_s, rel=1e-9)
    assert np.array_equal(a.tightening, b.tightening)
    assert a.shaping_s == b.shaping_s


@pytest.mark.parametrize("tighten_speed", [True, False])
@pytest.mark.parametrize("route", sorted(ROUTES))
@pytest.mark.parametrize("where", [(0.0, 0.08), (0.4, 0.5), (0.93, 1.0)])
def test_windowed_re_solve_is_the_full_re_solve(route, where, tighten_speed):
    path, heading = ROUTES[route]()
    parent = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1).shaped(0.2)
    length = parent.length_m
    tau = _ramp(parent.s, where[0] * length, where[1] * length, 0.6)
    _assert_same(windowed_profile(parent, tau, tighten_speed), _full(parent, tau, tighten_speed))


def test_a_change_felt_beyond_the_first_margin_grows_the_window(monkeypatch):
    path, heading = _straight()
    parent = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1)
    # A crawl over 0.5 m in the middle of a fast straight: braking for it starts before it and
    # the run-up after it ends after it, beyond a first margin of 0.2 m on either side.
    monkeypatch.setattr(window, "MARGIN_M", 0.2)
    tau = _ramp(parent.s, 15.0, 15.5, 0.05)
    full = _full(parent, tau, True)
    moved = parent.s[~np.isclose(full.x, parent.x, rtol=1e-9, atol=1e-12)]
    assert moved.min() < 15.0 - 4.0 * window.MARGIN_M
    assert moved.max() > 15.5 + 4.0 * window.MARGIN_M
    _assert_same(windowed_profile(parent, tau), full)


def test_a_windowed_parent_re_solved_again_is_the_full_re_solve():
    path, heading = _arc()
    base = time_optimal_profile(path, heading, Vehicle(), ds_m=0.05).shaped(0.2)
    first = _ramp(base.s, 2.0, 3.0, 0.8)
    second = first * _ramp(base.s, 5.0, 6.5, 0.7)
    twice = windowed_profile(windowed_profile(base, first), second)
    _assert_same(twice, _full(base, second, True))
    # Relaxing a window back (τ rises) is a change like any other.
    _assert_same(windowed_profile(twice, first), _full(base, first, True))


def test_binding_runs_and_limits_hold_on_the_whole_windowed_profile():
    path, heading = _straight()
    parent = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1)
    tau = _ramp(parent.s, 10.0, 11.0, 0.3)
    got, full = windowed_profile(parent, tau), _full(parent, tau, True)
    assert got.binding == full.binding
    assert got.dense_min_margin_n <= full.dense_min_margin_n + 1e-9
    # Every instant of the new motion keeps the limits, the window's and the rest's.
    forces = np.concatenate(got.forces_at(np.linspace(0.0, got.length_m, 3001)), axis=1)
    full_forces = np.concatenate(full.forces_at(np.linspace(0.0, got.length_m, 3001)), axis=1)
    assert np.allclose(forces, full_forces, atol=1e-6)


def test_no_change_gives_the_parent_and_bad_factors_are_refused():
    path, heading = _arc()
    parent = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1)
    same = windowed_profile(parent, np.ones(parent.s.size))
    assert np.array_equal(same.x, parent.x) and same.duration_s == parent.duration_s
    with pytest.raises(ValueError, match="tightening"):
        windowed_profile(parent, np.zeros(parent.s.size))
    with pytest.raises(ValueError, match="tightening"):
        windowed_profile(parent, np.ones(3))


@pytest.mark.parametrize(
    ("radius", "start_yaw", "goal_yaw", "offset"), [(3.0, 0.0, 2.0, 0.5), (1.5, 1.0, -1.0, 0.0)]
)
def test_windows_at_every_grid_parity_on_turning_yaw_laws_are_the_full_re_solve(
    radius, start_yaw, goal_yaw, offset
):
    # The yaw blends make the rim-speed bound convex within segments, where the speed box is
    # raised point by point, even points first (a window starting at an odd point once gave
    # x 0.02 m²/s² off the full re-solve here).
    arc = ArcPath((0.0, 0.0), radius, 0.0, 10.0)
    heading = make_heading(arc, start_yaw, goal_yaw, "tangent", offset)
    parent = time_optimal_profile(arc, heading, Vehicle(), ds_m=0.1).shaped(0.2)
    for lo in np.arange(0.3, 9.0, 0.7):
        tau = _ramp(parent.s, lo, lo + 0.5, 0.7)
        _assert_same(windowed_profile(parent, tau), _full(parent, tau, True))


def test_a_window_setup_slices_every_array_of_the_route_setup():
    # A field added to the setup but left whole here would mix the route's rows into the
    # window's problem.
    path, heading = _arc()
    parent = time_optimal_profile(path, heading, Vehicle(), ds_m=0.1)
    st = profile_setup(parent.path, parent.heading, parent.vehicle, parent.s)
    a, b = 20, 50
    sub = window._window_setup(st, a, b)
    q = st.frac.size
    sizes = {b - a + 1, b - a, (b - a) * q, (b - a) * (q - 1) + 1, q}
    for f in dataclasses.fields(sub):
        value = getattr(sub, f.name)
        for arr in value if isinstance(value, tuple) else (value,):
            if isinstance(arr, np.ndarray) and f.name != "rows":
                assert arr.shape[0] in sizes, f.name
    assert np.array_equal(sub.s, st.s[a : b + 1]) and sub.parts[0].shape[0] == 30 * (q - 1) + 1
