"""The compiled closed-loop simulation: exact tracking, events, bookkeeping, determinism."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from dynamics import Burden, ControllerSpec, Lane, Plant, Reference, Vehicle
from dynamics.simulate import simulate

DT = 1e-3


def _piecewise_constant(accel_segments: np.ndarray, cycles_per_segment: int, q3: float = 0.0):
    """Reference whose acceleration is constant over each control cycle, integrated exactly."""
    acc = np.repeat(accel_segments, cycles_per_segment, axis=0)
    n = acc.shape[0]
    vel = np.zeros((n + 1, 3))
    pose = np.zeros((n + 1, 3))
    pose[0, 2] = q3
    for k in range(n):
        vel[k + 1] = vel[k] + acc[k] * DT
        pose[k + 1] = pose[k] + vel[k] * DT + 0.5 * acc[k] * DT**2
    return Reference(DT, pose, vel, np.vstack([acc, acc[-1:]]))


def _circle(n: int = 3000, radius: float = 1.5, period_s: float = 8.0, yaw_amp: float = 0.5):
    t = np.arange(n + 1) * DT
    w = 2 * math.pi / period_s
    c, s = np.cos(w * t), np.sin(w * t)
    pose = np.column_stack([radius * c, radius * s, yaw_amp * s])
    vel = np.column_stack([-radius * w * s, radius * w * c, yaw_amp * w * c])
    acc = np.column_stack([-radius * w * w * c, -radius * w * w * s, -yaw_amp * w * w * s])
    return Reference(DT, pose, vel, acc)


def test_feedforward_with_exact_model_tracks_exactly() -> None:
    rng = np.random.default_rng(7)
    translation = np.column_stack([rng.uniform(-2, 2, (8, 2)), np.zeros(8)])
    rotation = np.column_stack([np.zeros((8, 2)), rng.uniform(-3, 3, 8)])
    plants = (Plant(Vehicle(), None), Plant(Vehicle(payload_offset_m=(0.1, -0.2)), None))
    lanes = [
        Lane(
            _piecewise_constant(segments, 50, q3=0.4),
            ControllerSpec("feedforward", model=p.vehicle),
            p,
        )
        for p in plants
        for segments in (translation, rotation)
    ]
    for res in simulate(lanes, record_every=1):
        assert res.completed
        assert res.max_position_error_m < 1e-9
        assert res.max_orientation_error_rad < 1e-9
        # The realised acceleration is the reference's, cycle by cycle.
        np.testing.assert_allclose(res.accel, res.accel_desired, atol=1e-8)


def test_feedforward_with_wrong_model_drifts_but_pid_does_not() -> None:
    ref = _circle()
    lanes = [
        Lane(ref, ControllerSpec(kind, model=Vehicle().scaled(0.8)), Plant(Vehicle(), None))
        for kind in ("feedforward", "pid")
    ]
    ff, pid = simulate(lanes)
    assert ff.max_position_error_m > 0.1
    assert pid.max_position_error_m < 0.05


def test_rfpt_beats_pid_with_burden_and_model_error() -> None:
    ref = _circle()
    lanes = [
        Lane(ref, ControllerSpec(kind, model=Vehicle().scaled(0.8)), Plant())
        for kind in ("pid", "rfpt5", "rfpt6")
    ]
    pid, r5, r6 = simulate(lanes)
    assert all(r.completed for r in (pid, r5, r6))
    assert np.max(np.abs(pid.spring_force_n)) > 1.0  # the burden does pull
    for r in (r5, r6):
        assert r.rms_position_error_m < 0.2 * pid.rms_position_error_m
        assert r.rms_orientation_error_rad < 0.2 * pid.rms_orientation_error_rad


def test_rollover_is_detected_and_stops_the_lane() -> None:
    # 25 m/s² towards A is beyond the 18.12 m/s² tip-over acceleration.
    segments = np.array([[0.0, 0.0, 0.0], [25.0, 0.0, 0.0]])
    ref = _piecewise_constant(segments, 100)
    plant = Plant(Vehicle(mu=None, motor_force_max_n=1e5), None)
    lane = Lane(ref, ControllerSpec("feedforward"), plant)
    (res,) = simulate([lane], record_every=7)
    assert res.rollover_time_s == pytest.approx(0.1, abs=1.5 * DT)
    assert res.f_safe_breach_time_s is not None and res.f_safe_breach_time_s <= res.rollover_time_s
    assert not res.completed and not res.diverged
    assert res.min_vertical_force_n < 0.0 and res.min_vertical_force_wheel == 0
    # The recorded series end with the cycle of the event.
    assert res.t[-1] == pytest.approx(res.rollover_time_s)
    (cont,) = simulate([lane], record_every=7, stop_on_rollover=False)
    assert cont.completed and cont.rollover_time_s == res.rollover_time_s


def test_recording_and_summaries_agree() -> None:
    lane = Lane(_circle(1000), ControllerSpec("rfpt6", model=Vehicle().scaled(0.9)), Plant())
    fine, coarse = simulate([lane], record_every=1)[0], simulate([lane], record_every=10)[0]
    assert fine.t.shape == (1000,) and coarse.t.shape == (100,)
    np.testing.assert_array_equal(coarse.t, fine.t[::10])
    np.testing.assert_array_equal(coarse.pose, fine.pose[::10])
    for name in ("rms_position_error_m", "min_vertical_force_n", "energy_j", "slip_time_s"):
        assert getattr(fine, name) == getattr(coarse, name)
    # Summaries include every cycle (and the final state), so they bound the recorded rows.
    assert fine.max_position_error_m >= np.max(fine.position_error_m)
    assert fine.min_vertical_force_n == pytest.approx(np.min(fine.vertical), rel=0, abs=0)
    assert fine.energy_j == pytest.approx(np.sum(np.abs(fine.power_w)) * DT, rel=1e-12)
    assert fine.rms_position_error_m == pytest.approx(
        math.sqrt((np.sum(fine.position_error_m**2) + 0.0) / 1001), rel=1e-2
    )
    summary = fine.summary()
    json.dumps(summary)
    for key in (
        "rms_position_error_m",
        "max_position_error_m",
        "rms_orientation_error_rad",
        "min_vertical_force_n",
        "rollover_time_s",
    ):
        assert key in summary
    assert summary["rollover_time_s"] is None and summary["completed"] is True


def test_drive_energy_is_the_kinetic_energy_gained() -> None:
    """Work-energy theorem: accelerating from rest at a for T, the wheels deliver ½ m (a T)²
    (the energy sums the power at the start of each cycle, hence the dt/T tolerance)."""
    a, n = 1.5, 1000
    ref = _piecewise_constant(np.array([[a * 0.6, a * 0.8, 0.0]]), n, q3=0.3)
    (res,) = simulate([Lane(ref, ControllerSpec("feedforward"), Plant(Vehicle(), None))])
    kinetic = 0.5 * 240.0 * (a * n * DT) ** 2
    assert res.energy_j == pytest.approx(kinetic, rel=2 * DT / (n * DT))
    assert np.all(res.power_w[1:] > 0.0)


def test_lanes_are_independent_and_deterministic() -> None:
    lanes = [
        Lane(_circle(1200), ControllerSpec("rfpt6", model=Vehicle().scaled(0.8)), Plant()),
        Lane(_circle(700, radius=1.0), ControllerSpec("pid", preset="seed"), Plant(burden=None)),
        Lane(
            _circle(900),
            ControllerSpec("rfpt5"),
            Plant(Vehicle(mu=0.3), Burden(wheel=2, stiffness_npm=3000.0)),
            n_steps=800,
        ),
    ]
    together = simulate(lanes, record_every=3)
    again = simulate(lanes, record_every=3)
    serial = simulate(lanes, record_every=3, parallel=False)
    alone = [simulate([lane], record_every=3)[0] for lane in lanes]
    assert together[2].steps == 800
    for runs in (again, serial, alone):
        for a, b in zip(together, runs, strict=True):
            assert a.summary() == b.summary()
            np.testing.assert_array_equal(a.pose, b.pose)
            np.testing.assert_array_equal(a.vertical, b.vertical)
            np.testing.assert_array_equal(a.drive, b.drive)


def test_traction_saturation_is_timed() -> None:
    """Accelerating at 5 m/s² with μ = 0.3 cannot be done: the wheels slip."""
    ref = _piecewise_constant(np.array([[5.0, 0.0, 0.0]]), 200)
    (res,) = simulate([Lane(ref, ControllerSpec("pid"), Plant(Vehicle(mu=0.3), None))])
    assert res.slip_time_s > 0.1
    assert res.max_traction_use == pytest.approx(1.0, rel=1e-6)
    assert res.slipping.any()


def test_a_run_that_overflows_is_flagged_and_its_summary_has_no_nan() -> None:
    n = 50
    acc = np.zeros((n + 1, 3))
    acc[10:, :2] = (1e308, -1e308)
    ref = Reference(DT, np.zeros((n + 1, 3)), np.zeros((n + 1, 3)), acc)
    plant = Plant(Vehicle(mu=None, motor_force_max_n=1e308), None)
    (res,) = simulate([Lane(ref, ControllerSpec("feedforward"), plant)])
    assert res.diverged and not res.completed and res.steps == 10
    text = json.dumps(res.summary(), allow_nan=False)
    assert '"diverged": true' in text


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: simulate([]), "at least one lane"),
        (lambda: simulate([object()]), "Lane"),
        (lambda: simulate(Lane(_circle(10))), "sequence"),
        (lambda: simulate([Lane(_circle(10))], record_every=0), "record_every"),
        (lambda: simulate([Lane(_circle(10))], record_every=2.5), "record_every"),
        (lambda: Lane(_circle(10), n_steps=11), "reference covers 10"),
        (lambda: Lane(_circle(10), n_steps=0), "n_steps"),
        (lambda: Lane("circle"), "Reference"),
        (lambda: Lane(_circle(10), controller="pid"), "ControllerSpec"),
        (lambda: Lane(_circle(10), plant=Vehicle()), "Plant"),
    ],
)
def test_bad_input_is_a_value_error(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


def test_stop_on_breach_ends_a_failing_lane_at_its_first_breach() -> None:
    """A lane stopped at its first F_safe breach is the full run's prefix up to that cycle."""
    # 14 m/s² towards A: below the tip-over acceleration, but F_z,A (~180 N) < F_safe = 300 N.
    segments = np.array([[0.0, 0.0, 0.0], [14.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ref = _piecewise_constant(segments, 200)
    plant = Plant(Vehicle(mu=None, motor_force_max_n=1e5, f_safe_n=300.0), None)
    lane = Lane(ref, ControllerSpec("feedforward"), plant)
    (full,) = simulate([lane], record_every=1)
    assert full.completed and full.f_safe_breach_time_s is not None
    (short,) = simulate([lane], record_every=1, stop_on_breach=True)
    assert short.stopped_on_breach and not short.completed and not full.stopped_on_breach
    assert short.steps < full.steps
    assert short.t[-1] == pytest.approx(full.f_safe_breach_time_s)
    assert short.f_safe_breach_time_s == full.f_safe_breach_time_s
    assert short.min_vertical_force_n < plant.vehicle.f_safe
    k = short.t.size
    np.testing.assert_array_equal(short.pose, full.pose[:k])
    np.testing.assert_array_equal(short.vertical, full.vertical[:k])
    # A lane that never breaches runs to the end, the same as without the option.
    calm = Lane(_piecewise_constant(segments * 0.1, 200), ControllerSpec("feedforward"), plant)
    a, b = simulate([calm], stop_on_breach=True)[0], simulate([calm])[0]
    assert a.completed and not a.stopped_on_breach and a.summary() == b.summary()


def test_stop_after_slip_ends_the_lane_once_the_slip_time_exceeds_it() -> None:
    ref = _piecewise_constant(np.array([[5.0, 0.0, 0.0]]), 200)
    lane = Lane(ref, ControllerSpec("pid"), Plant(Vehicle(mu=0.3), None))
    (full,) = simulate([lane])
    (short,) = simulate([lane], stop_after_slip_s=0.02)
    assert full.slip_time_s > 0.1
    assert short.stopped_on_breach and short.steps < full.steps
    assert 0.02 < short.slip_time_s <= 0.02 + 1.5 * DT
    with pytest.raises(ValueError, match="NaN"):
        simulate([lane], stop_after_slip_s=float("nan"))


_TWIN_SCRIPT = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from tests.dynamics.test_simulate import _twin_lanes
from dynamics.simulate import simulate
out = {}
for k, r in enumerate(simulate(_twin_lanes(), record_every=1)):
    out[k] = np.column_stack([r.pose, r.velocity, r.vertical, r.drive, r.accel_deformed]).tolist()
print(json.dumps(out))
"""


def _twin_lanes() -> list[Lane]:
    """Three short lanes through every branch that matters: RFPT (6) with the coupled burden,
    PID slipping at μ = 0.3, RFPT (5) clipped by weak motors (anti-windup on)."""
    return [
        Lane(_circle(300), ControllerSpec("rfpt6", model=Vehicle().scaled(0.8)), Plant()),
        Lane(_circle(300, period_s=3.0), ControllerSpec("pid"), Plant(Vehicle(mu=0.3), None)),
        Lane(
            _circle(300, period_s=1.5, yaw_amp=2.0),
            ControllerSpec("rfpt5", model=Vehicle().scaled(0.8)),
            Plant(Vehicle(motor_force_max_n=200.0), Burden(wheel=2)),
        ),
    ]


def test_compiled_loop_matches_the_same_code_run_as_plain_python() -> None:
    # The kernels' .py_func twins call compiled helpers; NUMBA_DISABLE_JIT runs every line of the
    # loop as Python, the independent semantics (numba typing, integer/float, NaN paths).
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run(
        [sys.executable, "-c", _TWIN_SCRIPT, str(root)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
    )
    python = json.loads(proc.stdout.strip().splitlines()[-1])
    lanes = _twin_lanes()
    results = simulate(lanes, record_every=1)
    assert results[1].slip_time_s > 0.0  # the slip branch ran
    assert np.any(np.abs(results[2].drive_command) > 200.0)  # and the motor clip
    for k, r in enumerate(results):
        compiled = np.column_stack([r.pose, r.velocity, r.vertical, r.drive, r.accel_deformed])
        np.testing.assert_allclose(compiled, np.array(python[str(k)]), rtol=1e-12, atol=1e-9)


_SERIES = (
    "t", "pose", "velocity", "accel", "accel_desired", "accel_deformed", "vertical", "drive",
    "drive_command", "slipping", "spring_force_n", "position_error_m", "orientation_error_rad",
    "power_w", "burden_position",
)  # fmt: skip


def _assert_same_run(a, b) -> None:
    """Bit for bit the same run: every series, every summary, the stored checkpoints."""
    for name in _SERIES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.summary() == b.summary()
    for name in ("steps", "completed", "stopped_on_breach"):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(a.checkpoints.carries, b.checkpoints.carries)


_HARD = np.array([[1.0, 0.5, 0.3], [4.0, -1.0, 1.0], [0.0, 0.0, 0.0], [-1.5, 2.0, -1.0], [0, 0, 0]])


def _hard_lane(ref: Reference) -> Lane:
    # Adaptive controller with a wrong model, burden, slipping wheels and a clipping motor: every
    # piece of loop state (adaptive memory, held r_des, saturation hold, burden) is exercised.
    return Lane(
        ref,
        ControllerSpec("rfpt6", model=Vehicle().scaled(0.8)),
        Plant(Vehicle(mu=0.5), Burden(wheel=1)),
    )


def test_a_run_started_from_a_checkpoint_is_the_uninterrupted_run() -> None:
    lane = _hard_lane(_piecewise_constant(_HARD, 600))
    (full,) = simulate([lane], record_every=5, checkpoint_every=100)
    assert 0.0 < full.slip_time_s < 2.5 and np.any(np.abs(full.drive_command) > 1200.0)
    for cycle in (100, 1234, 2999):
        ck = full.checkpoints.before(cycle)
        assert ck.cycle == cycle // 100 * 100
        (rest,) = simulate([replace(lane, start=ck)], record_every=5, checkpoint_every=100)
        assert rest.first_cycle == ck.cycle
        _assert_same_run(full, rest)
    # Also for a lane that ends at its first breach, started before the breach.
    (short,) = simulate([lane], record_every=5, checkpoint_every=100, stop_after_slip_s=0.5)
    assert short.stopped_on_breach and 1000 < short.steps < 3000
    ck = short.checkpoints.before(short.steps)
    (rest,) = simulate(
        [replace(lane, start=ck)], record_every=5, checkpoint_every=100, stop_after_slip_s=0.5
    )
    _assert_same_run(short, rest)


def test_a_chain_of_restarts_shares_the_earlier_rows_and_leaves_them_unchanged() -> None:
    ref = _piecewise_constant(_HARD, 600)
    changed = _piecewise_constant(np.vstack([_HARD[:3], [[2.0, -1.0, 0.5]], _HARD[4:]]), 600)
    (old,) = simulate([_hard_lane(ref)], record_every=5, checkpoint_every=100)
    before = {name: getattr(old, name).copy() for name in _SERIES}
    (truth,) = simulate([_hard_lane(changed)], record_every=5, checkpoint_every=100)
    (mid,) = simulate(
        [replace(_hard_lane(changed), start=old.checkpoints.before(1850))],
        record_every=5,
        checkpoint_every=100,
    )
    # A restart of the restart, later: its rows before cycle 2500 come from both earlier runs.
    (last,) = simulate(
        [replace(_hard_lane(changed), start=mid.checkpoints.before(2550))],
        record_every=5,
        checkpoint_every=100,
    )
    assert last.first_cycle == 2500
    _assert_same_run(truth, last)
    # The earlier rows are the first run's and the restart's, not copies of them ...
    assert np.shares_memory(last.rows.blocks[0], old.rows.blocks[0])
    assert np.shares_memory(last.rows.blocks[1], mid.rows.blocks[-1])
    assert not any(block.flags.writeable for block in last.rows.blocks)
    # ... and reading and restarting from them changed nothing of the first run.
    for name in _SERIES:
        np.testing.assert_array_equal(getattr(old, name), before[name], err_msg=name)
    assert old.rows.size == old.t.size == old.steps // 5  # cycles 0, 5, ..., steps - 5
    for k in (0, 359, 360, 499, 500, 599):  # either side of the blocks' seams (cycles 1800, 2500)
        np.testing.assert_array_equal(last.rows.row(k)[1:4], truth.pose[k])
    with pytest.raises(IndexError):
        last.rows.row(600)


def test_a_restart_given_only_the_reference_from_its_cycle_on_is_the_same_run() -> None:
    ref = _piecewise_constant(_HARD, 600)
    (full,) = simulate([_hard_lane(ref)], record_every=5, checkpoint_every=100)
    ck = full.checkpoints.before(1234)
    for first in (ck.cycle, 1000):
        tail = Reference(ref.dt_s, ref.pose[first:], ref.velocity[first:], ref.accel[first:])
        lane = replace(_hard_lane(tail), start=ck, reference_from=first)
        assert lane.steps == full.steps
        (rest,) = simulate([lane], record_every=5, checkpoint_every=100)
        _assert_same_run(full, rest)
        (short,) = simulate([replace(lane, n_steps=2500)], record_every=5)
        assert short.steps == 2500 and short.t[-1] == full.t[499]
    with pytest.raises(ValueError, match="needs a start"):
        replace(_hard_lane(tail), reference_from=1000)
    with pytest.raises(ValueError, match="before its reference begins"):
        replace(_hard_lane(tail), start=ck, reference_from=1300)
    with pytest.raises(ValueError, match="reference_from"):
        replace(_hard_lane(tail), start=ck, reference_from=-1)
    with pytest.raises(ValueError, match="covers 2000 control cycles .* after cycle 1000"):
        replace(_hard_lane(tail), start=ck, reference_from=1000, n_steps=3001)


def test_a_restart_on_a_changed_suffix_is_the_full_run_on_the_changed_reference() -> None:
    ref = _piecewise_constant(_HARD, 600)
    # The fourth segment changed: the same rows before cycle 1800, others after it.
    changed = _piecewise_constant(np.vstack([_HARD[:3], [[2.0, -1.0, 0.5]], _HARD[4:]]), 600)
    first = int(np.flatnonzero(np.any(changed.accel != ref.accel, axis=1))[0])
    assert first == 1800 and np.array_equal(changed.pose[:1801], ref.pose[:1801])
    (old,) = simulate([_hard_lane(ref)], record_every=5, checkpoint_every=100)
    (truth,) = simulate([_hard_lane(changed)], record_every=5, checkpoint_every=100)
    ck = old.checkpoints.before(1850)
    assert ck.cycle == 1800
    (rest,) = simulate(
        [replace(_hard_lane(changed), start=ck)], record_every=5, checkpoint_every=100
    )
    _assert_same_run(truth, rest)
    assert not np.array_equal(old.pose, truth.pose)  # the change mattered


def test_checkpoint_misuse_is_a_value_error() -> None:
    lane = Lane(_circle(300))
    (full,) = simulate([lane], record_every=5, checkpoint_every=50)
    ck = full.checkpoints.before(120)
    assert full.checkpoints.before(20) is None  # none after cycle 0 yet: start at rest
    with pytest.raises(ValueError, match="record_every"):
        simulate([replace(lane, start=ck)], record_every=3)
    with pytest.raises(ValueError, match="cycle 100"):
        replace(lane, start=ck, n_steps=100)
    with pytest.raises(ValueError, match="checkpoint_every"):
        simulate([lane], checkpoint_every=-1)
    with pytest.raises(ValueError, match="Checkpoint"):
        replace(lane, start=full)
