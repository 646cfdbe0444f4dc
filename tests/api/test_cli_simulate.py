"""``omniplan simulate`` via CliRunner: JSON shape, readable summary, PNG plot, bad input."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from api.cli import app

runner = CliRunner()

DESIGN_KEYS = {
    "rms_position_error_m",
    "max_position_error_m",
    "rms_orientation_error_rad",
    "min_vertical_force_n",
    "rollover_time_s",
}


def _run(*args: str):
    return runner.invoke(app, ["simulate", *args])


@pytest.mark.parametrize(
    "args",
    [
        ("--controller", "rfpt6"),
        ("--scenario", "ram-horn", "--controller", "pid", "--no-burden", "--speed", "1.5"),
        ("--scenario", "lissajous", "--controller", "rfpt5", "--preset", "seed"),
    ],
)
def test_json_is_one_object_with_the_design_keys(args):
    result = _run(*args, "--duration", "1.5", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)  # exactly one JSON object, nothing else on stdout
    assert summary.keys() >= DESIGN_KEYS
    for key in DESIGN_KEYS - {"rollover_time_s"}:
        assert isinstance(summary[key], float) and math.isfinite(summary[key])
    assert summary["rollover_time_s"] is None or isinstance(summary["rollover_time_s"], float)
    assert summary["duration_s"] == pytest.approx(1.5)
    # Position errors are norms: the RMS cannot exceed the max.
    assert 0.0 <= summary["rms_position_error_m"] <= summary["max_position_error_m"]
    # A vehicle that stands on its wheels for 1.5 s carries its weight: forces stay positive and
    # below the total weight.
    assert 0.0 < summary["min_vertical_force_n"] < 240.0 * 9.81


def test_json_reflects_the_options():
    result = _run("--scenario", "lissajous", "--controller", "pid", "--no-burden", "--json",
                  "--duration", "0.5", "--speed", "2")  # fmt: skip
    summary = json.loads(result.stdout)
    assert summary["scenario"] == "lissajous"
    assert summary["controller"] == "pid"
    assert summary["burden"] is False
    assert summary["speed"] == 2.0


def test_the_burden_option_changes_the_outcome():
    with_burden = json.loads(_run("--duration", "2", "--json").stdout)
    without = json.loads(_run("--duration", "2", "--no-burden", "--json").stdout)
    assert with_burden["max_spring_force_n"] > 0.0
    assert without["max_spring_force_n"] == 0.0


def test_readable_summary_without_json():
    result = _run("--duration", "1")
    assert result.exit_code == 0, result.output
    assert "RMS position error" in result.stdout
    assert "rollover onset" in result.stdout
    with pytest.raises(json.JSONDecodeError):
        json.loads(result.stdout)


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "run.png"
    result = _run("--scenario", "ram-horn", "--duration", "1", "--plot", str(out), "--json")
    assert result.exit_code == 0, result.output
    json.loads(result.stdout)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    with Image.open(out) as image:
        width, height = image.size
    assert height > width > 500  # four rows of two panels


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--speed", "-1"), "speed"),
        (("--speed", "nan"), "speed"),
        (("--duration", "0"), "duration"),
        (("--duration", "1e7"), "samples"),
        (("--scenario", "figure-eight"), "figure-eight"),
        (("--controller", "lqr"), "lqr"),
        (("--plot", "out.jpg"), ".png"),
        (("--model-mass-scale", "0"), "model_mass_scale"),
    ],
)
def test_bad_input_is_a_usage_error_with_a_reason(args, needle):
    result = _run(*args)
    assert result.exit_code == 2
    assert needle in result.output
    assert "Traceback" not in result.output


def test_plot_power_matches_the_simulators_own_power():
    # Two independent computations of Σ F_f,i · v_rim,i: the plot's (dynamics.limits rim-speed
    # coefficients on the recorded twist) and the compiled loop's.
    import numpy as np

    from api.plot_simulation import drive_power_w
    from dynamics.experiments import Experiment, run_experiment

    run = run_experiment(Experiment(scenario="lissajous", duration_s=2.0))
    power = drive_power_w(run.experiment.vehicle, run.result)
    np.testing.assert_allclose(power, run.result.power_w, rtol=1e-9, atol=1e-9)
    assert np.abs(power).max() > 10.0
