"""The exact world: burden spring, traction saturation, motor limit, conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics import Burden, Plant, Vehicle, open_loop, realized_motion
from dynamics.jit import python_twin
from dynamics.plant import (
    N_AUX,
    N_STATE,
    S_BVX,
    S_BX,
    S_BY,
    S_VX,
    plant_derivative_kernel,
)

G = 9.81


def _wheel_point(v: Vehicle, state: np.ndarray, wheel: int) -> np.ndarray:
    c, s = math.cos(state[2]), math.sin(state[2])
    d = v.contact_points_body[wheel]
    return state[:2] + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])


@pytest.mark.parametrize("wheel", [0, 1, 2])
def test_burden_starts_at_rest_outside_its_wheel(wheel: int) -> None:
    v = Vehicle()
    plant = Plant(v, Burden(wheel=wheel, rest_length_m=1.3))
    state = plant.initial_state((2.0, -1.0, 0.7), (0.5, 0.0, 0.1))
    offset = state[S_BX : S_BY + 1] - _wheel_point(v, state, wheel)
    ang = 0.7 + 2.0 * math.pi / 3.0 * wheel
    np.testing.assert_allclose(offset, 1.3 * np.array([math.cos(ang), math.sin(ang)]), atol=1e-12)
    np.testing.assert_allclose(state[S_BVX:], 0.0)
    d = plant.derivative(state, (0.0, 0.0, 0.0))
    assert d.spring_force_n == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("stretch_m", [0.2, -0.3])
def test_spring_along_e_a_closed_form(stretch_m: float) -> None:
    """Stretched (or compressed) along e_A: vehicle pulled (pushed) along e_A, no yaw; the floor
    forces are those of accelerating towards A at k δ / m."""
    v = Vehicle(mu=None)
    burden = Burden(stiffness_npm=1000.0, drag_nspm=0.0)
    plant = Plant(v, burden)
    state = plant.initial_state((0.0, 0.0, 0.0))
    state[S_BX] += stretch_m
    d = plant.derivative(state, (0.0, 0.0, 0.0))
    force = 1000.0 * stretch_m
    assert d.spring_force_n == pytest.approx(force)
    m, h, r = v.total_mass_kg, v.com_height_m, v.circumradius_m
    np.testing.assert_allclose(d.state_dot[3:6], [force / m, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(d.state_dot[8:10], [-force / 15.0, 0.0], atol=1e-12)
    a = force / m
    cos_e = np.cos(np.array([0.0, 2.0, 4.0]) * math.pi / 3.0)
    np.testing.assert_allclose(d.vertical, (m / 3) * (G - (2 * h / r) * a * cos_e), rtol=1e-12)


def test_traction_saturation_closed_form() -> None:
    """B and C pushing towards A beyond μ F_z: both slip, |F_f| = μ F_z, and
    a = μ g / (√3 − μ h / R) from F_f = (1/√3) m a = μ (m/3)(g + (h/R) a)."""
    mu = 0.5
    v = Vehicle(mu=mu)
    plant = Plant(v, None)
    d = plant.derivative(plant.initial_state((0.0, 0.0, 0.0)), (0.0, -1000.0, 1000.0))
    h, r, m = v.com_height_m, v.circumradius_m, v.total_mass_kg
    a = mu * G / (math.sqrt(3.0) - mu * h / r)
    np.testing.assert_allclose(d.state_dot[3:6], [a, 0.0, 0.0], rtol=1e-9, atol=1e-9)
    assert d.slipping.tolist() == [False, True, True]
    np.testing.assert_allclose(np.abs(d.drive[1:]), mu * d.vertical[1:], rtol=1e-9)
    np.testing.assert_allclose(d.vertical[1:], (m / 3) * (G + h / r * a), rtol=1e-9)


def test_no_slip_below_the_limit_is_eq2() -> None:
    v = Vehicle(mu=0.8, payload_offset_m=(0.1, -0.05))
    plant = Plant(v, None)
    state = plant.initial_state((1.0, 2.0, 0.3), (0.2, -0.1, 0.4))
    command = np.array([120.0, -80.0, 40.0])
    d = plant.derivative(state, command)
    r = realized_motion(v, 0.3, 0.4, command)
    assert not d.slipping.any()
    np.testing.assert_allclose(d.drive, command)
    np.testing.assert_allclose(d.state_dot[3:6], r.accel, rtol=1e-13)
    np.testing.assert_allclose(d.vertical, r.vertical, rtol=1e-13)
    np.testing.assert_allclose(d.state_dot[0:3], [0.2, -0.1, 0.4])


@settings(max_examples=60, deadline=None)
@given(
    q3=st.floats(-4, 4),
    twist=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2)),
    command=st.tuples(*(st.floats(-1500, 1500),) * 3),
    offset=st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)),
    burden_v=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    mu=st.floats(0.2, 1.0),
    wheel=st.integers(0, 2),
)
def test_newton_and_traction_hold_for_any_state(q3, twist, command, offset, burden_v, mu, wheel):
    """Whatever the state: the friction never exceeds μ F_z; unsaturated wheels exert the
    (motor-clipped) command; vehicle and burden together accelerate by the floor forces only
    (drive along f_i and drag), and the yaw follows the moments of drive and spring forces."""
    v = Vehicle(mu=mu)
    plant = Plant(v, Burden(wheel=wheel))
    s = plant.initial_state((0.5, -0.3, q3), twist)
    s[S_BX : S_BY + 1] += offset
    s[S_BVX:] = burden_v
    d = plant.derivative(s, command)
    assert np.all(np.abs(d.drive) <= mu * np.maximum(d.vertical, 0.0) * (1 + 1e-9) + 1e-9)
    clipped = np.clip(command, -v.motor_force_max_n, v.motor_force_max_n)
    free = ~d.slipping
    np.testing.assert_allclose(d.drive[free], clipped[free], rtol=1e-9, atol=1e-6)
    ang = q3 + np.array([0.0, 2.0, 4.0]) * math.pi / 3.0
    f = np.column_stack([-np.sin(ang), np.cos(ang)])
    floor = d.drive @ f - 5.0 * np.asarray(burden_v)
    total = v.total_mass_kg * d.state_dot[3:5] + 15.0 * d.state_dot[8:10]
    np.testing.assert_allclose(total, floor, rtol=1e-9, atol=1e-7 * (1 + np.abs(floor).max()))
    # Yaw: moments about S of the drive forces and of the spring's pull at the wheel.
    spring_on_vehicle = -15.0 * d.state_dot[8:10] - 5.0 * np.asarray(burden_v)
    arms = np.array([_wheel_point(v, s, i) - s[:2] for i in range(3)])
    forces = d.drive[:, None] * f
    forces[wheel] += spring_on_vehicle
    moment = np.sum(arms[:, 0] * forces[:, 1] - arms[:, 1] * forces[:, 0])
    assert v.inertia_body[2, 2] * d.state_dot[5] == pytest.approx(moment, rel=1e-9, abs=1e-7)


def test_motor_limit_clips_the_command() -> None:
    v = Vehicle(mu=None, motor_force_max_n=1200.0)
    d = Plant(v, None).derivative(np.zeros(N_STATE), (5000.0, -3000.0, 100.0))
    np.testing.assert_allclose(d.drive, [1200.0, -1200.0, 100.0])


def test_kernel_matches_python_twin_with_slip_and_burden() -> None:
    plant = Plant(Vehicle(mu=0.5), Burden(wheel=1))
    state = plant.initial_state((0.0, 0.0, 0.4), (1.0, 0.0, 0.3))
    state[S_BX] += 0.3
    args = (
        plant.vehicle.kernel_params(),
        plant.burden_params(),
        state,
        np.array([900.0, -900, 50]),
    )
    out = []
    for fn in (plant_derivative_kernel, python_twin(plant_derivative_kernel)):
        dstate, aux = np.empty(N_STATE), np.empty(N_AUX)
        fn(*args, np.empty((3, 6)), dstate, aux)
        out.append(np.concatenate([dstate, aux]))
    np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-12)


def _coast(dt: float, drag: float = 0.0) -> tuple[Plant, np.ndarray]:
    plant = Plant(Vehicle(mu=None), Burden(drag_nspm=drag))
    s0 = plant.initial_state((0.3, -0.2, 0.4), (1.0, 0.5, 0.8))
    n = int(round(10.0 / dt))
    return plant, open_loop(plant, s0, np.zeros((n, 3)), dt)


def _energy_drift(dt: float) -> float:
    plant, states = _coast(dt)
    e = np.array([plant.energy_j(s) for s in states[:: max(1, len(states) // 400)]])
    return float(np.max(np.abs(e - e[0])) / e[0])


def test_energy_conserved_without_drag_and_drive() -> None:
    assert _energy_drift(1e-3) < 1e-10


def test_energy_drift_has_the_order_of_rk4() -> None:
    """Halving Δt shrinks the drift at least 2⁴ (RK4); for this near-harmonic burden oscillation
    the energy error of RK4 is even O(Δt⁵) (|R(iωΔt)|² = 1 − (ωΔt)⁶/72), so up to ~2⁵."""
    ratio = _energy_drift(0.02) / _energy_drift(0.01)
    assert 13.0 < ratio < 40.0


def test_momentum_conserved_without_drag() -> None:
    plant, states = _coast(2e-3)
    m = np.array([plant.momentum(s) for s in states[::50]])
    scale = np.max(np.abs(m[0, :2]))
    np.testing.assert_allclose(
        m[:, :2], np.broadcast_to(m[0, :2], m[:, :2].shape), atol=1e-12 * scale
    )
    np.testing.assert_allclose(m[:, 2], m[0, 2], rtol=1e-8)


def test_drag_dissipates_energy() -> None:
    plant, states = _coast(2e-3, drag=5.0)
    e = np.array([plant.energy_j(s) for s in states[::25]])
    assert np.all(np.diff(e) <= 1e-9)
    assert e[-1] < 0.9 * e[0]
    assert np.all(np.isfinite(states))


def test_no_burden_keeps_burden_state_still() -> None:
    plant = Plant(Vehicle(), None)
    s = plant.initial_state((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    d = plant.derivative(s, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(d.state_dot[S_BX:], 0.0)
    np.testing.assert_allclose(d.state_dot[S_VX : S_VX + 3], 0.0, atol=1e-12)
    assert d.spring_force_n == 0.0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: Burden(wheel=3), "wheel"),
        (lambda: Burden(mass_kg=-1.0), "mass_kg"),
        (lambda: Burden(stiffness_npm=math.nan), "stiffness"),
        (lambda: Burden(drag_nspm=-1.0), "drag"),
        (lambda: Plant(vehicle="seed"), "Vehicle"),
        (lambda: Plant(burden=3), "Burden"),
        (lambda: Plant().derivative(np.zeros(9), (0, 0, 0)), "shape"),
        (lambda: Plant().derivative(np.full(N_STATE, math.nan), (0, 0, 0)), "finite"),
        (lambda: Plant().derivative(np.zeros(N_STATE), (0, math.inf, 0)), "finite"),
        (lambda: Plant().initial_state((0, 0)), "shape"),
        (lambda: open_loop(Plant(), np.zeros(N_STATE), np.zeros((3, 3)), 0.0), "dt_s"),
        (lambda: open_loop(Plant(), np.zeros(N_STATE), np.zeros((3, 2)), 1e-3), "commands"),
    ],
)
def test_bad_input_is_a_value_error(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()
