"""The worst-direction search's batched sweep gives max_acceleration's values exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import Vehicle
from dynamics.limits import (
    _max_acceleration_sweep,
    force_limits,
    max_acceleration,
    max_acceleration_any_direction,
)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"mu": 0.05}, {"motor_force_max_n": 1.0}, {"body_height_m": 1.5}, {"f_safe_n": 1e6}],
)
def test_sweep_equals_one_direction_at_a_time(kwargs):
    v = Vehicle(**kwargs)
    angles = np.linspace(0.0, 2.0 * math.pi, 361)
    for lim in (force_limits(v), force_limits(v, rollover=False, motor=False)):
        expect = np.array([max_acceleration(v, a, lim) for a in angles])
        np.testing.assert_array_equal(_max_acceleration_sweep(v, angles, lim), expect)


def test_worst_direction_is_no_better_than_any_direction():
    v = Vehicle()
    a_min, direction = max_acceleration_any_direction(v)
    probe = np.random.default_rng(1).uniform(0.0, 2.0 * math.pi, 50)
    assert all(max_acceleration(v, a) >= a_min - 1e-12 for a in probe)
    assert max_acceleration(v, direction) == pytest.approx(a_min, abs=1e-12)
