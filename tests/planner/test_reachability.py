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


def test_tighten_rows_keeps_the_needed_slack_and_matches_its_twin():
    rng = np.random.default_rng(9)
    SG = rng.uniform(0.0, 50.0, (6, 10))
    dG = SG + rng.uniform(0.0, 5.0, SG.shape)
    short = np.where(rng.random(SG.shape) < 0.4, rng.uniform(0.0, 60.0, SG.shape), 0.0)
    factor = 1.5
    need = short * factor
    expected = np.where(need > 0.0, np.maximum(np.minimum(SG, dG - need), 0.0), SG)
    for kernel in (reachability.tighten_rows, reachability.tighten_rows.py_func):
        out = SG.copy()
        kernel(out, dG, short, factor)
        np.testing.assert_array_equal(out, expected)
        # Never loosened; where flagged, the row keeps the needed slack to its sample's bound.
        assert np.all(out <= SG) and np.all(out >= 0.0)
        flagged = need > 0.0
        assert np.all((dG - out)[flagged & (out > 0.0)] >= need[flagged & (out > 0.0)] - 1e-12)
