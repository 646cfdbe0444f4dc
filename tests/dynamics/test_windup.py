"""Anti-windup of the PID and RFPT controllers under motor and traction saturation.

Independent truths: the acceleration capability against the direction search of
``dynamics.limits`` and a closed form for the yaw; the box and the hold as exact kernel outputs;
and, for the closed loop, the same reference tracked by a vehicle whose motors and traction are
unlimited (what the trajectory demands when nothing clips).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics.control import (
    C_BOUND_POS,
    C_BOUND_ROT,
    DEFORMATION_BOUND_FACTOR,
    M_INTEGRAL,
    M_RDEF,
    M_STARTED,
    N_CONTROL_OUT,
    O_RDEF,
    O_RDES,
    ControllerSpec,
    acceleration_capability,
    controller_step_kernel,
    deformation_bounds,
    new_controller_state,
)
from dynamics.experiments import Experiment, run_experiments
from dynamics.jit import python_twin
from dynamics.limits import force_limits, max_acceleration_any_direction
from dynamics.plant import Plant
from dynamics.reference import Reference
from dynamics.simulate import Lane, simulate
from dynamics.trajectories import SeedTurns, time_warp
from dynamics.vehicle import GRAVITY_MPS2, Vehicle

KINDS = ("pid", "rfpt5", "rfpt6")
UNLIMITED = Vehicle(motor_force_max_n=1e7, mu=None)


# -- the box ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "vehicle",
    [Vehicle(), Vehicle(mu=0.5), Vehicle(payload_offset_m=(0.1, -0.05)), UNLIMITED],
    ids=["nominal", "mu0.5", "offset", "unlimited"],
)
def test_position_capability_is_the_worst_direction_of_the_search(vehicle: Vehicle) -> None:
    physical = replace(vehicle, f_safe_n=0.0)
    expected, _ = max_acceleration_any_direction(physical, force_limits(physical))
    assert acceleration_capability(vehicle)[0] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("mu", [0.8, 0.3, None])
def test_yaw_capability_closed_form(mu) -> None:
    # Symmetric vehicle, at rest: a yaw torque leaves F_z at the static third of the weight; each
    # wheel pushes along f_i at lever R, limited by min(μ F_z, F_motor); Θ33 = 3 M R² (the wheel
    # units are point masses at the vertices, the body mass sits on the yaw axis).
    v = Vehicle(mu=mu)
    r = v.side_m / math.sqrt(3.0)
    weight_share = (3 * v.wheel_mass_kg + v.body_mass_kg) * GRAVITY_MPS2 / 3.0
    force = v.motor_force_max_n if mu is None else min(mu * weight_share, v.motor_force_max_n)
    theta33 = 3.0 * v.wheel_mass_kg * r**2
    assert acceleration_capability(v)[1] == pytest.approx(3.0 * force * r / theta33, rel=1e-9)


def test_spec_box_is_derived_from_its_model_and_can_be_overridden() -> None:
    spec = ControllerSpec("rfpt6")
    pos, rot = acceleration_capability(Vehicle())
    assert spec.deformation_box == pytest.approx(
        (DEFORMATION_BOUND_FACTOR * pos, DEFORMATION_BOUND_FACTOR * rot)
    )
    params = spec.kernel_params()
    assert (params[C_BOUND_POS], params[C_BOUND_ROT]) == pytest.approx(spec.deformation_box)
    # A new model re-derives the box: weaker motors give a smaller one.
    weak = replace(spec, model=Vehicle(motor_force_max_n=200.0))
    assert weak.deformation_box == pytest.approx(deformation_bounds(weak.model))
    assert weak.deformation_box[0] < 0.5 * spec.deformation_box[0]
    fixed = ControllerSpec("rfpt5", deformation_bound_pos_mps2=3.0, deformation_bound_rot_rads2=1e9)
    assert fixed.deformation_box == (3.0, 1e9)
    assert ControllerSpec("rfpt5", deformation_bound_rot_rads2=math.inf).deformation_box[1] == (
        math.inf
    )


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, "wide", True])
def test_bad_box_is_a_value_error(bad) -> None:
    with pytest.raises(ValueError, match="deformation_bound_pos_mps2"):
        ControllerSpec("rfpt6", deformation_bound_pos_mps2=bad)


@pytest.mark.parametrize("bad", [-0.1, math.inf, "long", False])
def test_bad_hold_is_a_value_error(bad) -> None:
    with pytest.raises(ValueError, match="saturation_hold_s"):
        ControllerSpec("pid", saturation_hold_s=bad)


# -- the kernel -------------------------------------------------------------------------------
ZERO = (0.0, 0.0, 0.0)


def _step(spec, memory, ref_acc, r_obs, pose=ZERO, out=None, saturated=False, fn=None):
    out = np.zeros(N_CONTROL_OUT) if out is None else out
    vecs = [np.asarray(v, dtype=float) for v in (pose, ZERO, ZERO, ZERO, ref_acc, r_obs)]
    scratch = (np.empty((3, 6)), np.empty(3), np.empty(3), np.empty(6))
    (fn or controller_step_kernel)(
        spec.kernel_params(),
        spec.model.kernel_params(),
        memory,
        1e-3,
        *vecs,
        *scratch,
        out,
        saturated,
    )
    return out


def _started(r_def_prev) -> np.ndarray:
    memory = new_controller_state()
    memory[M_RDEF : M_RDEF + 3] = r_def_prev
    memory[M_STARTED] = 1.0
    return memory


@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
def test_deformation_is_clipped_onto_the_box(kind: str) -> None:
    spec = ControllerSpec(kind, deformation_bound_pos_mps2=0.5, deformation_bound_rot_rads2=0.25)
    r_des = np.array([1.0, -2.0, 0.5])
    # r_obs = r_des: neither variant moves r_def, so only the box acts on the offset (3, 4, 2).
    out = _step(spec, _started(r_des + [3.0, 4.0, 2.0]), r_des, r_des)
    dev = out[O_RDEF : O_RDEF + 3] - out[O_RDES : O_RDES + 3]
    np.testing.assert_allclose(out[O_RDES : O_RDES + 3], r_des, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dev, [0.3, 0.4, 0.25], rtol=1e-12)
    # Inside the box nothing changes.
    inside = _step(spec, _started(r_des + [0.1, 0.2, -0.2]), r_des, r_des)
    np.testing.assert_allclose(inside[O_RDEF : O_RDEF + 3], r_des + [0.1, 0.2, -0.2], atol=1e-11)


@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
def test_saturated_step_holds_the_deformation_size(kind: str) -> None:
    spec = ControllerSpec(kind)
    r_des_prev = np.array([2.0, 1.0, 1.5])
    r_des = np.array([2.2, 0.8, 1.4])
    d_prev = np.array([0.3, -0.4, 0.2])
    previous = np.zeros(N_CONTROL_OUT)
    previous[O_RDES : O_RDES + 3] = r_des_prev
    short = r_des - [1.5, 1.5, 1.5]  # the response fell short: RFPT pushes outward
    free = _step(spec, _started(r_des_prev + d_prev), r_des, short, out=previous.copy())
    held = _step(
        spec, _started(r_des_prev + d_prev), r_des, short, out=previous.copy(), saturated=True
    )

    def dev(out):
        d = out[O_RDEF : O_RDEF + 3] - out[O_RDES : O_RDES + 3]
        return np.array([np.hypot(d[0], d[1]), abs(d[2])])

    size_prev = np.array([np.hypot(d_prev[0], d_prev[1]), abs(d_prev[2])])
    assert np.all(dev(free) > size_prev + 0.1)  # unsaturated: the deformation grows
    np.testing.assert_allclose(dev(held), size_prev, rtol=1e-12)
    # A gentle overshoot (h = +0.1) pulls r_def back towards r_des: allowed while saturated.
    previous[O_RDES : O_RDES + 3] = r_des
    free = _step(spec, _started(r_des + 0.2), r_des, r_des + 0.1, out=previous.copy())
    held = _step(
        spec, _started(r_des + 0.2), r_des, r_des + 0.1, out=previous.copy(), saturated=True
    )
    assert np.all(dev(free) < np.array([np.hypot(0.2, 0.2), 0.2]))
    np.testing.assert_array_equal(held, free)


_ACC = st.floats(-50.0, 50.0, allow_nan=False)
_VEC = st.tuples(_ACC, _ACC, _ACC)


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["rfpt5", "rfpt6"]),
    r_des=_VEC,
    r_des_prev=_VEC,
    r_def_prev=_VEC,
    r_obs=_VEC,
    box=st.tuples(st.floats(0.01, 20.0), st.floats(0.01, 50.0)),
    saturated=st.booleans(),
)
def test_deformation_invariants(kind, r_des, r_des_prev, r_def_prev, r_obs, box, saturated):
    """Whatever the inputs: inside the box; while saturated, no larger than the last deformation."""
    spec = ControllerSpec(
        kind, deformation_bound_pos_mps2=box[0], deformation_bound_rot_rads2=box[1]
    )
    previous = np.zeros(N_CONTROL_OUT)
    previous[O_RDES : O_RDES + 3] = r_des_prev
    out = _step(spec, _started(r_def_prev), r_des, r_obs, out=previous, saturated=saturated)
    assert np.all(np.isfinite(out))
    d = out[O_RDEF : O_RDEF + 3] - out[O_RDES : O_RDES + 3]
    size = np.array([np.hypot(d[0], d[1]), abs(d[2])])
    tol = 1e-9 * (1.0 + np.abs(out[O_RDES : O_RDES + 3]).max())
    assert np.all(size <= np.array(box) + tol)
    if saturated:
        d_prev = np.subtract(r_def_prev, r_des_prev)
        assert np.all(size <= np.array([np.hypot(d_prev[0], d_prev[1]), abs(d_prev[2])]) + tol)


def test_integral_is_frozen_while_saturated() -> None:
    spec = ControllerSpec("pid")
    pose = (0.1, -0.2, 0.05)  # error e = −pose against the zero reference
    for saturated, expected in ((False, -1e-3 * np.array(pose)), (True, np.zeros(3))):
        memory = new_controller_state()
        out = _step(spec, memory, (1.0, 0.0, 0.5), ZERO, pose=pose, saturated=saturated)
        np.testing.assert_allclose(memory[M_INTEGRAL : M_INTEGRAL + 3], expected, rtol=1e-14)
        r_des = np.add((1.0, 0.0, 0.5), -25.0 * np.array(pose)) + 5.0 * expected
        np.testing.assert_allclose(out[O_RDES : O_RDES + 3], r_des, rtol=1e-14)


def test_saturated_kernel_matches_python_twin() -> None:
    spec = ControllerSpec("rfpt6", model=Vehicle().scaled(0.8))
    results = []
    for fn in (controller_step_kernel, python_twin(controller_step_kernel)):
        memory = _started((0.4, -0.2, 0.3))
        previous = np.zeros(N_CONTROL_OUT)
        previous[O_RDES : O_RDES + 3] = (0.1, 0.1, 0.1)
        out = _step(
            spec, memory, (1.0, 1.0, 1.0), (0.2, 0.1, 0.0), (0.1, 0.2, 0.3), previous, True, fn
        )
        results.append(np.concatenate([out, memory]))
    np.testing.assert_allclose(results[0], results[1], rtol=1e-13, atol=1e-13)


# -- closed loop ------------------------------------------------------------------------------
def _dev(result) -> tuple[np.ndarray, np.ndarray]:
    d = result.accel_deformed - result.accel_desired
    return np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])


@pytest.fixture(scope="module")
def double_speed_runs():
    runs = run_experiments(
        [Experiment(scenario="seed-turns", controller=k, speed=2.0) for k in KINDS]
    )
    return {run.experiment.controller: run for run in runs}


@pytest.mark.parametrize("kind", KINDS)
def test_double_speed_seed_turns_stays_finite_inside_the_box(double_speed_runs, kind: str) -> None:
    run = double_speed_runs[kind]
    r = run.result
    assert r.completed and not r.diverged
    # The run really saturates: the motors are asked for more than they have, the wheels slip.
    assert np.abs(r.drive_command).max() > run.experiment.vehicle.motor_force_max_n
    assert r.slip_time_s > 1.0
    assert np.all(np.isfinite(r.accel_deformed)) and np.all(np.isfinite(r.drive_command))
    box_pos, box_rot = run.experiment.controller_spec().deformation_box
    dev_pos, dev_rot = _dev(r)
    assert dev_pos.max() <= box_pos * (1.0 + 1e-12)
    assert dev_rot.max() <= box_rot * (1.0 + 1e-12)
    # Without the anti-windup rfpt6 reached 1e304 m/s² here; now the command stays of the order
    # of the trajectory's own accelerations.
    assert np.abs(r.accel_deformed).max() < 10.0 * np.abs(run.reference.accel).max() + 100.0


def _burst_reference(duration_s: float = 8.0, dt_s: float = 1e-3) -> Reference:
    """seed-turns on a speed profile ×1 → ×2 (from 1 s) → ×0.5 (from 3 s): one saturating burst.

    The phase τ(t) is a sum of rest-start warps, so P(τ(t)) and its derivatives stay analytic.
    """
    t = np.arange(int(round(duration_s / dt_s)) + 1) * dt_s
    steps = ((0.0, 1.0, 1.0), (1.0, 1.0, 0.5), (3.0, -1.5, 1.0))  # (start s, Δspeed, ramp s)
    tau, tau1, tau2, _ = sum(time_warp(t - t0, dv, ramp) for t0, dv, ramp in steps)
    p0, p1, p2, _ = SeedTurns().path_derivatives(tau)
    return Reference(dt_s, p0, p1 * tau1[:, None], p2 * tau1[:, None] ** 2 + p1 * tau2[:, None])


@pytest.fixture(scope="module")
def burst_runs():
    ref = _burst_reference()
    lanes = [
        Lane(ref, ControllerSpec.from_preset(k), Plant(vehicle))
        for vehicle in (Vehicle(), UNLIMITED)
        for k in KINDS
    ]
    results = simulate(lanes)
    return {
        (lane.controller.kind, lane.plant.vehicle is UNLIMITED): res
        for lane, res in zip(lanes, results, strict=True)
    }


def _window(r, values, lo, hi):
    m = (r.t >= lo) & (r.t < hi)
    return np.abs(values[m]).max()


@pytest.mark.parametrize("kind", KINDS)
def test_tracking_recovers_after_the_saturating_burst(burst_runs, kind: str) -> None:
    clipped, truth = burst_runs[(kind, False)], burst_runs[(kind, True)]
    assert clipped.completed and truth.completed
    f_motor = Vehicle().motor_force_max_n
    # The burst demands more than the 1200 N motors and the traction give (the unlimited vehicle
    # uses it), and the limited vehicle falls behind by tens of centimetres...
    assert np.abs(truth.drive_command).max() > f_motor
    assert truth.max_traction_use == 0.0  # no traction limit there
    saturating = (np.abs(clipped.drive_command) > f_motor).any(axis=1) | clipped.slipping.any(
        axis=1
    )
    assert saturating.any() and clipped.t[saturating].max() < 4.5
    assert clipped.max_position_error_m > 10.0 * truth.max_position_error_m
    assert clipped.max_position_error_m > 0.2
    box_pos, box_rot = ControllerSpec.from_preset(kind).deformation_box
    dev_pos, dev_rot = _dev(clipped)
    assert dev_pos.max() <= box_pos * (1 + 1e-12) and dev_rot.max() <= box_rot * (1 + 1e-12)
    # ...and once the demand is feasible again it catches up: within 3 s of the last clip the error
    # is back to the unlimited vehicle's level plus 5 mm (0.25 rad → 10 mrad in yaw), far below
    # its peak. (Wound up, rfpt6 diverged and PID's integral kept a bias.)
    late_pos = _window(clipped, clipped.position_error_m, 7.0, np.inf)
    late_ori = _window(clipped, clipped.orientation_error_rad, 7.0, np.inf)
    assert late_pos < _window(truth, truth.position_error_m, 7.0, np.inf) + 5e-3
    assert late_ori < _window(truth, truth.orientation_error_rad, 7.0, np.inf) + 1e-2
    assert late_pos < 0.02 * clipped.max_position_error_m


def test_the_hold_keeps_flickering_slips_out_of_the_integral(burst_runs) -> None:
    # Leaving the burst, the wheels slip every few cycles at the traction limit; counted cycle by
    # cycle (hold 0) the integral collects the lag in between and the error after the burst
    # decays with the law's slow pole instead.
    ref = _burst_reference()
    spec = replace(ControllerSpec.from_preset("rfpt6"), saturation_hold_s=0.0)
    (no_hold,) = simulate([Lane(ref, spec, Plant(Vehicle()))])
    held = burst_runs[("rfpt6", False)]
    late = _window(held, held.position_error_m, 7.0, np.inf)
    assert late < 0.5 * _window(no_hold, no_hold.position_error_m, 7.0, np.inf)
