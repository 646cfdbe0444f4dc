"""The speed profile against closed forms, monotonicity and every-instant admissibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynamics import Vehicle
from dynamics.jit import python_twin
from dynamics.limits import force_limits, max_acceleration, wheel_rim_speed_coefficients
from dynamics.model import inverse_dynamics_batch
from dynamics.payload import OperatingLimits
from planner.path.analytic_paths import ArcPath, StraightPath
from planner.path.heading import heading_options, make_heading
from planner.speed import reachability
from planner.speed.profile import (
    ProfileInfeasibleError,
    _grid_segment_rows,
    force_coefficients,
    grid,
    grid_only_durations,
    time_optimal_profile,
)

SEED = Vehicle()


def _sideways_line(length_m: float, direction_rad: float = 0.3):
    """A straight path driven with the body's +y axis (90°) along the motion."""
    path = StraightPath((1.0, -2.0), direction_rad, length_m)
    yaw = direction_rad - math.pi / 2.0
    return path, make_heading(path, yaw, yaw, "fixed", yaw)


def _check_every_instant(profile, vehicle: Vehicle, dt_s: float = 1e-3) -> None:
    """Sample the resampled trajectory at the control period; recompute eq. (1) from scratch."""
    ref = profile.to_reference(dt_s)
    drive, vertical = inverse_dynamics_batch(
        vehicle, ref.pose[:, 2], ref.velocity[:, 2], ref.accel, gravity=True
    )
    margins = force_limits(vehicle).margins(drive, vertical)
    assert margins.min() >= 0.0
    rim = wheel_rim_speed_coefficients(
        vehicle, ref.pose[:, 2], ref.velocity[:, :2], ref.velocity[:, 2]
    )
    assert np.abs(rim).max() <= vehicle.wheel_speed_max_mps * (1.0 + 1e-9)


def test_straight_line_rest_to_rest_takes_two_root_l_over_a():
    length = 1.5
    path, heading = _sideways_line(length)
    profile = time_optimal_profile(path, heading, SEED, ds_m=0.01)
    # Body direction ±90° are mirror images, so acceleration and braking limits are equal.
    a = max_acceleration(SEED, math.pi / 2.0)
    assert math.isclose(a, max_acceleration(SEED, -math.pi / 2.0), rel_tol=1e-12)
    assert math.sqrt(a * length) < SEED.wheel_speed_max_mps  # the rim limit is not reached
    exact = 2.0 * math.sqrt(length / a)
    assert profile.duration_s >= exact * (1.0 - 1e-9)
    assert profile.duration_s <= exact * 1.002


def test_straight_line_asymmetric_limits_give_bang_bang_time():
    # Towards wheel A (body 0°) the vehicle tips sooner than towards the opposite edge (180°).
    length = 1.0
    path = StraightPath((0.0, 0.0), 0.0, length)
    heading = make_heading(path, 0.0, 0.0, "fixed", 0.0)
    vehicle = Vehicle(mu=None, motor_force_max_n=1e5, wheel_speed_max_mps=50.0)
    profile = time_optimal_profile(path, heading, vehicle, ds_m=0.005)
    a_acc = max_acceleration(vehicle, 0.0)
    a_dec = max_acceleration(vehicle, math.pi)
    assert a_acc != pytest.approx(a_dec)
    exact = math.sqrt(2.0 * length * (a_acc + a_dec) / (a_acc * a_dec))
    peak = math.sqrt(2.0 * length * a_acc * a_dec / (a_acc + a_dec))
    assume_rim_free = peak < vehicle.wheel_speed_max_mps
    assert assume_rim_free
    assert profile.duration_s >= exact * (1.0 - 1e-9)
    assert profile.duration_s <= exact * 1.005


@pytest.mark.parametrize("offset_rad", [0.0, 0.4, 1.0])
def test_arc_cruising_speed_is_root_of_lateral_limit_times_radius(offset_rad):
    radius = 2.0
    vehicle = Vehicle(wheel_speed_max_mps=50.0)  # the rim limit would otherwise bind first
    arc = ArcPath((0.0, 0.0), radius, 0.0, 1.5 * math.pi * radius)
    start_yaw = math.pi / 2.0 + offset_rad
    heading = make_heading(
        arc, start_yaw, start_yaw + 1.5 * math.pi, "tangent", offset_rad, symmetric=False
    )
    profile = time_optimal_profile(arc, heading, vehicle, ds_m=0.02)
    # Tangent heading + offset δ: the centripetal direction is at 90° − δ in the body frame.
    a_lat = max_acceleration(vehicle, math.pi / 2.0 - offset_rad)
    cruise = math.sqrt(a_lat * radius)
    middle = (profile.s > 0.4 * arc.length_m) & (profile.s < 0.6 * arc.length_m)
    assert profile.sdot[middle] == pytest.approx(cruise, rel=1e-4)
    assert profile.sdot.max() <= cruise * (1.0 + 1e-6)


def test_uniform_tightening_is_an_exact_time_scaling():
    path, heading = _sideways_line(3.0)
    base = time_optimal_profile(path, heading, SEED, ds_m=0.02)
    tau = 0.49
    slow = time_optimal_profile(path, heading, SEED, ds_m=0.02, tightening=tau)
    assert slow.duration_s == pytest.approx(base.duration_s / math.sqrt(tau), rel=1e-4)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    radius=st.floats(0.8, 4.0),
    offset=st.floats(0.0, 2.0 * math.pi / 3.0),
    mu_loose=st.floats(0.4, 1.0),
    shrink=st.floats(0.5, 1.0),
    window=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    tau=st.floats(0.2, 1.0),
)
def test_tighter_limits_are_never_faster(radius, offset, mu_loose, shrink, window, tau):
    arc = ArcPath((0.0, 0.0), radius, 0.5, 2.0 * radius)
    heading = make_heading(arc, 0.3, -0.4, "tangent", offset)
    loose = time_optimal_profile(arc, heading, Vehicle(mu=mu_loose), ds_m=0.05)
    tighter = time_optimal_profile(arc, heading, Vehicle(mu=mu_loose * shrink), ds_m=0.05)
    assert tighter.duration_s >= loose.duration_s * (1.0 - 1e-6)
    lo, hi = sorted(window)
    factors = np.where((loose.s >= lo * arc.length_m) & (loose.s <= hi * arc.length_m), tau, 1.0)
    local = time_optimal_profile(arc, heading, Vehicle(mu=mu_loose), ds_m=0.05, tightening=factors)
    assert local.duration_s >= loose.duration_s * (1.0 - 1e-6)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    radius=st.floats(0.6, 5.0),
    sweep=st.floats(0.5, 3.0),
    start_yaw=st.floats(-math.pi, math.pi),
    goal_yaw=st.floats(-math.pi, math.pi),
    k=st.integers(0, 7),
    ds=st.sampled_from([0.05, 0.1, 0.2]),
)
def test_dense_resampling_never_violates_a_limit(radius, sweep, start_yaw, goal_yaw, k, ds):
    arc = ArcPath((0.0, 0.0), radius, 0.0, sweep * radius, left=k % 2 == 0)
    heading = heading_options(arc, start_yaw, goal_yaw)[k]
    profile = time_optimal_profile(arc, heading, SEED, ds_m=ds)
    _check_every_instant(profile, SEED)


def test_reference_starts_and_ends_at_rest_on_the_path_ends():
    arc = ArcPath((0.0, 0.0), 1.5, 0.0, 3.0)
    heading = make_heading(arc, 0.2, 1.0, "tangent", 0.5)
    profile = time_optimal_profile(arc, heading, SEED, ds_m=0.05)
    ref = profile.to_reference(1e-3, hold_s=0.2)
    assert ref.duration_s >= profile.duration_s + 0.2 - 1e-3
    np.testing.assert_allclose(ref.velocity[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.velocity[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.pose[0], [*arc.position([0.0])[0], 0.2], atol=1e-9)
    end_yaw = heading.goal_yaw_rad
    np.testing.assert_allclose(ref.pose[-1], [*arc.position([3.0])[0], end_yaw], atol=1e-9)
    assert math.isclose(math.remainder(end_yaw - 1.0, 2.0 * math.pi), 0.0, abs_tol=1e-12)
    # Integrating the sampled velocity reproduces the sampled positions (consistent derivatives).
    integrated = np.cumsum(ref.velocity[:-1, :2] + ref.velocity[1:, :2], axis=0) * 0.5e-3
    np.testing.assert_allclose(ref.pose[1:, :2] - ref.pose[0, :2], integrated, atol=2e-4)


def test_static_overload_is_infeasible_with_a_reason():
    path, heading = _sideways_line(2.0)
    too_strict = Vehicle(f_safe_n=SEED.static_wheel_load_n * 1.05)
    with pytest.raises(ProfileInfeasibleError, match="standing still"):
        time_optimal_profile(path, heading, too_strict)


def test_compiled_kernels_match_their_python_twins():
    arc = ArcPath((0.0, 0.0), 1.2, 0.0, 2.5)
    heading = make_heading(arc, 0.0, 0.5, "tangent", 0.3)
    from planner.speed.profile import profile_setup

    s = np.linspace(0.0, arc.length_m, 21)
    setup = profile_setup(arc, heading, SEED, s, dense=False)
    G, xmax = setup.bounds(np.ones(s.size))
    delta = np.diff(s)
    # Interpolation scheme: each segment sees both of its ends' rows.
    A, B, G = _grid_segment_rows(setup, G, None)
    hi_c, hi_p = np.zeros(s.size), np.zeros(s.size)
    assert reachability.controllable_sets(A, B, G, xmax, delta, hi_c) == -1
    assert python_twin(reachability.controllable_sets)(A, B, G, xmax, delta, hi_p) == -1
    np.testing.assert_allclose(hi_c, hi_p, rtol=1e-12)
    x_c, u_c = np.zeros(s.size), np.zeros(s.size - 1)
    x_p, u_p = np.zeros(s.size), np.zeros(s.size - 1)
    reachability.greedy_forward(A, B, G, xmax, delta, hi_c, x_c, u_c)
    python_twin(reachability.greedy_forward)(A, B, G, xmax, delta, hi_p, x_p, u_p)
    np.testing.assert_allclose(x_c, x_p, rtol=1e-12, atol=1e-12)
    # The controllable set's upper end is never below the forward profile (it is reachable).
    assert np.all(x_c <= hi_c + 1e-12)


def test_heading_options_hit_start_and_goal_yaw_with_c2_blends():
    arc = ArcPath((0.0, 0.0), 2.0, 0.0, 4.0)
    for heading in heading_options(arc, 2.5, -2.0):
        q, dq, ddq = heading.evaluate(arc, np.array([0.0, arc.length_m]))
        assert q[0] == pytest.approx(2.5)
        assert math.remainder(q[1] - (-2.0), 2.0 * math.pi) == pytest.approx(0.0, abs=1e-9)
        # Finite differences of q3 agree with the analytic derivatives (C² law).
        s = np.linspace(0.01, arc.length_m - 0.01, 400)
        h = 1e-5
        qp = heading.evaluate(arc, s + h)[0]
        qm = heading.evaluate(arc, s - h)[0]
        q0, d1, d2 = heading.evaluate(arc, s)
        np.testing.assert_allclose((qp - qm) / (2 * h), d1, atol=1e-5)
        np.testing.assert_allclose((qp - 2 * q0 + qm) / h**2, d2, atol=2e-3)


def _dense_setup(arc, heading, n_grid=33):
    from planner.path.path_cache import CachedPath
    from planner.speed.profile import _setup

    s = np.linspace(0.0, arc.length_m, n_grid)
    return s, _setup(CachedPath(arc), heading, SEED, s, None, True)


def _fold(A, B, G, s_samples, s, q):
    """Each segment's rows over (u_i, x_i) from rows at its q samples (Shape (N q, m) each, the
    ends included): x = x_i + 2 u (s_k − s_i) gives (A + 2 (s_k − s_i) B) u + B x_i <= G,
    Shape (N, q m) each."""
    n = s.size - 1
    off = 2.0 * (s_samples - np.repeat(s[:-1], q))[:, None]
    return tuple(r.reshape(n, -1) for r in (A + off * B, B, G))


def test_a_cubic_paths_knots_are_kinks_of_the_dense_check():
    # S''' of a cubic spline jumps at its knots (the limits' slope with it): each must be
    # listed (PathSpline.kinks) and mark the dense samples around it; a quintic has none.
    import shapely

    from planner.path.path_cache import CachedPath
    from planner.path.splines import fit_spline
    from planner.speed.profile import BEND_SHARE_KINK, BEND_SHARE_SMOOTH, _setup

    x = np.linspace(0.0, 12.0, 25)
    route = np.column_stack([x, 1.5 * np.sin(x / 2.0)])
    room = shapely.box(-2.0, -4.0, 14.0, 4.0)
    cubic = fit_spline(route, room, 0.1, degree=3)
    quintic = fit_spline(route, room, 0.1, degree=5)
    assert cubic.tck[2] == 3 and quintic.tck[2] == 5 and quintic.kinks == ()
    kinks = np.array(cubic.kinks)
    assert kinks.size >= 3 and np.all(np.diff(kinks) > 0.0)
    eps = 1e-7

    def jump(s):
        return np.abs(cubic.derivative(s + eps, 3) - cubic.derivative(s - eps, 3)).max(axis=1)

    between = 0.5 * (kinks[:-1] + kinks[1:])
    assert np.all(jump(kinks) > 20.0 * jump(between).max())
    heading = make_heading(cubic, 0.0, 0.0, "tangent", 0.0)
    s = grid(cubic.length_m, 0.5)
    st = _setup(CachedPath(cubic), heading, SEED, s, None, True)
    n_f = st.frac.size
    lo, hi = st.s_dense.reshape(-1, n_f)[:, :-1], st.s_dense.reshape(-1, n_f)[:, 1:]
    near = np.zeros(st.s_dense.size, bool)
    for kink in (*kinks, *heading.seams):
        k, j = np.nonzero((lo <= kink) & (kink <= hi))
        near[k * n_f + j] = near[k * n_f + j + 1] = True
    assert np.all(st.bend[near] >= BEND_SHARE_KINK) and np.all(st.bend[~near] == BEND_SHARE_SMOOTH)


def test_grid_segment_rows_fold_both_ends_then_the_extra_rows():
    from planner.speed.profile import _accel_rows, _grid_segment_rows, profile_setup

    arc = ArcPath((0.0, 0.0), 1.2, 0.0, 2.5)
    heading = make_heading(arc, 0.0, 0.5, "tangent", 0.3)
    s = np.linspace(0.0, arc.length_m, 21)
    vehicle = Vehicle(operating=OperatingLimits(max_accel_mps2=0.4, max_decel_mps2=0.6))
    setup = profile_setup(arc, heading, vehicle, s, dense=False)
    tau = np.ones(s.size)
    G = setup.bounds(tau)[0]
    extra = _accel_rows(vehicle, tau)
    assert extra is not None and extra[0].shape[1] > 0
    got = _grid_segment_rows(setup, G, extra)
    ends = np.repeat(np.arange(s.size), 2)[1:-1]  # segment i's start then end: grid i, i + 1
    want = _fold(setup.A[ends], setup.B[ends], G[ends], s[ends], s, 2)
    for g, w, e in zip(got, want, extra, strict=True):
        assert g.flags.c_contiguous
        np.testing.assert_array_equal(g, np.hstack([w, e]))


def test_dense_rows_are_the_coefficients_times_the_limits():
    """Every sample's rows, made from eq. (1)'s parts at the distinct arc lengths as they join
    the LP, equal force_coefficients times the limit matrix at that sample, folded as
    segment_rows does; so do the grid rows."""
    from planner.speed.profile import _dense_samples

    arc = ArcPath((0.0, 0.0), 1.7, 0.3, 4.0)
    heading = make_heading(arc, 0.2, 1.0, "tangent", 0.4)
    s, st = _dense_setup(arc, heading)
    lim = force_limits(SEED)
    frac, s_dense = _dense_samples(s)
    np.testing.assert_array_equal(st.s_dense, s_dense)
    grid_c = force_coefficients(arc, heading, SEED, s)
    np.testing.assert_allclose(st.A, grid_c.a @ lim.matrix.T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(st.B, grid_c.b @ lim.matrix.T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(st.slack, lim.bound - grid_c.c @ lim.matrix.T, rtol=1e-12, atol=1e-9)
    n, q, m = s.size - 1, frac.size, lim.matrix.shape[0]
    width = q * (m + 1)
    tau_d = np.linspace(0.5, 1.0, n * q)
    dxmax = np.linspace(2.0, 3.0, n * q)
    SA, SB, SG = (np.zeros((n, width)) for _ in range(3))
    slot = np.zeros((n, width), np.int16)
    n_rows = np.zeros(n, np.int64)
    found = np.zeros((3, n * width))
    found[0] = np.repeat(np.arange(n), width)
    found[1] = np.tile(np.arange(width), n)
    reachability.apply_needs(
        found, n * width, st.parts, st.rows, st.off, tau_d, dxmax, q, 0.5, 0.9,
        SA, SB, SG, slot, n_rows, np.zeros((n, width), np.uint8), np.zeros(n, np.bool_),
    )  # fmt: skip
    assert np.all(n_rows == width)
    np.testing.assert_array_equal(slot, np.tile(np.arange(1, width + 1), (n, 1)))
    want = force_coefficients(arc, heading, SEED, s_dense)
    rows_a = np.concatenate([want.a @ lim.matrix.T, np.zeros((n * q, 1))], axis=1)
    rows_b = np.concatenate([want.b @ lim.matrix.T, np.ones((n * q, 1))], axis=1)
    bound = np.concatenate(
        [tau_d[:, None] * (lim.bound - want.c @ lim.matrix.T), dxmax[:, None]], axis=1
    )
    start = np.concatenate(
        [np.maximum(bound[:, :m] - 0.5, 0.0), bound[:, m:] * 0.9], axis=1
    ).reshape(n, q, m + 1)
    fold = _fold(rows_a, rows_b, start.reshape(n * q, -1), s_dense, s, q)
    for got, expected in zip((SA, SB, SG), fold, strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
    # The squared rim coefficient bound is at least every wheel's square at its sample.
    rim2 = (want.rim**2).reshape(n, q, 3)
    assert np.all(st.peak2 >= rim2.max(axis=2) - 1e-12)


def test_rim_peaks_keep_each_wheels_square_and_its_bulge():
    """Per sample, the largest over the wheels of its squared rim coefficient plus a quarter of
    the largest |second difference| of that square within the segment, sample by sample."""
    from planner.speed.profile import _rim_peaks

    rng = np.random.default_rng(11)
    n_seg, n_f = 5, 9
    rim = rng.normal(0.0, 1.5, (n_seg * (n_f - 1) + 1, 3))
    got = _rim_peaks(rim, n_seg, n_f)
    for k in range(n_seg):
        sq = [[rim[k * (n_f - 1) + q, w] ** 2 for w in range(3)] for q in range(n_f)]
        bulge = [
            max(abs(sq[q + 2][w] - 2.0 * sq[q + 1][w] + sq[q][w]) for q in range(n_f - 2)) / 4.0
            for w in range(3)
        ]
        for q in range(n_f):
            want = max(sq[q][w] + bulge[w] for w in range(3))
            assert got[k, q] == pytest.approx(want, rel=1e-12)


def test_dense_check_recomputes_the_slack_of_every_sample_from_scratch():
    """The check's smallest slack is the smallest slack of eq. (1) evaluated afresh at every
    dense sample for the profile's u and x; the final profile passes its own check."""
    from planner.speed.profile import DENSE_MARGIN_N, DENSE_SPEED_MARGIN, _dense_samples

    arc = ArcPath((0.0, 0.0), 1.2, 0.1, 3.5)
    heading = make_heading(arc, 0.4, -0.6, "tangent", 0.9)
    s, st = _dense_setup(arc, heading, 41)
    prof = time_optimal_profile(arc, heading, SEED, s_grid=s)
    frac, s_dense = _dense_samples(s)
    n, q = s.size - 1, frac.size
    seg = np.repeat(np.arange(n), q)
    u = prof.u[seg]
    x = prof.x[seg] + 2.0 * u * (s_dense - s[seg])
    c = force_coefficients(arc, heading, SEED, s_dense)
    w = c.a * u[:, None] + c.b * x[:, None] + c.c
    lim = force_limits(SEED)
    fresh = lim.margins(w[:, :3], w[:, 3:])
    assert fresh.min() >= DENSE_MARGIN_N - 1e-9
    bad = np.zeros(n, np.int64)
    slack = np.zeros(n)
    found = np.zeros((3, n * q * (lim.matrix.shape[0] + 1)))
    n_bad, lowest, n_found = reachability.dense_check(
        st.parts, st.rows, st.off, np.ones(n * q), st.bend, np.full(n * q, 1e4), prof.x, prof.u,
        q,
        DENSE_MARGIN_N, DENSE_SPEED_MARGIN, np.ones(n, np.bool_), bad, slack, found,
    )  # fmt: skip
    assert n_bad == 0 and n_found == 0
    assert lowest == pytest.approx(fresh.min(), abs=1e-9)
    np.testing.assert_allclose(slack, fresh.reshape(n, q, -1).min(axis=(1, 2)), atol=1e-9)
    # A profile 5 % faster everywhere violates its limits somewhere, and the check says where.
    n_bad, lowest, n_found = reachability.dense_check(
        st.parts, st.rows, st.off, np.ones(n * q), st.bend, np.full(n * q, 1e4), prof.x * 1.1025,
        prof.u * 1.1025, q, DENSE_MARGIN_N, DENSE_SPEED_MARGIN, np.ones(n, np.bool_), bad,
        slack, found,
    )  # fmt: skip
    assert n_bad > 0 and n_found > 0 and lowest < DENSE_MARGIN_N
    assert np.all(bad[found[0, :n_found].astype(int)] > 0)


def test_tabled_reference_matches_the_exact_one_to_the_table_error():
    """The table reference interpolates the exact one: error ~ ds² × (second derivative) / 8."""
    arc = ArcPath((0.0, 0.0), 2.0, 0.0, 5.0)
    heading = make_heading(arc, math.pi / 2, math.pi / 2 + 2.5, "tangent", 0.3)
    prof = time_optimal_profile(arc, heading, SEED, ds_m=0.05)
    exact = prof.to_reference(1e-3, hold_s=0.2)
    tabled = prof.to_reference(1e-3, hold_s=0.2, table_ds_m=0.005)
    assert tabled.pose.shape == exact.pose.shape
    # Position on a 2 m circle: chord error ds² / (8 R) = 1.6e-6 m; yaw and rates likewise small.
    np.testing.assert_allclose(tabled.pose[:, :2], exact.pose[:, :2], atol=2e-6)
    np.testing.assert_allclose(tabled.pose[:, 2], exact.pose[:, 2], atol=1e-5)
    np.testing.assert_allclose(tabled.velocity, exact.velocity, atol=1e-4)
    np.testing.assert_allclose(tabled.accel, exact.accel, atol=5e-3 * np.abs(exact.accel).max())
    # At rest at both ends, exactly.
    assert np.all(tabled.velocity[0] == 0.0) and np.all(tabled.velocity[-1] == 0.0)


def _all_rows_profile(path, heading, s):
    """The dense profile with every sample's rows in the LP from the start (the refinement's
    tightening then as for the lazy LP)."""
    from unittest import mock

    from planner.speed import profile as prof

    start = prof._initial_rows

    def every_row(st, tau_d, dxmax):
        lp = start(st, tau_d, dxmax)
        k, r = np.nonzero(lp.slot == 0)
        found = np.zeros((3, k.size))
        found[0], found[1] = k, r
        reachability.apply_needs(
            found, k.size, st.parts, st.rows, st.off, tau_d, dxmax, st.frac.size,
            prof.SOLVER_MARGIN_N, prof._SPEED_KEEP, lp.SA, lp.SB, lp.SG, lp.slot, lp.n_rows,
            lp.tightened, np.zeros(st.delta.size, np.bool_),
        )  # fmt: skip
        assert np.all(lp.slot > 0)
        return lp

    with mock.patch.object(prof, "_initial_rows", every_row):
        return time_optimal_profile(path, heading, SEED, s_grid=s)


@pytest.mark.parametrize("k", range(4))
def test_lazy_profile_lies_between_grid_only_and_every_row(k):
    """The lazy LP always holds the grid-only rows (so it is never faster than grid-only), and
    its rows join only where the check asks: as fast as the LP with every row to within what
    the order of the check's tightening moves (1e-4), and admissible at every instant."""
    arc = ArcPath((0.0, 0.0), 0.9 + 0.5 * k, 0.2 * k, 2.5 + k, left=k % 2 == 1)
    heading = heading_options(arc, 0.4 * k, -0.7 * k)[k]
    s = np.linspace(0.0, arc.length_m, int(arc.length_m / 0.1) + 1)
    lazy = time_optimal_profile(arc, heading, SEED, s_grid=s)
    grid_only = time_optimal_profile(arc, heading, SEED, s_grid=s, dense=False)
    every = _all_rows_profile(arc, heading, s)
    assert lazy.duration_s >= grid_only.duration_s * (1.0 - 1e-9)
    assert lazy.duration_s <= every.duration_s * (1.0 + 1e-4)
    _check_every_instant(lazy, SEED)


def test_lazy_profile_is_the_grid_only_one_where_that_is_dense_admissible():
    # Sideways along a line the coefficients are constant and the rim limit is not reached:
    # the grid-only profile already passes the dense check, so no row joins.
    path, heading = _sideways_line(1.5)
    s = np.linspace(0.0, 1.5, 31)
    lazy = time_optimal_profile(path, heading, SEED, s_grid=s)
    grid_only = time_optimal_profile(path, heading, SEED, s_grid=s, dense=False)
    assert lazy.refinements == 0
    np.testing.assert_allclose(lazy.x, grid_only.x, rtol=1e-12, atol=1e-12)
    assert lazy.duration_s == pytest.approx(grid_only.duration_s, rel=1e-12)


@given(
    st.lists(st.integers(-5, 5), min_size=1, max_size=12),
    st.floats(-7.0, 7.0, allow_nan=False) | st.just(math.nan),
)
def test_the_shaped_states_bisection_is_numpys_right_searchsorted(values, t):
    """``profile._count_not_above`` (the shaped states' own search) against numpy, ties (equal
    grid times) and a NaN time included; the kernel calls it compiled, here its twin runs."""
    from planner.speed.profile import _count_not_above

    pt = np.sort(np.asarray(values, float))
    for x in (t, float(pt[0]), float(pt[-1])):
        assert python_twin(_count_not_above)(pt, x) == np.searchsorted(pt, x, side="right")


def test_shaped_motion_is_the_moving_average_of_the_profile():
    """On a straight bang-bang line, s(t) = a t²/2 while accelerating: its mean over the last T
    seconds is (a/2)(t² − tT + T²/3), the mean speed a (t − T/2); the switch to braking, a step
    of 2a in the profile, ramps over T; the shaped motion rests at the goal T later."""
    length, width = 1.5, 0.02
    path, heading = _sideways_line(length)
    profile = time_optimal_profile(path, heading, SEED, ds_m=0.01)
    a = float(profile.u[0])
    shaped = profile.shaped(width)
    assert shaped.duration_s == pytest.approx(profile.duration_s + width, abs=1e-12)
    t = np.linspace(width, 0.4 * profile.duration_s, 50)
    s, sdot, sddot = shaped.states_at(t)
    np.testing.assert_allclose(s, 0.5 * a * (t * t - t * width + width * width / 3.0), rtol=1e-9)
    np.testing.assert_allclose(sdot, a * (t - 0.5 * width), rtol=1e-9)
    np.testing.assert_allclose(sddot, a, rtol=1e-9)
    # Consistent derivatives, a path acceleration that never steps, rest at both ends.
    dt = 1e-4
    t = np.arange(0.0, shaped.duration_s + 0.05, dt)
    s, sdot, sddot = shaped.states_at(t)
    steps = np.abs(np.diff(profile.u)).max()
    np.testing.assert_allclose(np.diff(s) / dt, 0.5 * (sdot[1:] + sdot[:-1]), atol=1e-6)
    # The trapezoid rule is exact on s̈'s ramps but for a kink inside a step (jerk J → 0: its
    # error is at most J dt / 8 per step).
    np.testing.assert_allclose(
        np.diff(sdot) / dt, 0.5 * (sddot[1:] + sddot[:-1]), atol=steps / width * dt / 8.0
    )
    assert np.abs(np.diff(sddot)).max() <= steps / width * dt * (1.0 + 1e-6)
    assert np.abs(np.diff(profile.states_at(t)[2])).max() >= 1.5 * abs(a)  # the profile steps
    assert s[0] == 0.0 and sdot[0] == 0.0
    assert s[-1] == pytest.approx(length, abs=1e-9) and sdot[-1] == 0.0
    assert sddot[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(s) >= -1e-12)
    # Width 0 is the profile itself; the grid arrays are always the unshaped profile's.
    np.testing.assert_array_equal(profile.shaped(0.0).states_at(t)[0], profile.states_at(t)[0])
    np.testing.assert_array_equal(shaped.t, profile.t)
    with pytest.raises(ValueError, match="shaping_s"):
        profile.shaped(-0.01)


def test_tightening_the_forces_only_keeps_the_rim_speed_cruise():
    """A 12 m sideways line cruises at the rim-speed limit between its ramps. Tightening the
    force limits alone (τ = 0.49) keeps that cruise speed and scales the ramps' acceleration by
    τ (each ramp takes 1/τ × its time and length); tightening the speed bound too slows the
    cruise by √τ (the exact time scaling)."""
    path, heading = _sideways_line(12.0)
    base = time_optimal_profile(path, heading, SEED, ds_m=0.05)
    tau = 0.49
    forces = time_optimal_profile(
        path, heading, SEED, ds_m=0.05, tightening=tau, tighten_speed=False
    )
    both = time_optimal_profile(path, heading, SEED, ds_m=0.05, tightening=tau)
    v = float(base.sdot.max())
    assert "wheel_speed" in {b[2] for b in base.binding}
    assert float(forces.sdot.max()) == pytest.approx(v, rel=1e-6)
    assert float(both.sdot.max()) == pytest.approx(math.sqrt(tau) * v, rel=1e-4)
    # Ramps of acceleration a: each takes v / a and v² / (2a) of the length.
    a = float(base.u[0])
    ramps = 2.0 * (v / a - v * v / (2.0 * a) / v)
    assert forces.duration_s == pytest.approx(base.duration_s + ramps * (1.0 / tau - 1.0), rel=2e-3)
    assert both.duration_s == pytest.approx(base.duration_s / math.sqrt(tau), rel=1e-4)
    assert base.duration_s < forces.duration_s < both.duration_s


@pytest.mark.parametrize("dense", [True, False])
def test_binding_runs_tile_the_path_and_name_the_limit_that_binds(dense):
    """The runs cover [0, L] end to end with no gap, neighbours differ in label (merged), and on
    a bang-bang straight line the traction of some wheel binds at both ends (accelerating and
    braking), as the closed form of that line says; the grid-only profile's runs, computed on
    first use, are the same on every read and on its shaped copy."""
    length = 1.5
    path, heading = _sideways_line(length)
    prof = time_optimal_profile(path, heading, SEED, ds_m=0.01, dense=dense)
    runs = prof.binding
    assert runs[0][0] == 0.0 and runs[-1][1] == pytest.approx(length, abs=1e-12)
    assert all(a[1] == b[0] for a, b in zip(runs, runs[1:], strict=False))
    assert all(a[2] != b[2] for a, b in zip(runs, runs[1:], strict=False))
    names = set(force_limits(SEED).names)
    assert runs[0][2] in names and runs[-1][2] in names
    assert prof.binding is runs
    assert prof.shaped(0.02).binding == runs


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_raised_speed_box_keeps_every_line_below_the_bound_and_only_rises(seed):
    """The grid bounds of a dense problem's speed box: every segment's line between its ends'
    bounds stays below the samples' bounds, nothing is lower than the chord-scaled box, and
    no single point can rise further (each is held by one of its two segments or its cap)."""
    from planner.speed.profile import _box, _raised_box

    rng = np.random.default_rng(seed)
    n, q = int(rng.integers(2, 30)), 9
    frac = np.linspace(0.0, 1.0, q)
    # Bounds bowing below their chords (convex) or above them, as a rim-speed bound does.
    ends = rng.uniform(0.2, 5.0, n + 1)
    bow = rng.uniform(-0.6, 0.6, n)[:, None] * 4.0 * frac * (1.0 - frac)
    chord = ends[:-1, None] + frac * (ends[1:] - ends[:-1])[:, None]
    xb = chord * (1.0 + bow).clip(0.2)
    base = np.where(rng.random(n + 1) < 0.2, rng.uniform(0.1, 5.0, n + 1), np.inf)
    c = np.minimum(1.0, (xb / chord).min(axis=1))
    box = _box(base, xb[:, 0] * c, xb[:, -1] * c)
    raised = _raised_box(box, base, xb, frac, c < 1.0)
    lines = raised[:-1, None] * (1.0 - frac) + raised[1:, None] * frac
    assert np.all(lines <= xb * (1.0 + 1e-12))
    assert np.all(raised >= box * (1.0 - 1e-12)) and np.all(raised <= base)
    for k in range(n + 1):
        up = raised.copy()
        up[k] *= 1.0 + 1e-6
        lines = up[:-1, None] * (1.0 - frac) + up[1:, None] * frac
        assert up[k] > base[k] or np.any(lines > xb * (1.0 + 1e-9))


def test_grid_only_durations_are_each_laws_own_profile_time():
    # Every law of a path at once must give each law's own grid-only profile time, to the bit
    # (the yaw search ranks by them), and each infeasible law its own error.
    arc = ArcPath((0.0, 0.0), 3.0, 0.0, 0.8 * math.pi * 3.0)
    capped = Vehicle(operating=OperatingLimits(max_yaw_rate_radps=0.8))
    for vehicle in (SEED, capped):
        laws = heading_options(arc, 0.3, 2.0, n_offsets=6, symmetric=False)
        found = grid_only_durations(arc, laws, vehicle, grid(arc.length_m, 0.3))
        own = [
            time_optimal_profile(arc, h, vehicle, ds_m=0.3, dense=False).duration_s for h in laws
        ]
        assert found == own
        assert len(set(own)) > 1  # the laws differ, so a mix-up would show
    too_strict = Vehicle(f_safe_n=SEED.static_wheel_load_n * 1.05)
    errors = grid_only_durations(arc, laws, too_strict, grid(arc.length_m, 0.3))
    assert all(
        isinstance(e, ProfileInfeasibleError) and "standing still" in e.reason for e in errors
    )


@pytest.mark.parametrize(
    "bad",
    [[0.0], [0.0, 2.0, 1.0, 4.0], [0.5, 2.0, 4.0], [0.0, 2.0, 3.0], [0.0, np.nan, 4.0], []],
)
def test_an_invalid_s_grid_is_refused_naming_it(bad):
    line = StraightPath((0.0, 0.0), 0.0, 4.0)
    law = make_heading(line, 0.0, 0.0, "tangent", 0.0)
    with pytest.raises(ValueError, match="s_grid"):
        grid_only_durations(line, [law], SEED, np.array(bad))
    with pytest.raises(ValueError, match="s_grid"):
        time_optimal_profile(line, law, SEED, s_grid=np.array(bad), dense=False)
    assert grid_only_durations(line, [law], SEED, np.linspace(0.0, 4.0, 9))[0] > 0.0


def test_parts_of_many_laws_are_each_laws_own_parts_and_the_coefficients():
    # One pass over every law must give each law's own parts to the bit, and those parts must
    # be force_coefficients' a, b, c (an independent per-point evaluation of eq. (1)).
    from planner.path.path_cache import CachedPath
    from planner.speed.profile import _parts_at, _probe

    arc = ArcPath((0.0, 0.0), 3.0, 0.0, 0.8 * math.pi * 3.0)
    laws = heading_options(arc, 0.3, 2.0, n_offsets=6, symmetric=False)
    s = grid(arc.length_m, 0.3)
    n = s.size
    stacked = _parts_at(CachedPath(arc), laws, SEED, s, _probe(n))
    for h, law in enumerate(laws):
        own = _parts_at(CachedPath(arc), [law], SEED, s, _probe(n))
        for got, want in zip(stacked, own, strict=True):
            assert np.array_equal(got[h * n : (h + 1) * n], want)
        co = force_coefficients(arc, law, SEED, s)
        a, b, c = own[:-1]
        np.testing.assert_allclose(a, co.a, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b, co.b, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(c, co.c, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(own[-1], co.rim, rtol=1e-9, atol=1e-12)


class _LineArcLine:
    """Curvature (1/m) of a straight line with a bend over [bend_from_m, bend_to_m]: what
    ``ranking_grid`` reads (its curvature rate is zero, as on a line and on an arc)."""

    def __init__(self, length_m: float, bend_from_m: float, bend_to_m: float, radius_m: float):
        self.length_m, self.bend, self.radius_m = length_m, (bend_from_m, bend_to_m), radius_m

    def curvature(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, float)
        return np.where((s >= self.bend[0]) & (s <= self.bend[1]), 1.0 / self.radius_m, 0.0)

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray:
        return np.zeros(np.asarray(s, float).size)


def test_ranking_grid_keeps_every_fine_point_of_a_bend_shorter_than_its_coarse_spacing():
    from planner.speed.profile import RANKING_COARSENING, RANKING_PAD_M, ranking_grid

    fine = grid(60.0, 0.3)
    coarse = fine[::RANKING_COARSENING]
    # A 1.6 m arc strictly between two coarse points (28.8 m and 31.2 m), both flat.
    path = _LineArcLine(60.0, 29.2, 30.8, 2.0)
    assert np.all(path.curvature(coarse) == 0.0) and coarse[1] - coarse[0] > 1.6
    s = ranking_grid(path, 0.3, 1.5)
    assert np.all(np.isin(s, fine))
    near = fine[(fine >= 29.2 - RANKING_PAD_M) & (fine <= 30.8 + RANKING_PAD_M)]
    assert near.size > 20 and np.all(np.isin(near, s))
    # Beyond the pads, the straight stretches stay coarse.
    far = s[(s > 1.5 + RANKING_PAD_M + 0.3) & (s < 29.2 - RANKING_PAD_M - 0.3)]
    assert np.all(np.isin(far, coarse)) and far.size > 3


def test_ranking_grid_is_coarse_only_where_the_path_runs_straight():
    from planner.speed.profile import RANKING_COARSENING, RANKING_PAD_M, ranking_grid

    line = StraightPath((0.0, 0.0), 0.4, 60.0)
    arc = ArcPath((0.0, 0.0), 4.0, 0.0, 20.0)
    for path, bends in ((line, False), (arc, True)):
        fine = grid(path.length_m, 0.3)
        s = ranking_grid(path, 0.3, 1.5)
        assert np.all(np.isin(s, fine)) and s[0] == 0.0 and s[-1] == path.length_m
        assert np.all(np.diff(s) > 0.0)
        step = np.diff(s)
        assert step.max() <= RANKING_COARSENING * (fine[1] - fine[0]) * (1.0 + 1e-12)
        if bends:  # |κ| = 0.25 / m everywhere: every point of the uniform grid
            np.testing.assert_array_equal(s, fine)
            continue
        # Fine within the blends and their pad (and a fine interval) of either end only.
        fine_step = np.isclose(step, fine[1] - fine[0])
        reach = 1.5 + RANKING_PAD_M + 0.3
        mid = s[:-1][fine_step]
        assert np.all((mid < reach + 1e-9) | (mid > path.length_m - reach - 1e-9))
        assert s.size < 0.3 * fine.size
    # On the straight line the ranked time is the uniform grid's: the cruise between the
    # coarse points holds as it does between the fine ones.
    law = make_heading(line, 0.4, 0.4, "tangent", 0.0)
    uniform = time_optimal_profile(line, law, SEED, ds_m=0.3, dense=False).duration_s
    ranked = time_optimal_profile(
        line, law, SEED, s_grid=ranking_grid(line, 0.3, law.blend_m), dense=False
    ).duration_s
    assert ranked == pytest.approx(uniform, rel=1e-6)


def test_a_laws_kept_end_yaws_are_its_middle_laws_at_the_ends():
    # make_heading keeps the middle law's yaw at both ends for every evaluation to blend from:
    # the same numbers, to the bit, as evaluating the middle law there.
    arc = ArcPath((1.0, 2.0), 2.5, 0.7, 6.0, left=False)
    for law in heading_options(arc, 0.2, -2.9, n_offsets=6, symmetric=True):
        np.testing.assert_array_equal(
            law.middle_ends, law.middle(arc, np.array([0.0, arc.length_m]))[0]
        )


def test_the_speed_limit_curve_is_the_largest_admissible_speed_at_each_point():
    """``Profile.limit_sdot`` (computed on first read, from the profile's setup): at each grid
    point some u admits x = ṡ², and none admits a little more unless x is at its bound; the
    profile never exceeds it, and a shaped or re-tightened profile draws the same curve."""
    from planner.speed.profile import profile_setup
    from planner.speed.window import windowed_profile

    arc = ArcPath((0.0, 0.0), 1.2, 0.0, 2.5)
    heading = make_heading(arc, 0.0, 0.5, "tangent", 0.3)
    prof = time_optimal_profile(arc, heading, SEED, ds_m=0.05)
    st = profile_setup(prof.path, prof.heading, prof.vehicle, prof.s)
    x_lim = st.limit_curve()
    np.testing.assert_array_equal(prof.limit_sdot, np.sqrt(x_lim))
    G, xmax = st.bounds(np.ones(prof.s.size))

    def admissible(i: int, x: float) -> bool:
        rhs = G[i] - st.B[i] * x
        up, down, flat = st.A[i] > 1e-9, st.A[i] < -1e-9, np.abs(st.A[i]) <= 1e-9
        hi = np.min(rhs[up] / st.A[i][up], initial=math.inf)
        lo = np.max(rhs[down] / st.A[i][down], initial=-math.inf)
        return lo <= hi + 1e-9 * (1.0 + abs(hi)) and np.all(rhs[flat] >= -1e-9)

    cap = np.minimum(xmax, reachability.X_CAP)
    for i in range(prof.s.size):
        assert admissible(i, x_lim[i])
        assert x_lim[i] <= cap[i]
        if x_lim[i] < cap[i] * (1.0 - 1e-9):
            assert not admissible(i, x_lim[i] * (1.0 + 1e-6) + 1e-9)
    assert np.all(prof.x <= x_lim * (1.0 + 1e-9) + 1e-12)
    np.testing.assert_array_equal(prof.shaped(0.02).limit_sdot, prof.limit_sdot)
    tau = np.ones(prof.s.size)
    tau[prof.s.size // 2] = 0.9
    np.testing.assert_array_equal(windowed_profile(prof, tau).limit_sdot, prof.limit_sdot)
