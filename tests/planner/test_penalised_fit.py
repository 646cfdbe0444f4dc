"""planner.path.penalised_fit: the smoothing spline against closed forms and FITPACK's criterion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline, splev

from planner.path.penalised_fit import RESIDUAL_RTOL, _jump_stencils, penalised_fit


def _residual(tck: tuple, data: np.ndarray, u: np.ndarray, w: np.ndarray) -> float:
    r = np.column_stack(splev(u, tck)) - data
    return float(np.sum(w[1:-1] ** 2 * np.sum(r * r, axis=1)[1:-1]))


def _noisy_corner(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    data = np.column_stack([s, np.maximum(s - 0.5, 0.0)]) * 20.0 + rng.normal(0, 0.03, (n, 2))
    return data, s, np.full(n, 1.0 / 0.03)


@pytest.mark.parametrize("k", [3, 5])
def test_a_polynomial_curve_is_reproduced_for_any_smoothing(k):
    # a polynomial of degree k has no jumps and no residual: the optimum at every λ
    u = np.sort(np.r_[0.0, np.random.default_rng(0).uniform(0, 1, 40), 1.0])
    data = np.column_stack([3 * u**k - u, 2 * u**2 + 0.5 * u**3])
    for smoothing in (1e-6, 1.0, 1e6):
        tck = penalised_fit(data, u, np.ones(len(u)), k, smoothing)
        fine = np.linspace(0, 1, 500)
        exact = np.column_stack([3 * fine**k - fine, 2 * fine**2 + 0.5 * fine**3])
        # to the digits the normal equations keep at the widest λ (conditioning ~1e7)
        assert np.allclose(np.column_stack(splev(fine, tck)), exact, atol=1e-7)


@given(st.integers(12, 300), st.floats(0.01, 0.9), st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_residual_meets_the_smoothing_and_the_ends_are_the_poses(n, level, seed):
    data, u, w = _noisy_corner(n, seed)
    poly = np.column_stack(splev(u, penalised_fit(data, u, w, 5, math.inf)))
    f_max = float(np.sum(w[1:-1] ** 2 * np.sum((poly - data) ** 2, axis=1)[1:-1]))
    target = level * min(n, f_max)  # reachable: between the interpolant and the polynomial
    tck = penalised_fit(data, u, w, 5, target)
    assert _residual(tck, data, u, w) == pytest.approx(target, rel=RESIDUAL_RTOL)
    # the end coefficients are the poses themselves; the curve's ends equal them to rounding
    coef = np.column_stack(tck[1])
    assert np.array_equal(coef[[0, -1]], data[[0, -1]])
    ends = np.column_stack(splev([0.0, 1.0], tck))
    np.testing.assert_allclose(ends, data[[0, -1]], rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("k", [3, 5])
def test_jump_stencils_are_the_kth_derivative_jumps(k):
    rng = np.random.default_rng(3)
    u = np.r_[0.0, np.sort(rng.uniform(0, 1, 25)), 1.0]
    t = np.r_[np.zeros(k), u, np.ones(k)]
    n = len(t) - k - 1
    c = rng.normal(size=n)
    dk = BSpline(t, c, k).derivative(k)
    mid = 0.5 * (u[:-1] + u[1:])  # one point inside each span: the k-th derivative is constant
    truth = np.diff(dk(mid))
    jumps = _jump_stencils(t, k, n)
    ours = np.array([jumps[i] @ c[i : i + k + 2] for i in range(len(jumps))])
    assert np.allclose(ours, truth, rtol=1e-9, atol=1e-9 * np.abs(truth).max())


def test_smoother_than_fitpack_at_its_own_residual():
    # FITPACK's knots are a subset of these (it places them at data parameters), so at the
    # residual FITPACK reached the penalised optimum's criterion can be no larger
    from scipy.interpolate import splprep

    data, u, w = _noisy_corner(200, 1)
    fp, _ = splprep([data[:, 0], data[:, 1]], u=u, w=w, k=5, s=float(len(u)))
    f_fp = _residual(fp, data, u, w)

    def criterion(tck):
        t, c, k = tck
        dk = BSpline(t, np.column_stack(c)[: len(t) - k - 1], k).derivative(k)
        knots = np.unique(t)
        return float(np.sum(np.diff(dk(0.5 * (knots[:-1] + knots[1:])), axis=0) ** 2))

    ours = penalised_fit(data, u, w, 5, f_fp * (1 - RESIDUAL_RTOL))  # no more residual than it
    assert _residual(ours, data, u, w) <= f_fp * (1 + 1e-9)
    assert criterion(ours) <= criterion(fp) * (1 + 1e-6)
    assert math.isfinite(criterion(ours))
