"""The seed's closed-loop claims (issue 3) on the compiled simulator.

- ``seed-turns`` with the burden: rfpt6 (tuned) tracks position and orientation at least 5× better
  (RMS) than PID.
- PID alone is stable: its gains satisfy Routh–Hurwitz, and on a slow run the error stays bounded
  and does not grow.
- ``ram-horn``: the run completes; position and orientation errors peak at the critical point
  and then relax.
- Determinism: the same inputs give bit-identical summaries, whatever else runs beside them.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dynamics.control import PRESETS
from dynamics.experiments import Experiment, ExperimentError, run_experiment, run_experiments
from dynamics.plant import Burden
from dynamics.simulate import simulate
from dynamics.trajectories import RamHorn


@pytest.fixture(scope="module")
def seed_turns_runs():
    """PID, rfpt5 and rfpt6 (tuned) on seed-turns with the burden, one simulation call."""
    kinds = ("pid", "rfpt5", "rfpt6")
    runs = run_experiments([Experiment(scenario="seed-turns", controller=k) for k in kinds])
    return {run.experiment.controller: run.result for run in runs}


@pytest.fixture(scope="module")
def ram_horn_runs():
    kinds = ("pid", "rfpt5", "rfpt6")
    runs = run_experiments([Experiment(scenario="ram-horn", controller=k) for k in kinds])
    return {run.experiment.controller: run.result for run in runs}


def test_rfpt6_tuned_beats_pid_fivefold_on_seed_turns_with_the_burden(seed_turns_runs):
    pid, rfpt6 = seed_turns_runs["pid"], seed_turns_runs["rfpt6"]
    assert pid.completed and rfpt6.completed
    assert rfpt6.rms_position_error_m <= 0.2 * pid.rms_position_error_m
    assert rfpt6.rms_orientation_error_rad <= 0.2 * pid.rms_orientation_error_rad
    # PID's error is the burden's doing, not a numerical floor: it is well above RFPT's.
    assert pid.rms_position_error_m > 1e-3


def test_rfpt5_tuned_also_beats_pid(seed_turns_runs):
    pid, rfpt5 = seed_turns_runs["pid"], seed_turns_runs["rfpt5"]
    assert rfpt5.rms_position_error_m <= 0.2 * pid.rms_position_error_m
    assert rfpt5.rms_orientation_error_rad <= 0.2 * pid.rms_orientation_error_rad


def test_the_burden_is_what_pid_fails_to_reject():
    with_burden, without = run_experiments(
        [Experiment(controller="pid", burden=b, duration_s=4.0) for b in (True, False)]
    )
    assert without.result.rms_position_error_m < 0.1 * with_burden.result.rms_position_error_m
    assert without.result.max_spring_force_n == 0.0


def test_pid_gains_are_hurwitz():
    # Error dynamics of the kinematic law on a double integrator: s³ + D s² + P s + I = 0.
    g = PRESETS["tuned"]
    roots = np.roots([1.0, g["d_gain_s1"], g["p_gain_s2"], g["i_gain_s3"]])
    assert np.all(roots.real < 0.0)


def test_pid_alone_is_stable_on_a_slow_trajectory():
    run = run_experiment(
        Experiment(scenario="seed-turns", controller="pid", speed=0.5, duration_s=40.0)
    )
    r = run.result
    assert r.completed and r.rollover_time_s is None and not r.diverged
    t, err = r.t, r.position_error_m
    second_quarter = err[(t >= 10.0) & (t < 20.0)].max()
    last_quarter = err[t >= 30.0].max()
    assert r.max_position_error_m < 0.02  # bounded: 2 cm on a path with 0.3 m turns
    assert last_quarter < 2.0 * second_quarter  # and not growing
    assert np.abs(r.orientation_error_rad).max() < 0.05


def test_ram_horn_completes_and_errors_peak_at_the_critical_point(ram_horn_runs):
    t_c = RamHorn().critical_time_s
    for kind, r in ram_horn_runs.items():
        assert r.completed and r.rollover_time_s is None, kind
        t = r.t
        t_pos = t[np.argmax(r.position_error_m)]
        t_ori = t[np.argmax(np.abs(r.orientation_error_rad))]
        # The yaw swing is centred on t_c with a 0.3 s width; the burden answers within a
        # fraction of its 0.77 s period.
        assert t_c - 0.5 <= t_pos <= t_c + 1.0, (kind, t_pos, t_c)
        assert t_c - 0.5 <= t_ori <= t_c + 1.0, (kind, t_ori, t_c)
        # The start-up ramp is milder than the critical point.
        start = t < t_c - 1.0
        assert r.position_error_m[start].max() < 0.7 * r.position_error_m.max(), kind


def _window_max(r, values, lo, hi):
    m = (r.t >= lo) & (r.t < hi)
    return np.abs(values[m]).max()


def test_ram_horn_errors_relax_after_the_critical_point(ram_horn_runs):
    t_c = RamHorn().critical_time_s
    for kind, r in ram_horn_runs.items():
        late_ori = _window_max(r, r.orientation_error_rad, t_c + 3.0, np.inf)
        assert late_ori < 0.2 * np.abs(r.orientation_error_rad).max(), kind
        # The position error keeps falling after the vehicle has left the critical point.
        assert _window_max(r, r.position_error_m, t_c + 3.0, np.inf) < _window_max(
            r, r.position_error_m, t_c + 1.0, t_c + 2.0
        ), kind
    pid = ram_horn_runs["pid"]
    assert (
        _window_max(pid, pid.position_error_m, t_c + 3.0, np.inf) < 0.5 * pid.max_position_error_m
    )


@pytest.mark.xfail(
    strict=True,
    reason="not reproduced: under RFPT the residual position error follows the burden's ringing "
    "(zeta = c / (2 sqrt(k m)) = 0.02, envelope time 2m/c = 6 s), so 3-4 s after the critical "
    "point it is still ~60 % of its peak rather than 'quickly relaxed' (docs/controllers.md)",
)
@pytest.mark.parametrize("kind", ["rfpt5", "rfpt6"])
def test_ram_horn_rfpt_position_error_relaxes_quickly(ram_horn_runs, kind):
    r = ram_horn_runs[kind]
    t_c = RamHorn().critical_time_s
    assert _window_max(r, r.position_error_m, t_c + 3.0, np.inf) < 0.5 * r.max_position_error_m


def test_ram_horn_rfpt_relaxes_quickly_once_the_burden_is_damped():
    # The mechanism behind the xfail above: with 4× the drag (zeta ≈ 0.08) the same run relaxes.
    t_c = RamHorn().critical_time_s
    run = run_experiment(
        Experiment(scenario="ram-horn", controller="rfpt6", burden_params=Burden(drag_nspm=20.0))
    )
    r = run.result
    assert _window_max(r, r.position_error_m, t_c + 3.0, np.inf) < 0.5 * r.max_position_error_m


def test_same_inputs_give_bit_identical_summaries():
    exps = [
        Experiment(scenario="lissajous", controller="rfpt6", duration_s=2.0),
        Experiment(scenario="ram-horn", controller="rfpt5", preset="seed", duration_s=2.0),
    ]
    first = [run.result.summary() for run in run_experiments(exps)]
    second = [run.result.summary() for run in run_experiments(exps)]
    assert first == second
    # A lane's outcome does not depend on its neighbours, their order, or threading.
    alone = run_experiment(exps[1]).result.summary()
    assert alone == first[1]
    reordered = run_experiments([exps[1], Experiment(controller="pid", duration_s=1.0)])
    assert reordered[0].result.summary() == first[1]
    serial = simulate([e.lane() for e in exps], parallel=False)
    assert [s.summary() for s in serial] == first


def test_summary_is_json_serialisable():
    # contracts.md: ``LaneResult.summary() -> dict`` is JSON-ready.
    summary = run_experiment(Experiment(duration_s=0.5)).result.summary()
    json.dumps(summary, allow_nan=False)


def test_experiment_rejects_bad_settings():
    with pytest.raises(ValueError, match="model_mass_scale"):
        Experiment(model_mass_scale=-1.0)
    with pytest.raises(ExperimentError, match="unknown scenario"):
        run_experiment(Experiment(scenario="figure-eight"))
    with pytest.raises(ExperimentError, match="controller kind"):
        run_experiment(Experiment(controller="lqr"))
    with pytest.raises(ExperimentError, match="no experiments"):
        run_experiments([])


def test_the_tuned_preset_is_the_sweeps_choice():
    # The tuned position A comes from bench/tune_rfpt.py (docs/controllers.md), not by hand.
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / "tune_rfpt.py"
    spec = importlib.util.spec_from_file_location("tune_rfpt", path)
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    out = tune.sweep()
    assert out["chosen_a_pos_s2pm"] == PRESETS["tuned"]["a_pos_s2pm"]
    assert tune.in_basin(out["chosen_a_pos_s2pm"])
    # The literal seed value is in the sweep and is far worse than the choice.
    rows = {(r["controller"], r["a_pos_s2pm"]): r for r in out["rows"]}
    literal = rows[("rfpt6", PRESETS["seed"]["a_pos_s2pm"])]
    assert (
        literal["worst_rms_position_error_m"]
        > 100 * out["best_rfpt6"]["worst_rms_position_error_m"]
    )
