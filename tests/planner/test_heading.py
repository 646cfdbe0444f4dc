"""Heading.evaluate: the middle law itself beyond the end blends, the blends' quintic closed form
inside them, and the same values point by point as for the whole array."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.path.analytic_paths import ArcPath
from planner.path.heading import heading_options


@settings(max_examples=25, deadline=None)
@given(
    st.floats(3.0, 60.0),
    st.floats(-3.0, 3.0),
    st.floats(-3.0, 3.0),
    st.integers(2, 400),
    st.integers(0, 10_000),
)
def test_blends_only_near_the_ends_and_pointwise_as_in_the_array(length, yaw0, yaw1, n, seed):
    arc = ArcPath((0.0, 0.0), 20.0, 0.3, length)
    rng = np.random.default_rng(seed)
    s = np.r_[np.linspace(0.0, arc.length_m, n), rng.uniform(0.0, arc.length_m, 20)]
    for h in heading_options(arc, yaw0, yaw1):
        q, dq, ddq = h.evaluate(arc, s)
        mq, mdq, mddq = h.middle(arc, s)
        ell = h.blend_m
        inner = (s >= ell) & (arc.length_m - s >= ell)
        for got, want in ((q, mq), (dq, mdq), (ddq, mddq)):
            np.testing.assert_array_equal(got[inner], want[inner])
        # the start blend: q = middle + gap (1 - w(z)), w the quintic smoothstep, z = s / ell
        z = s / ell
        start = (z < 1.0) & (arc.length_m - s >= ell)
        gap = h.start_yaw_rad - h.middle_ends[0]
        w = z**3 * (10.0 - 15.0 * z + 6.0 * z * z)
        np.testing.assert_allclose(q[start], mq[start] + gap * (1.0 - w[start]), atol=1e-12)
        one = [h.evaluate(arc, s[i : i + 1]) for i in range(0, s.size, max(s.size // 7, 1))]
        for i, parts in zip(range(0, s.size, max(s.size // 7, 1)), one, strict=True):
            assert [float(p[0]) for p in parts] == [float(q[i]), float(dq[i]), float(ddq[i])]
