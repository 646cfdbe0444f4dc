"""Reachability kernels: the hinted controllable sets agree with the plain ones."""

from __future__ import annotations

import math

import numpy as np

from dynamics import Vehicle
from dynamics.limits import force_limits
from planner import reachability
from planner.analytic_paths import ArcPath
from planner.heading import make_heading
from planner.profile import _rows, _xmax, force_coefficients, limit_rows

SEED = Vehicle()


def _problem(tau: float):
    arc = ArcPath((0.0, 0.0), 1.5, 0.0, 3.0)
    heading = make_heading(arc, math.pi / 2, math.pi / 2 + 2.0, "tangent", 0.2)
    s = np.linspace(0.0, arc.length_m, 41)
    coef = force_coefficients(arc, heading, SEED, s)
    A, B, G = _rows(coef, force_limits(SEED), np.full(s.size, tau))
    xmax = _xmax(coef, SEED, np.full(s.size, tau))
    SA, SB, SG = reachability.segment_rows(
        np.stack([A[:-1], A[1:]], axis=1),
        np.stack([B[:-1], B[1:]], axis=1),
        np.stack([G[:-1], G[1:]], axis=1),
        np.column_stack([s[:-1], s[1:]]),
        s,
    )
    return SA, SB, SG, xmax, np.diff(s)


def test_hint_from_a_looser_problem_gives_the_same_sets():
    loose = _problem(1.0)
    tight = _problem(0.6)
    hint = np.zeros(loose[3].size)
    assert reachability.controllable_sets(*loose, hint) == -1
    plain = np.zeros_like(hint)
    assert reachability.controllable_sets(*tight, plain) == -1
    # The tighter problem's sets are inside the looser one's (what makes the hint valid).
    assert np.all(plain <= hint + 1e-9)
    for kernel in (
        reachability.controllable_sets_hinted,
        reachability.controllable_sets_hinted.py_func,
    ):
        hinted = np.zeros_like(hint)
        assert kernel(*tight, hint, hinted) == -1
        np.testing.assert_allclose(hinted, plain, rtol=1e-10, atol=1e-12)
    # Its own sets as the hint: unchanged.
    again = np.zeros_like(hint)
    reachability.controllable_sets_hinted(*tight, plain, again)
    np.testing.assert_array_equal(again, plain)


def test_solve_with_a_hint_gives_the_same_profile():
    tight = _problem(0.6)
    x0, u0, hi0, f0 = reachability.solve(*tight)
    _, _, hint, _ = reachability.solve(*_problem(1.0))
    x1, u1, hi1, f1 = reachability.solve(*tight, hint=hint)
    assert f0 == f1 == -1
    np.testing.assert_allclose(x1, x0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(u1, u0, rtol=1e-8, atol=1e-9)


def test_limit_rows_is_the_matrix_product():
    rng = np.random.default_rng(4)
    w = rng.normal(size=(57, 6))
    F = force_limits(SEED).matrix
    np.testing.assert_allclose(limit_rows(w, F), w @ F.T, rtol=1e-13, atol=1e-12)
    out = np.empty((57, F.shape[0]))
    from planner.profile import _limit_rows_kernel

    _limit_rows_kernel.py_func(w, F, out)
    np.testing.assert_allclose(out, limit_rows(w, F), rtol=1e-14, atol=1e-13)


def _row_state(seed: int):
    rng = np.random.default_rng(seed)
    n_seg, n_f, m = 6, 4, 3
    m1 = m + 1
    dslack = rng.uniform(0.0, 50.0, (n_seg * n_f, m))
    tau_d = rng.uniform(0.3, 1.0, n_seg * n_f)
    dxmax = rng.uniform(1.0, 9.0, n_seg * n_f)
    width = n_f * m1
    need = np.where(rng.random((n_seg, width)) < 0.4, rng.uniform(0.0, 60.0, (n_seg, width)), 0.0)
    return dslack, tau_d, dxmax, n_f, m1, need


def _bound(dslack, tau_d, dxmax, n_f, m1):
    """Row bounds by segment (N, n_f (m + 1)): force rows tau dslack, then the speed row."""
    force = tau_d[:, None] * dslack
    rows = np.concatenate([force, dxmax[:, None]], axis=1)
    return rows.reshape(-1, n_f * m1)


def _entries(need):
    """``dense_check``'s (segment, row, need) entries of a need table (N, R)."""
    k, r = np.nonzero(need > 0.0)
    found = np.zeros((3, need.size))
    found[:, : k.size] = k, r, need[k, r]
    return found, k.size


def test_rows_start_at_the_segment_ends_and_join_at_the_solver_margin():
    dslack, tau_d, dxmax, n_f, m1, need = _row_state(3)
    n_seg, width = need.shape
    bound = _bound(dslack, tau_d, dxmax, n_f, m1)
    speed_row = (np.arange(width) % m1) == m1 - 1
    start = np.where(speed_row[None, :], bound * 0.9, np.maximum(bound - 0.5, 0.0))
    ends = np.r_[np.arange(m1 - 1), (n_f - 1) * m1 + np.arange(m1 - 1)]
    at_ends = np.isin(np.arange(width), ends)[None, :]
    found, n_found = _entries(need)
    for start_k, apply_k in (
        (reachability.start_rows, reachability.apply_needs),
        (reachability.start_rows.py_func, reachability.apply_needs.py_func),
    ):
        SG = np.full((n_seg, width), np.nan)
        rows = np.zeros((n_seg, width), np.int32)
        n_rows = np.zeros(n_seg, np.int64)
        active = np.zeros((n_seg, width), np.bool_)
        start_k(dslack, tau_d, dxmax, n_f, 0.5, 0.9, SG, rows, n_rows, active)
        assert np.all(n_rows == ends.size)
        np.testing.assert_array_equal(
            np.sort(rows[:, : ends.size], axis=1), np.tile(ends, (n_seg, 1))
        )
        assert active.sum() == n_seg * ends.size and np.all(active[:, ends])
        np.testing.assert_allclose(SG[active], start[active], rtol=1e-15)
        tightened = np.zeros((n_seg, width), np.uint8)
        dirty = np.zeros(n_seg, np.bool_)
        added, lowered = apply_k(
            found, n_found, dslack, tau_d, dxmax, n_f, 0.5, 0.9, SG, rows, n_rows, active,
            tightened, dirty,
        )  # fmt: skip
        flagged = need > 0.0
        # Flagged rows join at the solver's margin; flagged rows already active are tightened.
        assert added == int((flagged & ~at_ends).sum())
        assert lowered == int((flagged & at_ends).sum())
        np.testing.assert_array_equal(active, flagged | at_ends)
        joined = flagged & ~at_ends
        np.testing.assert_allclose(SG[joined], start[joined], rtol=1e-15)
        np.testing.assert_array_equal(tightened, flagged & at_ends)
        for k in range(n_seg):
            assert sorted(rows[k, : n_rows[k]]) == list(np.flatnonzero(active[k]))
        np.testing.assert_array_equal(dirty, flagged.any(axis=1))


def test_apply_needs_keeps_the_needed_slack_and_matches_its_twin():
    dslack, tau_d, dxmax, n_f, m1, need = _row_state(9)
    bound = _bound(dslack, tau_d, dxmax, n_f, m1)
    rng = np.random.default_rng(1)
    SG0 = np.maximum(bound - rng.uniform(0.0, 5.0, bound.shape), 0.0)
    active0 = rng.random(bound.shape) < 0.6
    tightened0 = rng.integers(0, 4, bound.shape).astype(np.uint8)
    growth = 1.0 + 0.05 * (2.0**tightened0 - 1.0)
    hit = active0 & (need > 0.0)
    expected = np.where(hit, np.maximum(np.minimum(SG0, bound - need * growth), 0.0), SG0)
    found, n_found = _entries(np.where(active0, need, 0.0))
    for kernel in (reachability.apply_needs, reachability.apply_needs.py_func):
        SG = SG0.copy()
        tightened = tightened0.copy()
        active = active0.copy()
        rows = np.zeros(SG.shape, np.int32)
        n_rows = np.zeros(SG.shape[0], np.int64)
        dirty = np.zeros(need.shape[0], np.bool_)
        added, lowered = kernel(
            found, n_found, dslack, tau_d, dxmax, n_f, 0.5, 0.9, SG, rows, n_rows, active,
            tightened, dirty,
        )  # fmt: skip
        assert added == 0 and lowered == int(hit.sum())
        np.testing.assert_array_equal(dirty, hit.any(axis=1))
        np.testing.assert_allclose(SG, expected, rtol=1e-14, atol=1e-12)
        np.testing.assert_array_equal(tightened, tightened0 + hit)
        # Never loosened; where tightened, the row keeps at least the needed slack.
        assert np.all(SG <= SG0) and np.all(SG >= 0.0)
        kept = hit & (SG > 0.0)
        assert np.all((bound - SG)[kept] >= need[kept] - 1e-9)
