"""``omniplan simulate``: one closed-loop run of the seed's experiments, summarised or plotted."""

from __future__ import annotations

import json
import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from api.cli.options import flag


class ScenarioName(StrEnum):
    """Nominal trajectories (``dynamics.trajectories``)."""

    seed_turns = "seed-turns"
    ram_horn = "ram-horn"
    lissajous = "lissajous"


class ControllerName(StrEnum):
    """Controllers compared by the seed."""

    pid = "pid"
    rfpt5 = "rfpt5"
    rfpt6 = "rfpt6"


class PresetName(StrEnum):
    """Gain presets (``dynamics.control.PRESETS``)."""

    tuned = "tuned"
    seed = "seed"


def _json_ready(value: object) -> object:
    """Summary values as plain JSON (NaN/inf would not be valid JSON; they become null)."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item"):
        return _json_ready(value.item())
    return value


def _print_summary(label: str, summary: dict, plot: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    def fmt(key: str, unit: str, digits: int = 4) -> str:
        value = summary.get(key)
        if value is None:
            return "none"
        if isinstance(value, bool):
            return "yes" if value else "no"
        return f"{value:.{digits}g} {unit}".rstrip()

    table = Table(title=label, show_header=False)
    rows = [
        ("completed", fmt("completed", "")),
        ("RMS position error", fmt("rms_position_error_m", "m")),
        ("max position error", fmt("max_position_error_m", "m")),
        ("RMS orientation error", fmt("rms_orientation_error_rad", "rad")),
        ("min vertical force", fmt("min_vertical_force_n", "N")),
        ("  at", fmt("min_vertical_force_time_s", "s")),
        ("first F_z < F_safe", fmt("f_safe_breach_time_s", "s")),
        ("rollover onset", fmt("rollover_time_s", "s")),
        ("slip time", fmt("slip_time_s", "s")),
        ("drive energy", fmt("energy_j", "J")),
    ]
    for name, text in rows:
        table.add_row(name, text)
    console = Console()
    console.print(table)
    if plot is not None:
        console.print(f"plot written to {plot}")


ScenarioOption = Annotated[ScenarioName, typer.Option("--scenario", help="Nominal trajectory.")]
ControllerOption = Annotated[
    ControllerName,
    typer.Option("--controller", help="pid, or RFPT adaptive variant (5) or (6)."),
]
PresetOption = Annotated[
    PresetName,
    typer.Option(
        "--preset",
        help="tuned (position A re-expressed for accelerations) or seed (the paper's values).",
    ),
]
BurdenOption = Annotated[
    bool, flag("--burden/--no-burden", help="Attach the coupled 15 kg burden to wheel A.")
]
SpeedOption = Annotated[float, typer.Option("--speed", help="Time scale of the trajectory (> 0).")]
DurationOption = Annotated[
    float | None,
    typer.Option("--duration", help="Run length in s (default: the scenario's natural run)."),
]
ModelMassScaleOption = Annotated[
    float,
    typer.Option(
        "--model-mass-scale", help="Mass scale of the controller's model (0.8 = 20 % error)."
    ),
]
JsonOption = Annotated[bool, flag("--json", help="Print the summary as one JSON object.")]
PlotOption = Annotated[
    Path | None, typer.Option("--plot", help="Write the seed-style figure (PNG).")
]


def simulate_command(
    scenario: ScenarioOption = ScenarioName.seed_turns,
    controller: ControllerOption = ControllerName.rfpt6,
    preset: PresetOption = PresetName.tuned,
    burden: BurdenOption = True,
    speed: SpeedOption = 1.0,
    duration: DurationOption = None,
    model_mass_scale: ModelMassScaleOption = 1.0,
    as_json: JsonOption = False,
    plot: PlotOption = None,
) -> None:
    """Simulate the vehicle under a controller tracking a nominal trajectory."""
    from dynamics.experiments import Experiment, run_experiment

    if plot is not None and plot.suffix.lower() != ".png":
        raise typer.BadParameter(f"--plot must name a .png file, got {plot}")
    try:
        experiment = Experiment(
            scenario=scenario.value,
            controller=controller.value,
            preset=preset.value,
            burden=burden,
            speed=speed,
            duration_s=duration,
            model_mass_scale=model_mass_scale,
        )
        run = run_experiment(experiment)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None

    if plot is not None:
        from api.plot_simulation import plot_simulation

        plot_simulation(plot, run.reference, run.result, experiment.vehicle, experiment.label())

    summary = dict(run.result.summary())
    summary.update(
        scenario=experiment.scenario,
        controller=experiment.controller,
        preset=experiment.preset,
        burden=experiment.burden,
        speed=experiment.speed,
        duration_s=run.reference.duration_s,
    )
    summary = _json_ready(summary)
    if as_json:
        typer.echo(json.dumps(summary, allow_nan=False))
    else:
        _print_summary(experiment.label(), summary, plot)


def register(app: typer.Typer) -> None:
    """Add ``simulate`` to the ``omniplan`` CLI."""
    app.command("simulate")(simulate_command)
