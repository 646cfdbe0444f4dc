"""Limits against the quasi-static closed forms of DESIGN §2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import Vehicle, inverse_dynamics
from dynamics.limits import (
    force_limits,
    max_acceleration,
    max_acceleration_any_direction,
    max_speed_on_curvature,
    top_speed_mps,
    wheel_rim_speed_coefficients,
)

G = 9.81


def _rollover_only(v: Vehicle):
    return force_limits(v, traction=False, motor=False)


def test_tip_over_towards_vertex_and_edge() -> None:
    v = Vehicle(f_safe_n=0.0)
    lim = _rollover_only(v)
    # a = g r / h towards a vertex, twice that towards an edge (r the inradius).
    vertex = G * v.inradius_m / v.com_height_m
    assert vertex == pytest.approx(18.12, abs=0.005)
    assert max_acceleration(v, 0.0, lim) == pytest.approx(vertex, rel=1e-9)
    assert max_acceleration(v, math.pi, lim) == pytest.approx(2 * vertex, rel=1e-9)
    assert 2 * vertex == pytest.approx(36.25, abs=0.005)
    # At that acceleration eq. (1) puts wheel A's floor force at zero.
    w = inverse_dynamics(v, 0.0, 0.0, (vertex, 0.0, 0.0))
    assert w.vertical[0] == pytest.approx(0.0, abs=1e-9)


def test_seed_literal_tip_over() -> None:
    v = Vehicle(seed_literal=True, f_safe_n=0.0)
    assert max_acceleration(v, 0.0, _rollover_only(v)) == pytest.approx(11.33, abs=0.01)


@pytest.mark.parametrize(("mu", "expected"), [(0.8, 3.84), (0.5, 2.43)])
def test_friction_limited_worst_direction(mu: float, expected: float) -> None:
    v = Vehicle(mu=mu)
    a, direction = max_acceleration_any_direction(v, force_limits(v, rollover=False, motor=False))
    assert a == pytest.approx(expected, abs=0.005)
    # At the limit some wheel uses exactly μ F_z.
    c, s = math.cos(direction), math.sin(direction)
    w = inverse_dynamics(v, 0.0, 0.0, (a * c, a * s, 0.0))
    assert np.max(np.abs(w.drive) / (mu * w.vertical)) == pytest.approx(1.0, rel=1e-6)


def test_margins_sign() -> None:
    v = Vehicle()
    lim = force_limits(v)
    w = inverse_dynamics(v, 0.0, 0.0, (0.0, 0.0, 0.0))
    assert np.all(lim.margins(w.drive, w.vertical) > 0.0)
    w = inverse_dynamics(v, 0.0, 0.0, (25.0, 0.0, 0.0))
    m = lim.margins(w.drive, w.vertical)
    assert m[lim.names.index("rollover:A")] < 0.0


def test_rim_speed_of_pure_rotation_and_translation() -> None:
    v = Vehicle()
    coef = wheel_rim_speed_coefficients(v, [0.0], [[0.0, 0.0]], [1.0])
    np.testing.assert_allclose(coef, v.circumradius_m, rtol=1e-12)
    coef = wheel_rim_speed_coefficients(v, [0.0], [[0.0, 1.0]], [0.0])
    np.testing.assert_allclose(coef[0], [1.0, -0.5, -0.5], atol=1e-12)


def test_curvature_speed_limit() -> None:
    v = Vehicle()
    a, _ = max_acceleration_any_direction(v)
    kappa = np.array([0.0, 0.5, 2.0])
    speed = max_speed_on_curvature(v, kappa)
    assert speed[0] == pytest.approx(v.wheel_speed_max_mps)
    np.testing.assert_allclose(speed[1:], np.minimum(np.sqrt(a / kappa[1:]), 3.0), rtol=1e-12)
    with pytest.raises(ValueError, match="curvature"):
        max_speed_on_curvature(v, [math.nan])


def test_top_speed_is_the_rim_speed_capped_by_the_operating_limit() -> None:
    from dataclasses import replace

    from dynamics.payload import OperatingLimits

    seed = Vehicle()
    # Some wheel's drive direction can be aligned with the motion: v_wheel_max itself.
    assert top_speed_mps(seed) == seed.wheel_speed_max_mps
    slow = replace(seed, operating=OperatingLimits(max_speed_mps=0.5))
    assert top_speed_mps(slow) == 0.5
    fast_cap = replace(seed, operating=OperatingLimits(max_speed_mps=10.0))
    assert top_speed_mps(fast_cap) == seed.wheel_speed_max_mps
