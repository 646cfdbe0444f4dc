"""PathSpline.differentials (the compiled pass of planner.path.differentials): the closed form
of a cubic curve, the chain rule on scipy's own B-spline derivatives, and the Frenet invariants
on fitted quintics, at sorted and unsorted arc lengths."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline

from planner.path.splines import make_path_spline
from tests.random_paths import turning_spline

BOX = shapely.box(-1000.0, -1000.0, 1000.0, 1000.0)


def _fitted(seed: int):
    return turning_spline(seed, 30, BOX)


def _chain_rule(spline, s: np.ndarray) -> dict[str, np.ndarray]:
    """The arc-length differentials from scipy's parameter derivatives of r(u), in numpy."""
    u, _ = spline._u(s)
    t, c, k = spline.tck
    n = len(t) - k - 1
    curve = BSpline(np.asarray(t, float), np.column_stack([c[0][:n], c[1][:n]]), k)
    r1, r2, r3 = (curve.derivative(o)(u) for o in (1, 2, 3))
    sig = np.hypot(r1[:, 0], r1[:, 1])[:, None]
    dot12 = np.sum(r1 * r2, axis=1)[:, None]
    g, g1 = 1.0 / sig, -dot12 / sig**3
    g2 = -(np.sum(r2 * r2, axis=1) + np.sum(r1 * r3, axis=1))[:, None] / sig**3
    g2 = g2 + 3.0 * dot12**2 / sig**5
    d1 = g * r1
    d2 = g * g1 * r1 + g * g * r2
    d3 = g * ((g1 * g1 + g * g2) * r1 + 3.0 * g * g1 * r2 + g * g * r3)
    cross = lambda a, b: a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]  # noqa: E731
    return {"d1": d1, "d2": d2, "d3": d3, "k": cross(d1, d2), "dk": cross(d1, d3)}


@pytest.mark.parametrize("scale", [(1.0, 1.0), (40.0, 3.0), (5.0, -20.0)])
def test_cubic_curve_matches_its_closed_form(scale):
    # r(u) = (a u, b u³) as one cubic Bézier span: y = b (x/a)³, so κ = y'' / (1 + y'²)^(3/2)
    # and dκ/ds = (dκ/dx) / sqrt(1 + y'²).
    a, b = scale
    t = np.r_[np.zeros(4), np.ones(4)]
    spline = make_path_spline((t, [a * np.array([0.0, 1 / 3, 2 / 3, 1.0]), [0, 0, 0, b]], 3))
    s = np.linspace(0.0, spline.length_m, 301)
    got = spline.differentials(s)
    x = spline.position(s)[:, 0]
    y1, y2, y3 = 3 * b * x**2 / a**3, 6 * b * x / a**3, 6 * b / a**3
    w = 1.0 + y1**2
    kappa = y2 / w**1.5
    dk_dx = y3 / w**1.5 - 3.0 * y1 * y2**2 / w**2.5
    tangent = np.column_stack([np.ones_like(x), y1]) / np.sqrt(w)[:, None]
    np.testing.assert_allclose(got["d1"], tangent, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["k"], kappa, rtol=1e-7, atol=1e-9 * abs(b) / a**2)
    np.testing.assert_allclose(got["dk"], dk_dx / np.sqrt(w), rtol=1e-6, atol=1e-8 * abs(b) / a**3)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 600), st.booleans())
def test_equal_to_the_chain_rule_on_scipy_derivatives(seed, n, shuffled):
    spline = _fitted(seed)
    rng = np.random.default_rng(seed)
    s = np.r_[0.0, np.sort(rng.uniform(0.0, spline.length_m, n)), spline.length_m]
    if shuffled:  # the span search starts from the previous point's either way
        s = rng.permutation(s)
    got, want = spline.differentials(s), _chain_rule(spline, s)
    for key, value in want.items():
        scale = np.max(np.abs(value)) + 1e-300
        np.testing.assert_allclose(got[key], value, rtol=1e-12, atol=1e-13 * scale, err_msg=key)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000))
def test_frenet_invariants_on_fitted_quintics(seed):
    spline = _fitted(seed)
    s = spline.sample_s(0.05)
    d = spline.differentials(s)
    normal = np.column_stack([-d["d1"][:, 1], d["d1"][:, 0]])
    np.testing.assert_allclose(np.hypot(d["d1"][:, 0], d["d1"][:, 1]), 1.0, atol=1e-9)
    np.testing.assert_allclose(d["d2"], d["k"][:, None] * normal, atol=1e-9)
    # d/ds (κ n) = κ' n − κ² t: the third derivative's components along n and t
    along_n = np.sum(d["d3"] * normal, axis=1)
    along_t = np.sum(d["d3"] * d["d1"], axis=1)
    np.testing.assert_allclose(along_n, d["dk"], atol=1e-9)
    np.testing.assert_allclose(along_t, -(d["k"] ** 2), atol=1e-9)
    # κ is the rate of the tangent's angle: its finite difference over the samples
    angle = np.unwrap(np.arctan2(d["d1"][:, 1], d["d1"][:, 0]))
    mid = 0.5 * (d["k"][1:] + d["k"][:-1])
    assert np.all(np.abs(np.diff(angle) / np.diff(s) - mid) <= 1e-3 * (1.0 + np.abs(mid)))
