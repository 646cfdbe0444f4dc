"""Eq. (1) and eq. (2) against the closed forms of DESIGN §2, round trips and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics import Vehicle, inverse_dynamics, inverse_dynamics_batch, realized_motion
from dynamics.jit import python_twin
from dynamics.model import inverse_dynamics_kernel, realized_motion_kernel

G = 9.81


def _closed_form(v: Vehicle, q3: float, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DESIGN §2 closed form of the symmetric vehicle.

    F_f,i = (2/3) m (S̈·f_i) + Θ33 q̈3/(3R), F_z,i = (m/3)[g − (2h/R)(S̈·e_i)].
    """
    m, h, r = v.total_mass_kg, v.com_height_m, v.circumradius_m
    theta33 = v.inertia_body[2, 2]
    ang = q3 + np.array([0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0])
    e = np.column_stack([np.cos(ang), np.sin(ang)])
    f = np.column_stack([-np.sin(ang), np.cos(ang)])
    drive = (2.0 / 3.0) * m * (f @ accel[:2]) + theta33 * accel[2] / (3.0 * r)
    vertical = (m / 3.0) * (G - (2.0 * h / r) * (e @ accel[:2]))
    return drive, vertical


def test_seed_vehicle_mass_properties() -> None:
    v = Vehicle()
    assert v.total_mass_kg == pytest.approx(240.0)
    assert v.com_height_m == pytest.approx(0.3125)
    # Point masses: 3 wheels of 30 kg at R from the axis, 150 kg at height 0.5 m.
    r = 2.0 / math.sqrt(3.0)
    theta33 = 3 * 30.0 * r**2
    theta11 = 3 * 30.0 * (r**2 / 2 + 0.3125**2) + 150.0 * (0.5 - 0.3125) ** 2
    np.testing.assert_allclose(np.diag(v.inertia_body), [theta11, theta11, theta33], rtol=1e-12)
    assert theta11 == pytest.approx(74.06, abs=0.005)


def test_static_loads() -> None:
    w = inverse_dynamics(Vehicle(), 0.3, 0.0, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(w.vertical, 784.8, rtol=1e-12)
    np.testing.assert_allclose(w.drive, 0.0, atol=1e-9)


def test_design_example_towards_a() -> None:
    w = inverse_dynamics(Vehicle(), 0.0, 0.0, (5.0, 0.0, 0.0))
    np.testing.assert_allclose(w.vertical, [568.29, 893.05, 893.05], atol=0.006)
    np.testing.assert_allclose(w.drive, [0.0, -692.82, 692.82], atol=0.006)


@settings(max_examples=60, deadline=None)
@given(
    q3=st.floats(-10, 10),
    ax=st.floats(-20, 20),
    ay=st.floats(-20, 20),
    q3ddot=st.floats(-20, 20),
)
def test_symmetric_closed_form(q3: float, ax: float, ay: float, q3ddot: float) -> None:
    v = Vehicle()
    acc = np.array([ax, ay, q3ddot])
    w = inverse_dynamics(v, q3, 0.0, acc)
    drive, vertical = _closed_form(v, q3, acc)
    np.testing.assert_allclose(w.drive, drive, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(w.vertical, vertical, rtol=1e-9, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(
    q3=st.floats(-10, 10),
    q3dot=st.floats(-5, 5),
    acc=st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-30, 30)),
    offset_r=st.floats(0.0, 0.5),
    offset_a=st.floats(0.0, 2 * math.pi),
)
def test_round_trip_eq1_eq2(
    q3: float, q3dot: float, acc: tuple[float, float, float], offset_r: float, offset_a: float
) -> None:
    """The drive forces of eq. (1) fed to eq. (2) give back the accelerations and floor forces."""
    v = Vehicle(payload_offset_m=(offset_r * math.cos(offset_a), offset_r * math.sin(offset_a)))
    w = inverse_dynamics(v, q3, q3dot, acc)
    r = realized_motion(v, q3, q3dot, w.drive)
    scale_a = max(1.0, float(np.max(np.abs(acc))))
    np.testing.assert_allclose(r.accel, acc, rtol=1e-9, atol=1e-9 * scale_a)
    np.testing.assert_allclose(r.vertical, w.vertical, rtol=1e-9, atol=1e-9 * 800.0)


def test_payload_offset_gives_products_of_inertia_and_balances_statics() -> None:
    v = Vehicle(payload_offset_m=(0.2, -0.1))
    assert abs(v.inertia_body[0, 2]) > 1.0 and abs(v.inertia_body[1, 2]) > 1.0
    w = inverse_dynamics(v, 0.7, 0.0, (0.0, 0.0, 0.0))
    # Static equilibrium: vertical forces carry the weight and balance the moments about S.
    assert w.vertical.sum() == pytest.approx(v.total_mass_kg * G, rel=1e-12)
    c, s = math.cos(0.7), math.sin(0.7)
    d = v.contact_points_body @ np.array([[c, s], [-s, c]])  # world-frame offsets from S
    np.testing.assert_allclose(d.T @ w.vertical, 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(acc=st.tuples(st.floats(-15, 15), st.floats(-15, 15)), q3=st.floats(-4, 4))
def test_seed_literal_differs_by_wheel_weight(acc: tuple[float, float], q3: float) -> None:
    """Seed-literal loads are chassis-on-wheel loads: floor force − M g, for any translation."""
    phys = inverse_dynamics(Vehicle(), q3, 0.0, (*acc, 0.0))
    lit = inverse_dynamics(Vehicle(seed_literal=True), q3, 0.0, (*acc, 0.0))
    np.testing.assert_allclose(phys.vertical - lit.vertical, 30.0 * G, rtol=1e-9)


def test_external_force_at_wheel_through_e_and_f() -> None:
    """A pull along e_A at wheel A: no yaw, acceleration F/m, floor forces as for accelerating."""
    v = Vehicle()
    r = realized_motion(v, 0.0, 0.0, (0.0, 0.0, 0.0), external_force=(240.0, 0.0))
    np.testing.assert_allclose(r.accel, [1.0, 0.0, 0.0], atol=1e-12)
    _, vertical = _closed_form(v, 0.0, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(r.vertical, vertical, rtol=1e-12)
    # Along f_A at A: a yaw moment R F and translation F/m along f_A = +y.
    r = realized_motion(v, 0.0, 0.0, (0.0, 0.0, 0.0), external_force=(0.0, 120.0))
    assert r.accel[1] == pytest.approx(0.5)
    assert r.accel[2] == pytest.approx(v.circumradius_m * 120.0 / v.inertia_body[2, 2])


def test_batch_matches_single() -> None:
    rng = np.random.default_rng(1)
    q3 = rng.uniform(-3, 3, 20)
    q3dot = rng.uniform(-2, 2, 20)
    acc = rng.uniform(-5, 5, (20, 3))
    v = Vehicle(payload_offset_m=(0.1, 0.05))
    drive, vertical = inverse_dynamics_batch(v, q3, q3dot, acc)
    for k in range(20):
        w = inverse_dynamics(v, q3[k], q3dot[k], acc[k])
        np.testing.assert_allclose(drive[k], w.drive, rtol=1e-13, atol=1e-10)
        np.testing.assert_allclose(vertical[k], w.vertical, rtol=1e-13)


def test_kernels_match_python_twins() -> None:
    v = Vehicle(payload_offset_m=(-0.1, 0.2))
    p = v.kernel_params()
    out_c, out_py = np.empty(6), np.empty(6)
    inverse_dynamics_kernel(p, 0.4, 0.9, 1.0, -2.0, 3.0, 1.0, np.empty((3, 6)), out_c)
    python_twin(inverse_dynamics_kernel)(p, 0.4, 0.9, 1.0, -2.0, 3.0, 1.0, np.empty((3, 6)), out_py)
    np.testing.assert_allclose(out_c, out_py, rtol=1e-14)
    drive = np.array([100.0, -50.0, 20.0])
    along = np.array([5.0, 0.0, -3.0])
    realized_motion_kernel(p, 0.4, 0.9, drive, along, np.empty((3, 6)), out_c)
    python_twin(realized_motion_kernel)(p, 0.4, 0.9, drive, along, np.empty((3, 6)), out_py)
    np.testing.assert_allclose(out_c, out_py, rtol=1e-14)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: inverse_dynamics(Vehicle(), math.nan, 0.0, (0, 0, 0)), "q3"),
        (lambda: inverse_dynamics(Vehicle(), 0.0, math.inf, (0, 0, 0)), "q3dot"),
        (lambda: inverse_dynamics(Vehicle(), 0.0, 0.0, (0, 0)), "shape"),
        (lambda: inverse_dynamics(Vehicle(), 0.0, 0.0, (0, math.nan, 0)), "finite"),
        (lambda: inverse_dynamics(Vehicle(), 0.0, 0.0, "abc"), "accel"),
        (lambda: realized_motion(Vehicle(), 0.0, 0.0, (1, 2, 3), external_wheel=3), "wheel"),
        (lambda: realized_motion(Vehicle(), 0.0, 0.0, (1, 2, math.nan)), "finite"),
        (lambda: Vehicle(side_m=-1.0), "side_m"),
        (lambda: Vehicle(payload_offset_m=(0.6, 0.0)), "outside"),
        (lambda: Vehicle(mu=math.nan), "mu"),
        (lambda: Vehicle().scaled(0.0), "mass_scale"),
    ],
)
def test_bad_input_is_a_value_error(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()
