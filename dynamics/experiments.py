"""The seed's experiments: a scenario, a controller and a plant, run as lanes of one simulation.

An ``Experiment`` names everything a closed-loop run depends on (scenario and speed, controller kind
and preset, gain overrides, burden on/off, the controller's model error, duration, control period);
``run_experiments`` builds one ``Lane`` per experiment and runs them all in a single compiled call.
The CLI (`omniplan simulate`), the benchmarks and the tests share this one path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from dynamics.control import ControllerSpec
from dynamics.plant import Burden, Plant
from dynamics.reference import Reference
from dynamics.simulate import Lane, LaneResult, simulate
from dynamics.trajectories import NominalTrajectory, sample_reference, scenario
from dynamics.vehicle import Vehicle

#: Controller kinds the experiments compare (the feed-forward kind exists for loop tests only).
CONTROLLER_KINDS = ("pid", "rfpt5", "rfpt6")
PRESET_NAMES = ("seed", "tuned")


class ExperimentError(ValueError):
    """An experiment that cannot be set up; the message says which setting to change."""


@dataclass(frozen=True)
class Experiment:
    """One closed-loop run of the seed's experiments.

    Attributes:
        scenario: trajectory name (``seed-turns``, ``ram-horn``, ``lissajous``).
        controller: ``pid``, ``rfpt5`` or ``rfpt6`` (``feedforward`` also accepted).
        preset: gain preset, ``tuned`` or ``seed``.
        burden: whether the coupled burden is attached to the exact plant.
        burden_params: the burden when attached (DESIGN §2 defaults: 15 kg on wheel A).
        speed: time scale of the scenario (dimensionless, > 0).
        duration_s: run length (s); ``None`` covers the scenario's natural run at this speed.
        model_mass_scale: mass/inertia scale of the controller's approximate model (1 = exact
            nominal vehicle; 0.8 = 20 % identification error).
        gains: gain overrides as ``(name, value)`` pairs (``ControllerSpec`` attribute names).
        vehicle: the exact vehicle of the plant.
        dt_s: control and integration period (s).
    """

    scenario: str = "seed-turns"
    controller: str = "rfpt6"
    preset: str = "tuned"
    burden: bool = True
    burden_params: Burden = field(default_factory=Burden)
    speed: float = 1.0
    duration_s: float | None = None
    model_mass_scale: float = 1.0
    gains: tuple[tuple[str, float], ...] = ()
    vehicle: Vehicle = field(default_factory=Vehicle)
    dt_s: float = 1e-3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.model_mass_scale) and self.model_mass_scale > 0.0):
            raise ExperimentError(
                f"model_mass_scale must be a finite positive number, got {self.model_mass_scale!r}"
            )

    def trajectory(self) -> NominalTrajectory:
        """The nominal trajectory of this experiment."""
        return scenario(self.scenario, speed=self.speed)

    def reference(self) -> Reference:
        """The trajectory sampled at ``dt_s`` over ``duration_s``."""
        return sample_reference(self.trajectory(), self.duration_s, self.dt_s)

    def controller_spec(self) -> ControllerSpec:
        """The controller with its approximate model and any gain overrides."""
        model = self.vehicle.scaled(self.model_mass_scale)
        spec = ControllerSpec.from_preset(self.controller, self.preset, model)
        return spec.with_gains(**dict(self.gains)) if self.gains else spec

    def plant(self) -> Plant:
        """The exact world: the vehicle and, if asked, the coupled burden."""
        return Plant(self.vehicle, self.burden_params if self.burden else None)

    def lane(self) -> Lane:
        """The simulation lane of this experiment."""
        return Lane(self.reference(), self.controller_spec(), self.plant())

    def label(self) -> str:
        """A short human-readable description."""
        burden = "burden" if self.burden else "no burden"
        extra = "".join(f", {k}={v:g}" for k, v in self.gains)
        return (
            f"{self.scenario} ×{self.speed:g}, {self.controller} ({self.preset}{extra}), {burden}"
        )


@dataclass(frozen=True)
class ExperimentRun:
    """An experiment, the reference it tracked and the simulation's result."""

    experiment: Experiment
    reference: Reference
    result: LaneResult


def run_experiments(
    experiments: Sequence[Experiment], record_every: int = 10
) -> list[ExperimentRun]:
    """Run experiments as lanes of one simulation call (rollover stops a lane).

    Args:
        experiments: the runs; all must share ``dt_s``.
        record_every: decimation of the recorded series (summaries use every step).
    """
    if not experiments:
        raise ExperimentError("no experiments to run")
    try:
        lanes = [exp.lane() for exp in experiments]
    except ValueError as exc:
        raise ExperimentError(str(exc)) from exc
    results = simulate(lanes, record_every=record_every, stop_on_rollover=True)
    return [
        ExperimentRun(exp, lane.reference, res)
        for exp, lane, res in zip(experiments, lanes, results, strict=True)
    ]


def run_experiment(experiment: Experiment, record_every: int = 10) -> ExperimentRun:
    """Run a single experiment."""
    return run_experiments([experiment], record_every)[0]
