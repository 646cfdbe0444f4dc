"""Reachability kernels: the hinted controllable sets agree with the plain ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dynamics import Vehicle
from dynamics.jit import python_twin
from dynamics.limits import force_limits
from planner.path.analytic_paths import ArcPath
from planner.path.heading import make_heading
from planner.speed import reachability
from planner.speed.profile import _grid_segment_rows, limit_rows, profile_setup

SEED = Vehicle()


def _problem(tau: float):
    arc = ArcPath((0.0, 0.0), 1.5, 0.0, 3.0)
    heading = make_heading(arc, math.pi / 2, math.pi / 2 + 2.0, "tangent", 0.2)
    s = np.linspace(0.0, arc.length_m, 41)
    setup = profile_setup(arc, heading, SEED, s, dense=False)
    G, xmax = setup.bounds(np.full(s.size, tau))
    SA, SB, SG = _grid_segment_rows(setup, G, None)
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
        python_twin(reachability.controllable_sets_hinted),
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
    from planner.speed.profile import _limit_rows_kernel

    _limit_rows_kernel.py_func(w, F, out)
    np.testing.assert_allclose(out, limit_rows(w, F), rtol=1e-14, atol=1e-13)


def _row_state(seed: int):
    """A small dense problem: eq. (1)'s parts at P distinct points, the seed's limits."""
    from planner.speed.profile import _sparse_rows

    rng = np.random.default_rng(seed)
    n_seg, n_f = 6, 4
    n_pts = n_seg * (n_f - 1) + 1
    parts = tuple(rng.normal(0.0, 20.0, (n_pts, 6)) for _ in range(3))
    lim = force_limits(SEED)
    off = np.tile(np.linspace(0.0, 0.2, n_f), n_seg)
    tau_d = rng.uniform(0.3, 1.0, n_seg * n_f)
    dxmax = rng.uniform(1.0, 9.0, n_seg * n_f)
    return parts, lim, _sparse_rows(lim), off, tau_d, dxmax, n_f


def _reference_rows(parts, lim, off, tau_d, dxmax, n_f):
    """(A, B, bound) of every row by segment, Shape (N, n_f (m + 1)), from the dense products."""
    fa, fb, fc = parts
    F = lim.matrix
    n_seg = off.size // n_f
    p = (np.arange(n_seg)[:, None] * (n_f - 1) + np.arange(n_f)[None, :]).reshape(-1)
    a = fa[p] @ F.T
    b = fb[p] @ F.T
    c = lim.bound - fc[p] @ F.T
    A = np.concatenate([a + off[:, None] * b, off[:, None]], axis=1)
    B = np.concatenate([b, np.ones((b.shape[0], 1))], axis=1)
    G = np.concatenate([tau_d[:, None] * c, dxmax[:, None]], axis=1)
    return tuple(v.reshape(n_seg, -1) for v in (A, B, G))


def _apply_needs_loop(
    found, n_found, parts, lim, off, tau_d, dxmax, n_f, margin_n, keep,
    SA, SB, SG, slot, n_rows, tightened, dirty,
):  # fmt: skip
    """``reachability.apply_needs`` entry by entry, as its docstring states it (the compiled
    loop it replaced): the reference its array form must equal exactly."""
    m = lim[0].shape[0]
    added = lowered = 0
    for e in range(n_found):
        k, r, need = int(found[0, e]), int(found[1, e]), found[2, e]
        dirty[k] = True
        q, j = divmod(r, m + 1)
        i = k * n_f + q
        if j == m:
            a, b, g = off[i], 1.0, dxmax[i]
        else:
            p = k * (n_f - 1) + q
            row_a, row_b, row_slack = reachability.limit_row.py_func(parts, lim, p, j)
            a, b, g = row_a + off[i] * row_b, row_b, tau_d[i] * row_slack
        c = slot[k, r] - 1
        if c < 0:
            c = n_rows[k]
            SA[k, c], SB[k, c] = a, b
            SG[k, c] = g * keep if j == m else (0.0 if g - margin_n < 0.0 else g - margin_n)
            slot[k, r] = c + 1
            n_rows[k] = c + 1
            added += 1
            continue
        v = g - need * (1.0 + 0.05 * (2.0 ** tightened[k, c] - 1.0))
        v = SG[k, c] if SG[k, c] < v else v
        SG[k, c] = v if v > 0.0 else 0.0
        tightened[k, c] += 1
        lowered += 1
    return added, lowered


def _empty_lp(n_seg: int, width: int) -> tuple[np.ndarray, ...]:
    """A dense problem's LP with no rows: SA, SB, SG (NaN), slot, n_rows, tightened, dirty."""
    SA, SB, SG = (np.full((n_seg, width), np.nan) for _ in range(3))
    slot = np.zeros((n_seg, width), np.int16)
    n_rows = np.zeros(n_seg, np.int64)
    tightened = np.zeros((n_seg, width), np.uint8)
    return SA, SB, SG, slot, n_rows, tightened, np.zeros(n_seg, np.bool_)


def _shuffled_entries(need: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (segment, row, need) entries where ``need`` > 0, in a random order: k, r and the
    entries as ``dense_check`` gives them, Shape (3, n)."""
    k, r = np.nonzero(need > 0.0)
    order = rng.permutation(k.size)
    k, r = k[order], r[order]
    found = np.zeros((3, k.size))
    found[:] = k, r, need[k, r]
    return k, r, found


def test_rows_join_at_the_solver_margin_and_are_tightened_after():
    parts, lim, rows, off, tau_d, dxmax, n_f = _row_state(3)
    A, B, bound = _reference_rows(parts, lim, off, tau_d, dxmax, n_f)
    n_seg, width = A.shape
    m1 = lim.matrix.shape[0] + 1
    speed = (np.arange(width) % m1) == m1 - 1
    start = np.where(speed[None, :], bound * 0.9, np.maximum(bound - 0.5, 0.0))
    rng = np.random.default_rng(5)
    need = np.where(rng.random((n_seg, width)) < 0.3, rng.uniform(0.0, 30.0, (n_seg, width)), 0.0)
    k, r, found = _shuffled_entries(need, rng)
    ends = []
    for kernel in (reachability.apply_needs, _apply_needs_loop):
        SA, SB, SG, slot, n_rows, tightened, dirty = _empty_lp(n_seg, width)
        args = (parts, rows, off, tau_d, dxmax, n_f, 0.5, 0.9, SA, SB, SG, slot, n_rows)
        added, lowered = kernel(found, k.size, *args, tightened, dirty)
        # Every flagged row joined, in the order given, at the solver's margin.
        assert (added, lowered) == (k.size, 0)
        np.testing.assert_array_equal(dirty, (need > 0.0).any(axis=1))
        np.testing.assert_array_equal(n_rows, (need > 0.0).sum(axis=1))
        place = slot[k, r].astype(int) - 1
        # A segment's joining rows take its places in the order given.
        for seg in range(n_seg):
            np.testing.assert_array_equal(place[k == seg], np.arange(np.sum(k == seg)))
        np.testing.assert_allclose(SA[k, place], A[k, r], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(SB[k, place], B[k, r], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(SG[k, place], start[k, r], rtol=1e-12, atol=1e-9)
        # Flagged again: tightened to keep the need, a little more the second time.
        joined = SG.copy()
        assert kernel(found, k.size, *args, tightened, dirty) == (0, k.size)
        first = np.maximum(np.minimum(joined[k, place], bound[k, r] - need[k, r]), 0.0)
        np.testing.assert_allclose(SG[k, place], first, rtol=1e-12, atol=1e-9)
        assert kernel(found, k.size, *args, tightened, dirty) == (0, k.size)
        second = np.maximum(np.minimum(first, bound[k, r] - 1.05 * need[k, r]), 0.0)
        np.testing.assert_allclose(SG[k, place], second, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(tightened[k, place], 2)
        # Never loosened; where above zero, the row keeps at least the needed slack.
        assert np.all(SG[k, place] <= joined[k, place]) and np.all(SG[k, place] >= 0.0)
        kept = SG[k, place] > 0.0
        assert np.all((bound[k, r] - SG[k, place])[kept] >= need[k, r][kept] - 1e-9)
        ends.append((SA, SB, SG, slot, n_rows, tightened, dirty))
    # The array form and the entry-by-entry loop leave the same LP, bit for bit.
    for got, want in zip(*ends, strict=True):
        np.testing.assert_array_equal(got, want)


def test_a_call_mixing_joins_and_tightenings_matches_the_loop():
    """Rows already in the LP and rows joining it in one call: the joining rows take the places
    after the segment's rows (``n_rows``), the others are tightened, bit for bit as the
    entry-by-entry loop does."""
    parts, lim, rows, off, tau_d, dxmax, n_f = _row_state(4)
    n_seg, width = _reference_rows(parts, lim, off, tau_d, dxmax, n_f)[0].shape
    rng = np.random.default_rng(11)
    need = np.where(rng.random((n_seg, width)) < 0.4, rng.uniform(0.0, 30.0, (n_seg, width)), 0.0)
    k, r, found = _shuffled_entries(need, rng)
    first = found[:, : k.size // 2].copy()  # these join first; the call after mixes
    ends = []
    for kernel in (reachability.apply_needs, _apply_needs_loop):
        SA, SB, SG, slot, n_rows, tightened, dirty = _empty_lp(n_seg, width)
        args = (parts, rows, off, tau_d, dxmax, n_f, 0.5, 0.9, SA, SB, SG, slot, n_rows)
        assert kernel(first, first.shape[1], *args, tightened, dirty) == (first.shape[1], 0)
        before = n_rows.copy()
        joining = k.size - first.shape[1]
        assert kernel(found, k.size, *args, tightened, dirty) == (joining, first.shape[1])
        late = k[first.shape[1] :]
        np.testing.assert_array_equal(n_rows - before, np.bincount(late, minlength=n_seg))
        place = slot[late, r[first.shape[1] :]].astype(int) - 1
        for seg in range(n_seg):  # after the rows already there, in the order given
            got = place[late == seg]
            np.testing.assert_array_equal(got, before[seg] + np.arange(got.size))
        ends.append((SA, SB, SG, slot, n_rows, tightened, dirty))
    for got, want in zip(*ends, strict=True):
        np.testing.assert_array_equal(got, want)


def test_a_row_named_twice_in_one_call_is_refused():
    parts, lim, rows, off, tau_d, dxmax, n_f = _row_state(3)
    n_seg, width = _reference_rows(parts, lim, off, tau_d, dxmax, n_f)[0].shape
    found = np.array([[1.0, 0.0, 1.0], [2.0, 3.0, 2.0], [5.0, 5.0, 7.0]])
    SA, SB, SG, slot, n_rows, tightened, dirty = _empty_lp(n_seg, width)
    args = (parts, rows, off, tau_d, dxmax, n_f, 0.5, 0.9, SA, SB, SG, slot, n_rows)
    with pytest.raises(ValueError, match="segment 1, row 2"):
        reachability.apply_needs(found, 3, *args, tightened, dirty)
    assert not slot.any() and not n_rows.any() and not dirty.any()  # nothing changed


def test_limit_row_is_the_dense_product():
    parts, lim, rows, *_ = _row_state(8)
    w = parts
    want = (w[0] @ lim.matrix.T, w[1] @ lim.matrix.T, lim.bound - w[2] @ lim.matrix.T)
    for p in (0, 5, len(parts[0]) - 1):
        for r in range(lim.matrix.shape[0]):
            got = reachability.limit_row.py_func(parts, rows, p, r)
            np.testing.assert_allclose(got, [v[p, r] for v in want], rtol=1e-13, atol=1e-12)


def test_controllable_sets_are_the_largest_admissible_speeds():
    """Each set's upper end admits a u reaching the next set, and a little more does not
    (unless it is the speed bound itself): the Newton steps land on the largest root."""
    SA, SB, SG, xmax, delta = _problem(0.8)
    hi = np.zeros(xmax.size)
    assert reachability.controllable_sets(SA, SB, SG, xmax, delta, hi) == -1
    for i in range(delta.size):
        lo, up = reachability.segment_u_interval(SA, SB, SG, xmax, delta, i, hi[i], 0.0, hi[i + 1])
        assert lo <= up + 1e-9 * (1.0 + abs(up))
        if hi[i] < min(xmax[i], reachability.X_CAP) * (1.0 - 1e-9):
            more = hi[i] * (1.0 + 1e-6) + 1e-9
            lo, up = reachability.segment_u_interval(
                SA, SB, SG, xmax, delta, i, more, 0.0, hi[i + 1]
            )
            assert lo > up


def test_reused_sets_and_the_dense_check_match_their_twins():
    SA, SB, SG, xmax, delta = _problem(0.7)
    n_rows = np.full(delta.size, SA.shape[1], np.int64)
    prev = np.zeros(xmax.size)
    reachability.controllable_sets(SA, SB, SG, xmax, delta, prev)
    tighter = SG.copy()
    tighter[5:9] *= 0.8
    dirty = np.zeros(delta.size, np.bool_)
    dirty[5:9] = True
    fresh = np.zeros_like(prev)
    reachability.controllable_sets(SA, SB, tighter, xmax, delta, fresh)
    for kernel in (
        reachability.controllable_sets_reuse,
        python_twin(reachability.controllable_sets_reuse),
    ):
        out = np.zeros_like(prev)
        assert kernel(SA, SB, tighter, n_rows, xmax, delta, prev, prev, dirty, out) == -1
        np.testing.assert_allclose(out, fresh, rtol=1e-12, atol=1e-12)
    parts, lim, rows, off, tau_d, dxmax, n_f = _row_state(4)
    n_seg = off.size // n_f
    rng = np.random.default_rng(2)
    x = np.r_[0.0, rng.uniform(0.5, 3.0, n_seg - 1), 0.0]
    u = np.diff(x) / 0.4
    results = []
    for kernel in (reachability.dense_check, reachability.dense_check.py_func):
        bad = np.zeros(n_seg, np.int64)
        slack = np.zeros(n_seg)
        found = np.zeros((3, off.size * (lim.matrix.shape[0] + 1)))
        total, lowest, n_found = kernel(
            parts, rows, off, tau_d, np.full(off.size, 0.25), dxmax, x, u, n_f, 0.02, 1e-4,
            np.ones(n_seg, np.bool_),
            bad, slack, found,
        )  # fmt: skip
        results.append((total, lowest, found[:, :n_found], bad, slack))
    (t0, l0, f0, b0, s0), (t1, l1, f1, b1, s1) = results
    assert t0 == t1 and t0 > 0 and b0.sum() == t0
    np.testing.assert_allclose([l0, *s0], [l1, *s1], rtol=1e-12)
    np.testing.assert_allclose(f0, f1, rtol=1e-12)


def _one_row_slack(profile_of_q, kinks=()):
    """A one-segment dense problem at rest (u = x = 0) whose static load moves along the
    samples so that the limit row r's slack is ``static − profile_of_q(q)`` (N), with kinks of
    the limits at ``kinks`` (in samples, sample q at q); its check's entries for row r as
    {sample: need}, and row r's slack at the samples."""
    from planner.speed.profile import _sparse_rows, bend_shares, force_coefficients

    n_f = 9
    lim = force_limits(SEED)
    arc = ArcPath((0.0, 0.0), 1.5, 0.0, 3.0)
    heading = make_heading(arc, 0.0, 0.0, "tangent", 0.0)
    static = force_coefficients(arc, heading, SEED, np.zeros(1)).c[0]  # (6,), standing still
    F = lim.matrix
    slack0 = lim.bound - F @ static
    r = int(np.argmin(slack0))
    e = F[r] / (F[r] @ F[r])  # raises row r's load by 1 N per unit, the least change overall
    q = np.arange(n_f, dtype=float)
    c = static[None, :] + profile_of_q(q)[:, None] * e[None, :]
    zero = np.zeros((n_f, 6))
    parts = (zero, zero, c)
    m1 = F.shape[0] + 1
    found = np.zeros((3, n_f * m1))
    bend = bend_shares(q, n_f, tuple(kinks))
    _, _, n_found = reachability.dense_check(
        parts, _sparse_rows(lim), np.zeros(n_f), np.ones(n_f), bend, np.full(n_f, 1e4),
        np.zeros(2), np.zeros(1), n_f, 0.02, 1e-4, np.ones(1, np.bool_), np.zeros(1, np.int64),
        np.zeros(1), found,
    )  # fmt: skip
    mine = {int(f[1]) // m1: f[2] for f in found[:, :n_found].T if int(f[1]) % m1 == r}
    return mine, slack0[r] - profile_of_q(q)


def test_a_steeply_but_evenly_falling_slack_keeps_only_the_margin():
    # A slack falling linearly cannot dip below its samples between them: no sample is asked
    # for more than the margin, however steep the fall (half the change was asked before).
    _, slack = _one_row_slack(lambda q: 0.0 * q)
    drop = (slack[0] - 0.5) / 8.0  # down to 0.5 N at the last sample: 0.5 N + steps of drop
    found, slack = _one_row_slack(lambda q: drop * q)
    assert drop > 1.0 and slack.min() == pytest.approx(0.5)
    assert found == {}


def test_a_slack_dipping_between_samples_is_flagged():
    # Convex in s, lowest (-0.01 N) halfway between samples 3 and 4: both samples keep
    # 0.49 N, above the margin, yet the check asks them for more than the dip.
    _, slack = _one_row_slack(lambda q: 0.0 * q)
    bend = 2.0
    found, slack = _one_row_slack(lambda q: slack[0] + 0.01 - bend * (q - 3.5) ** 2)
    assert slack[3] == pytest.approx(bend / 4 - 0.01) and slack[3] > 0.02
    assert {3, 4} <= set(found) and min(found[3], found[4]) > slack[3]


def test_a_slack_kinked_between_samples_is_flagged_wherever_it_dips():
    # A V-shaped slack (its slope jumps where a yaw blend meets the middle law) whose tip,
    # 1 mN below the margin, lies anywhere between two samples, inside the segment or in its
    # first or last interval: the check must flag a sample beside it. A quarter of the second
    # difference (the smooth rule) let the tip midway between two inner samples pass.
    margin = 0.02
    _, flat = _one_row_slack(lambda q: 0.0 * q)
    rng = np.random.default_rng(5)
    for interval in (0, 1, 3, 6, 7):
        for theta in (0.05, 0.3, 0.5, 0.7, 0.95):
            tip = interval + theta
            left, right = rng.uniform(0.2, 3.0, 2)  # N per sample either side of the tip

            def vee(q, tip=tip, left=left, right=right):
                return np.where(q < tip, left * (tip - q), right * (q - tip)) + margin - 1e-3

            found, slack = _one_row_slack(lambda q, v=vee: flat[0] - v(q), kinks=(tip,))
            np.testing.assert_allclose(slack, vee(np.arange(9.0)), atol=1e-9)
            assert {interval, interval + 1} & set(found), (interval, theta)


def test_bend_shares_mark_both_samples_of_a_kinked_interval():
    from planner.speed.profile import BEND_SHARE_KINK, BEND_SHARE_KINK_AT_END, bend_shares

    n_f = 9
    s_dense = np.concatenate([np.linspace(0.0, 1.0, n_f), np.linspace(1.0, 2.0, n_f)])
    share = bend_shares(s_dense, n_f, (0.45, 1.0))
    expected = np.full(2 * n_f, 0.25)
    expected[[3, 4]] = BEND_SHARE_KINK  # 0.45 lies between samples 3 and 4 of segment 0
    # 1.0 is the grid point the two segments share: both end intervals hold it.
    expected[[n_f - 2, n_f - 1, n_f, n_f + 1]] = BEND_SHARE_KINK_AT_END
    np.testing.assert_array_equal(share, expected)


@given(
    st.one_of(st.floats(allow_nan=True), st.integers(-3, 3)),
    st.one_of(st.floats(allow_nan=True), st.integers(-3, 3)),
)
def test_smaller_and_larger_are_the_builtin_min_and_max(a, b):
    """The kernels' ``smaller``/``larger`` (planner.kernels) against Python's min/max, compiled
    and not: the same object for NaN and signed zeros too (min/max keep the first argument
    unless the second is strictly smaller/larger)."""
    from planner.kernels import larger, smaller

    same = (float(a), float(b)) if isinstance(a, float) or isinstance(b, float) else (a, b)
    for got, want in ((smaller, min), (larger, max)):
        expected = want(*same)
        for value in (got(*same), got.py_func(*same)):
            assert repr(float(value)) == repr(float(expected))
