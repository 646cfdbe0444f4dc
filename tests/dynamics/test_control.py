"""Controllers: RFPT convergence theory, its fixed point, presets, the PID law, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import PRESETS, ControllerSpec, Lane, Plant, Reference, Vehicle
from dynamics.control import (
    N_CONTROL_OUT,
    O_DRIVE,
    O_RDEF,
    O_RDES,
    controller_step_kernel,
    new_controller_state,
)
from dynamics.jit import python_twin
from dynamics.simulate import simulate

MODEL_SCALE = 0.8  # the controller's model has 0.8× the mass: f′ = 0.8


def _constant_accel_reference(accel, n: int = 300, dt: float = 1e-3) -> Reference:
    t = np.arange(n + 1)[:, None] * dt
    a = np.asarray(accel, dtype=float)
    return Reference(dt, 0.5 * t**2 * a, t * a, np.broadcast_to(a, (n + 1, 3)).copy())


def _open_loop_rfpt(kind: str, accel, n: int = 300, **gains) -> np.ndarray:
    """Response error r_obs − r_des per cycle for a constant r_des (kinematic gains off)."""
    spec = ControllerSpec(
        kind,
        model=Vehicle().scaled(MODEL_SCALE),
        p_gain_s2=0.0,
        d_gain_s1=0.0,
        i_gain_s3=0.0,
        **gains,
    )
    lane = Lane(_constant_accel_reference(accel, n), spec, Plant(Vehicle(mu=None), None))
    res = simulate([lane], record_every=1)[0]
    return res.accel - np.asarray(accel)


@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
@pytest.mark.parametrize(
    ("accel", "channel"), [((2.0, 1.0, 0.0), "position"), ((0.0, 0.0, 3.0), "orientation")]
)
@pytest.mark.parametrize("gains", [{}, {"a_pos_s2pm": 1.5e-4, "a_rot_s2prad": 2e-4}])
def test_per_cycle_shrink_factor_matches_theory(kind: str, accel, channel: str, gains) -> None:
    h = _open_loop_rfpt(kind, accel, **gains)
    # Signed error along the first cycle's error: an overshooting (negative) factor shows.
    h0 = h[0] / np.linalg.norm(h[0])
    along = h @ h0
    spec = ControllerSpec(kind, **gains)
    predicted = spec.contraction_factor(MODEL_SCALE)[0 if channel == "position" else 1]
    assert abs(predicted) < 1.0
    # Without deformation (first cycle) the response error is (f′ − 1) r_des.
    assert along[0] == pytest.approx((1 - MODEL_SCALE) * np.linalg.norm(accel), rel=1e-9)
    measured = along[1:10] / along[0:9]
    np.testing.assert_allclose(measured, predicted, rtol=0.10)


@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
@pytest.mark.parametrize("accel", [(1.5, -0.7, 0.0), (0.0, 0.0, 2.0)])
def test_fixed_point_is_the_desired_acceleration(kind: str, accel) -> None:
    """A stationary response (translation alone, or turning alone) converges onto r_des."""
    accel = np.array(accel)
    h = _open_loop_rfpt(kind, accel, n=400)
    np.testing.assert_allclose(h[-1], 0.0, atol=1e-6 * np.linalg.norm(accel))


@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
def test_too_large_gain_leaves_the_basin(kind: str) -> None:
    """|K| A f′ = 3.2 > 2: the fixed point repels; the response error must not settle."""
    spec = ControllerSpec(kind, a_pos_s2pm=1e-3)
    assert spec.contraction_factor(MODEL_SCALE)[0] < -1.0
    h = _open_loop_rfpt(kind, (2.0, 0.0, 0.0), n=300, a_pos_s2pm=1e-3)
    tail = h[-100:, 0]
    assert not np.all(np.isfinite(tail)) or np.sqrt(np.mean(tail**2)) > 0.25 * abs(h[0, 0])
    # The same run with the tuned gain settles.
    settled = _open_loop_rfpt(kind, (2.0, 0.0, 0.0), n=300)[-100:, 0]
    assert np.max(np.abs(settled)) < 1e-6


def test_presets_have_the_documented_values() -> None:
    seed = ControllerSpec.from_preset("rfpt6", "seed")
    tuned = ControllerSpec.from_preset("rfpt6")
    assert seed.preset == "seed" and tuned.preset == "tuned"
    for spec in (seed, tuned):
        assert (spec.p_gain_s2, spec.d_gain_s1, spec.i_gain_s3) == (25.0, 10.0, 5.0)
        assert spec.k_pos_mps2 == spec.k_rot_rads2 == -4000.0
        assert spec.b_pos == spec.b_rot == 1.0
        assert spec.a_rot_s2prad == 1e-4
    assert seed.a_pos_s2pm == 1e-6
    assert tuned.a_pos_s2pm == PRESETS["tuned"]["a_pos_s2pm"]
    # The seed's orientation gains contract by 0.6 against an exact model.
    assert seed.contraction_factor(1.0)[1] == pytest.approx(0.6)
    # An override keeps the preset's other gains.
    spec = ControllerSpec("pid", preset="seed", p_gain_s2=4.0)
    assert spec.p_gain_s2 == 4.0 and spec.d_gain_s1 == 10.0
    assert spec.with_gains(d_gain_s1=2.0).d_gain_s1 == 2.0
    assert ControllerSpec("pid").model == Vehicle()


def _step(spec: ControllerSpec, pose, twist, ref_pose, ref_vel, ref_acc, r_obs, memory=None):
    memory = new_controller_state() if memory is None else memory
    out = np.empty(N_CONTROL_OUT)
    args = [np.asarray(a, dtype=float) for a in (pose, twist, ref_pose, ref_vel, ref_acc, r_obs)]
    controller_step_kernel(
        spec.kernel_params(),
        spec.model.kernel_params(),
        memory,
        1e-3,
        *args,
        np.empty((3, 6)),
        np.empty(3),
        np.empty(3),
        np.empty(6),
        out,
    )
    return out, memory


def test_pid_law_and_forces_of_the_model() -> None:
    spec = ControllerSpec("pid")
    pose, twist = (0.1, -0.2, 0.05), (0.3, 0.0, -0.1)
    ref_pose, ref_vel, ref_acc = (0.0, 0.0, 0.0), (0.0, 0.1, 0.0), (1.0, 0.0, 0.5)
    out, memory = _step(spec, pose, twist, ref_pose, ref_vel, ref_acc, (0.0, 0.0, 0.0))
    e = np.subtract(ref_pose, pose)
    integral = e * 1e-3
    expected = np.add(ref_acc, 25.0 * e + 10.0 * np.subtract(ref_vel, twist) + 5.0 * integral)
    np.testing.assert_allclose(out[O_RDES : O_RDES + 3], expected, rtol=1e-14)
    np.testing.assert_allclose(out[O_RDEF : O_RDEF + 3], expected, rtol=1e-14)
    np.testing.assert_allclose(memory[:3], integral, rtol=1e-14)
    from dynamics import inverse_dynamics

    w = inverse_dynamics(Vehicle(), pose[2], twist[2], expected)
    np.testing.assert_allclose(out[O_DRIVE : O_DRIVE + 3], w.drive, rtol=1e-12)


def test_rfpt5_first_cycle_undeformed_then_formula() -> None:
    spec = ControllerSpec("rfpt5")
    zero = (0.0, 0.0, 0.0)
    r_des = np.array([1.0, 2.0, 3.0])
    out, memory = _step(spec, zero, zero, zero, zero, r_des, (5.0, 5.0, 5.0))
    np.testing.assert_allclose(out[O_RDEF : O_RDEF + 3], r_des)
    r_obs = np.array([0.8, 1.7, 2.0])
    out, _ = _step(spec, zero, zero, zero, zero, r_des, r_obs, memory)
    k, b = -4000.0, 1.0
    a = np.array([spec.a_pos_s2pm, spec.a_pos_s2pm, spec.a_rot_s2prad])
    expected = (r_des + k) * (1 + b * np.tanh(a * (r_obs - r_des))) - k
    np.testing.assert_allclose(out[O_RDEF : O_RDEF + 3], expected, rtol=1e-12)


def test_rfpt6_projects_on_the_response_error() -> None:
    spec = ControllerSpec("rfpt6")
    zero = (0.0, 0.0, 0.0)
    r_des = np.array([1.0, 2.0, 3.0])
    _, memory = _step(spec, zero, zero, zero, zero, r_des, zero)
    r_obs = np.array([0.7, 2.4, 2.5])
    out, _ = _step(spec, zero, zero, zero, zero, r_des, r_obs, memory)
    h = r_obs[:2] - r_des[:2]
    bt = spec.a_pos_s2pm * np.linalg.norm(h) / (1 + spec.a_pos_s2pm * np.linalg.norm(h))
    pos = (1 + bt) * r_des[:2] + bt * -4000.0 * h / np.linalg.norm(h)
    hq = r_obs[2] - r_des[2]
    btq = spec.a_rot_s2prad * abs(hq) / (1 + spec.a_rot_s2prad * abs(hq))
    rot = (1 + btq) * r_des[2] + btq * -4000.0 * math.copysign(1.0, hq)
    np.testing.assert_allclose(out[O_RDEF : O_RDEF + 3], [*pos, rot], rtol=1e-12)
    # Below ε the deformation is kept as it was.
    spec_eps = ControllerSpec("rfpt6", eps_pos_mps2=10.0, eps_rot_rads2=10.0)
    _, memory = _step(spec_eps, zero, zero, zero, zero, r_des, zero)
    out, _ = _step(spec_eps, zero, zero, zero, zero, r_des + 0.5, r_obs, memory)
    np.testing.assert_allclose(out[O_RDEF : O_RDEF + 3], r_des)


def test_kernel_matches_python_twin() -> None:
    spec = ControllerSpec("rfpt6", model=Vehicle().scaled(0.8))
    outs = []
    for fn in (controller_step_kernel, python_twin(controller_step_kernel)):
        memory = new_controller_state()
        memory[3:] = (0.4, -0.2, 0.3, 1.0)
        out = np.empty(N_CONTROL_OUT)
        vecs = [np.array(v) for v in ((0.1, 0.2, 0.3), (0.5, 0, 1), (0, 0, 0), (1, 1, 1))]
        fn(
            spec.kernel_params(),
            spec.model.kernel_params(),
            memory,
            1e-3,
            *vecs,
            np.array([0.2, 0.1, 0.0]),
            np.array([0.3, -0.1, 0.2]),
            np.empty((3, 6)),
            np.empty(3),
            np.empty(3),
            np.empty(6),
            out,
        )
        outs.append(np.concatenate([out, memory]))
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "lqr"}, "kind"),
        ({"kind": "pid", "preset": "best"}, "preset"),
        ({"kind": "pid", "p_gain_s2": math.nan}, "p_gain_s2"),
        ({"kind": "rfpt6", "a_pos_s2pm": -1.0}, "a_pos_s2pm"),
        ({"kind": "rfpt6", "b_rot": "one"}, "b_rot"),
        ({"kind": "rfpt6", "model": "nominal"}, "model"),
    ],
)
def test_bad_spec_is_a_value_error(kwargs, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ControllerSpec(**kwargs)
    with pytest.raises(ValueError, match="unknown gain"):
        ControllerSpec("pid").with_gains(q_gain=1.0)
