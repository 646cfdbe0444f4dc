"""Closed-loop verification of one speed profile: the criterion, and the runs that judge it.

A profile is only a lower bound on the traversal time: it assumes the vehicle follows it exactly.
Here the exact plant (burden on by default, traction saturation) is driven along it by the adaptive
controller (``rfpt6`` ``tuned`` with the approximate model, via ``dynamics.simulate``). The run
passes when

- the vehicle never rolls over and every vertical force stays at or above F_safe,
- the wheels slip (traction saturation) for less than ``slip_tolerance_s`` in total,
- the tracking error stays below the local clearance of the path (the distance from the path to
  the edge of the useful territory; the E-zone already holds R + σ, so nothing else is deducted),
- the vehicle's operating limits hold up to ``LIMIT_TOLERANCE``: speed, yaw rate, and traction
  use (|F_f| / μ F_z) at most the traction fraction (when it is below 1; at 1 the slip rule
  above is the limit).

Every perturbation scenario of a robust plan runs as a lane of one ``simulate`` call. A run may
start from the stored state of the run of another profile it refines, just before its reference
departs from that run's (``dynamics.simulate.Checkpoint``, ``verify_many``'s ``parents``): the
verdict is still that of one closed-loop run from start to goal, bit for bit.

Where a profile fails, the tightening searches re-solve it (``planner.verify.local``,
``planner.verify.sweep``, ``planner.verify.uniform``) and branch and bound picks the fastest
verified route (``planner.verify.branch``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np
from annotated_types import Interval

from dynamics.control import ControllerSpec
from dynamics.plant import Burden, Plant
from dynamics.reference import Reference
from dynamics.simulate import R_POSE, Checkpoint, Lane, LaneResult, simulate
from dynamics.vehicle import Vehicle
from planner.constraints import check_fields
from planner.speed.profile import Profile

#: Relative overshoot of the operating limits a closed-loop run may show (tracking corrections
#: ride on the planned motion, which keeps the limits exactly).
LIMIT_TOLERANCE = 0.05

#: Control cycles between two loop states a verification run stores (0.1 s at 1 ms): a trial
#: refining a run starts from the last one before its reference departs from that run's.
CHECKPOINT_EVERY = 100

#: A clearance function: arc lengths (m, Shape (N,)) → distance to the territory edge (m, (N,)).
ClearanceFn = Callable[[np.ndarray], np.ndarray]


#: The wheel (0, 1, 2 for A, B, C) a scenario's burden is tied to.
BurdenWheel = Annotated[int, Interval(ge=0, le=2)]
#: The controller's model mass relative to the true vehicle (1 = exact).
ModelMassScale = Annotated[float, Interval(ge=0.2, le=5.0)]


@dataclass(frozen=True)
class Scenario:
    """One perturbation of the exact world the plan must survive.

    Each field declares what it accepts in its annotation, checked on construction
    (``planner.constraints``, ``ValueError`` naming the field) and read by the HTTP boundary's
    schema; ``PlanOptions`` declares its nominal scenario's fields with the same types.

    Attributes:
        name: label for reports.
        burden: whether the coupled burden is attached.
        burden_wheel: 0, 1, 2 for A, B, C.
        model_mass_scale: the controller's model mass relative to the true vehicle (e.g. 0.8).
    """

    name: str = "nominal"
    burden: bool = True
    burden_wheel: BurdenWheel = 0
    model_mass_scale: ModelMassScale = 1.0

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class VerifySettings:
    """How a profile is verified and tightened.

    Attributes:
        controller_kind, controller_preset: the controller (``dynamics.control.ControllerSpec``).
        scenarios: worlds every verified profile must pass (one lane each); the nominal one by
            default.
        slip_tolerance_s: largest total traction-saturation time that still passes (s).
        dt_s: control period of the simulation (s).
        hold_s: time the reference rests at the goal after arriving (s), so settling is checked.
        record_every: decimation of the recorded series used to locate failures.
        max_iterations: rounds of local tightening (or of uniform bisection) before giving up.
        shrink: factor applied to the uniform τ per bracketing step (``verify_uniform``).
        window_m: half-width of the tightening window at rest (m); it grows by
            ``window_time_s`` × the local speed.
        window_time_s: see ``window_m`` (s).
        min_tightening: smallest τ tried; below it the candidate has no safe speed.
        reference_table_ds_m: spacing of the path table the references are interpolated from
            (m; ``None`` = exact evaluation at every control cycle). 1 cm: on the example's
            paths the reference then differs from the exact one by at most 25 µm in position,
            0.66 mm/s in velocity and 0.011 m/s² in acceleration (0.11 % of its largest, 9.6),
            far below the tracking errors judged; the 5 mm table's were 6 µm, 0.16 mm/s and
            0.002 m/s². The table was the largest cost after the runs (5 mm: 48 ms of the
            example plan's 368 ms verification under cProfile); verification CPU with 1 cm
            instead of 5 mm, 3 runs each at load 7: example 0.166 → 0.134 s, 0.55 km route
            0.472 → 0.382 s, 1.40 km route 1.106 → 1.157 s (within the noise there).
        bisect_tolerance: relative width at which the bisections on a tightening factor stop
            (the same for the local window factor and the uniform baseline).
        refine_time_tolerance: the local bisection also stops once the passing profile is at
            most this fraction slower than the failing one: every factor between them gives a
            time between theirs (a tighter τ is never faster), so no probe could gain more.
            On a long route a window's tightening changes the total time by far less than
            the factor does, and probing it was most of the verification's simulations.
        reference_shaping_s: the tightening searches verify (and return) their profiles
            shaped by a moving average of this width (s; ``Profile.shaped``): the path
            acceleration ramps over it at switches instead of stepping within one control
            cycle, which the adaptive controller overshoots. The shaped motion arrives this
            much later; the unshaped profile's time stays the lower bound. 0 = unshaped.
        settle_s: a sweep's trial runs this long after its site's window (s) before it is
            judged; what fails later is the next site's.
    """

    controller_kind: str = "rfpt6"
    controller_preset: str = "tuned"
    scenarios: tuple[Scenario, ...] = (Scenario(),)
    slip_tolerance_s: float = 0.02
    dt_s: float = 1e-3
    hold_s: float = 0.5
    record_every: int = 5
    max_iterations: int = 10
    shrink: float = 0.8
    window_m: float = 0.75
    window_time_s: float = 0.5
    min_tightening: float = 0.02
    reference_table_ds_m: float | None = 0.01
    bisect_tolerance: float = 0.02
    refine_time_tolerance: float = 0.002
    reference_shaping_s: float = 0.02
    settle_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ValueError("at least one verification scenario is needed")
        if not (0.0 < self.shrink < 1.0):
            raise ValueError(f"shrink must lie in (0, 1), got {self.shrink!r}")
        if not (math.isfinite(self.refine_time_tolerance) and self.refine_time_tolerance >= 0.0):
            raise ValueError(
                f"refine_time_tolerance must be >= 0, got {self.refine_time_tolerance!r}"
            )
        if not (math.isfinite(self.reference_shaping_s) and self.reference_shaping_s >= 0.0):
            raise ValueError(f"reference_shaping_s must be >= 0, got {self.reference_shaping_s!r}")
        if not (math.isfinite(self.slip_tolerance_s) and self.slip_tolerance_s >= 0.0):
            raise ValueError(f"slip_tolerance_s must be >= 0, got {self.slip_tolerance_s!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations!r}")


@dataclass(frozen=True)
class Verdict:
    """The outcome of simulating one profile in every scenario.

    Attributes:
        passed: all scenarios passed.
        reasons: why it failed (empty when passed), one sentence each.
        min_vertical_force_n: smallest vertical force over all scenarios (N).
        min_vertical_force_time_s: when (s); ``min_vertical_force_xy``: where (x, y) in m.
        slip_time_s: largest total slip time over the scenarios (s).
        max_traction_use: largest |F_f| / (μ F_z) over the scenarios.
        max_tracking_error_m: largest position error (m).
        min_clearance_margin_m: smallest (local clearance − tracking error) over the run (m).
        fail_s: arc lengths (m) where something failed, for local tightening.
        results: the simulation of each scenario, in order.
        reference: the reference the runs tracked, of ``profile``, under ``settings`` (all
            ``None`` once the search is done with them), from control cycle
            ``reference_from`` on: runs started from a parent's checkpoints read nothing
            before it.
        partial: the runs were ended before the end of the reference (``verify_many``'s
            ``until_s``): ``passed`` then only says that nothing failed up to there.
    """

    passed: bool
    reasons: tuple[str, ...]
    min_vertical_force_n: float
    min_vertical_force_time_s: float
    min_vertical_force_xy: tuple[float, float]
    slip_time_s: float
    max_traction_use: float
    max_tracking_error_m: float
    min_clearance_margin_m: float
    fail_s: tuple[float, ...]
    results: tuple[LaneResult, ...] = field(repr=False)
    reference: Reference | None = field(default=None, repr=False, compare=False)
    partial: bool = False
    profile: Profile | None = field(default=None, repr=False, compare=False)
    settings: VerifySettings | None = field(default=None, repr=False, compare=False)
    reference_from: int = field(default=0, repr=False, compare=False)


def _lane(reference, vehicle: Vehicle, settings: VerifySettings, scenario: Scenario) -> Lane:
    controller, plant = _lane_parts(
        vehicle, settings.controller_kind, settings.controller_preset, scenario
    )
    return Lane(reference=reference, controller=controller, plant=plant)


@functools.lru_cache(maxsize=64)
def _lane_parts(
    vehicle: Vehicle, kind: str, preset: str, scenario: Scenario
) -> tuple[ControllerSpec, Plant]:
    """The controller and the plant of a scenario's lane (pure in their frozen arguments, so
    kept: a controller's construction derives its deformation bounds from the model's
    inverse dynamics, 1-5 ms, and a search makes a lane per trial and scenario)."""
    model = (
        vehicle if scenario.model_mass_scale == 1.0 else vehicle.scaled(scenario.model_mass_scale)
    )
    # The controller's model knows nothing of the burden; F_safe and μ do not enter eq. (1).
    controller = ControllerSpec(kind=kind, preset=preset, model=model)
    burden = Burden(wheel=scenario.burden_wheel) if scenario.burden else None
    return controller, Plant(vehicle, burden)


def _judge(
    profile: Profile,
    results: Sequence[LaneResult],
    clearance: ClearanceFn,
    settings: VerifySettings,
    scenarios: Sequence[Scenario],
) -> Verdict:
    reasons: list[str] = []
    fail_t: list[float] = []
    margin = math.inf
    for scen, res in zip(scenarios, results, strict=True):
        tag = f" [{scen.name}]" if len(scenarios) > 1 else ""
        room = clearance(profile.states_at(res.t)[0]) - res.position_error_m
        margin = min(margin, float(np.min(room)) if room.size else math.inf)
        for reason, times in _breaches(profile, res, room, clearance, settings):
            reasons.append(reason + tag)
            fail_t.extend(times)
    fail_s = profile.states_at(np.asarray(fail_t, float))[0] if fail_t else np.zeros(0)
    min_fz, min_fz_t, min_xy = _lowest_vertical_force(results)
    return Verdict(
        passed=not reasons,
        reasons=tuple(dict.fromkeys(reasons)),
        min_vertical_force_n=min_fz,
        min_vertical_force_time_s=min_fz_t,
        min_vertical_force_xy=min_xy,
        slip_time_s=max(0.0, *(float(r.slip_time_s) for r in results)),
        max_traction_use=max(0.0, *(float(r.max_traction_use) for r in results)),
        max_tracking_error_m=max(0.0, *(float(r.max_position_error_m) for r in results)),
        min_clearance_margin_m=margin,
        fail_s=tuple(np.unique(np.round(fail_s, 3)).tolist()),
        results=tuple(results),
    )


def _lowest_vertical_force(
    results: Sequence[LaneResult],
) -> tuple[float, float, tuple[float, float]]:
    """The smallest vertical force over the runs (N), when (s) and where ((x, y) m)."""
    min_fz, min_fz_t, min_xy = math.inf, 0.0, (math.nan, math.nan)
    for res in results:
        if res.min_vertical_force_n < min_fz:
            min_fz = float(res.min_vertical_force_n)
            min_fz_t = float(res.min_vertical_force_time_s or 0.0)
            if res.t.size:
                # One row's pose: the whole series is assembled only when read (``LaneResult``).
                row = res.rows.row(int(np.argmin(np.abs(res.t - min_fz_t))))
                min_xy = (float(row[R_POSE]), float(row[R_POSE + 1]))
    return min_fz, min_fz_t, min_xy


def _breaches(
    profile: Profile,
    res: LaneResult,
    room: np.ndarray,
    clearance: ClearanceFn,
    settings: VerifySettings,
) -> list[tuple[str, list[float]]]:
    """What failed in one run, in the module docstring's order: (sentence, times s) each.

    ``room``: local clearance − tracking error at the recorded samples (m), Shape (K,).
    """
    f_safe = profile.vehicle.f_safe
    out: list[tuple[str, list[float]]] = []
    if (
        res.diverged
        or (not res.completed and not res.stopped_on_breach)
        or res.rollover_time_s is not None
    ):
        t_end = float(res.rollover_time_s if res.rollover_time_s is not None else res.t[-1])
        out.append((f"the vehicle tips over at t = {t_end:.2f} s", [t_end]))
    if res.min_vertical_force_n < f_safe:
        low = np.flatnonzero(res.vertical.min(axis=1) < f_safe)
        out.append(
            (
                f"vertical force {res.min_vertical_force_n:.0f} N < F_safe {f_safe:.0f} N at "
                f"t = {res.min_vertical_force_time_s:.2f} s",
                res.t[low].tolist() or [float(res.min_vertical_force_time_s or 0.0)],
            )
        )
    if res.slip_time_s > settings.slip_tolerance_s:
        slipping = np.flatnonzero(res.slipping.any(axis=1))
        times = res.t[slipping].tolist()
        if slipping.size == 0:
            # Slips shorter than the recording step: blame the most loaded instant.
            load = np.abs(res.drive).max(axis=1) / np.maximum(res.vertical.min(axis=1), 1.0)
            times = [float(res.t[int(np.argmax(load))])]
        out.append(
            (
                f"wheels slip for {res.slip_time_s:.3f} s > {settings.slip_tolerance_s:.3f} s",
                times,
            )
        )
    if res.max_position_error_m > float(np.min(clearance(profile.s))) and np.any(room < 0.0):
        out.append(
            (
                f"tracking error {res.max_position_error_m:.3f} m leaves the territory",
                res.t[room < 0.0].tolist(),
            )
        )
    return out + _operating_breaches(profile.vehicle, res)


def _operating_breaches(vehicle: Vehicle, res: LaneResult) -> list[tuple[str, list[float]]]:
    """The operating-limit breaches of one run (speed, yaw rate, traction fraction)."""
    op = vehicle.operating
    tol = 1.0 + LIMIT_TOLERANCE
    checks = [
        ("speed", np.hypot(res.velocity[:, 0], res.velocity[:, 1]), op.speed_cap_mps, "m/s"),
        ("yaw rate", np.abs(res.velocity[:, 2]), op.yaw_rate_cap_radps, "rad/s"),
    ]
    if op.traction_fraction < 1.0 and vehicle.mu is not None:
        use = np.abs(res.drive) / np.maximum(vehicle.mu * res.vertical, 1e-9)
        checks.append(("traction use", use.max(axis=1), op.traction_fraction, "of μ F_z"))
    out: list[tuple[str, list[float]]] = []
    for what, value, cap, unit in checks:
        over = value > cap * tol
        if value.size and np.any(over):
            out.append(
                (
                    f"{what} {float(value.max()):.3f} {unit} over the operating limit "
                    f"{cap:.3f} (+{LIMIT_TOLERANCE:.0%})",
                    res.t[over].tolist(),
                )
            )
    return out


def verify_many(
    profiles: Sequence[Profile],
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    pass_fail_only: bool = False,
    parents: Sequence[Verdict | None] | None = None,
    until_s: Sequence[float | None] | None = None,
) -> list[Verdict]:
    """Simulate every profile in every scenario in one compiled call; one verdict per profile.

    ``pass_fail_only``: the caller needs only whether each profile passes, so a lane ends at its
    first F_safe breach or once its slip exceeds the tolerance (it has failed by then); a failing
    verdict then lists the failures up to that instant only. Passing verdicts are unchanged.

    ``parents`` (per profile, or ``None``): a verdict of this search whose runs to start from,
    at their last checkpoint before the first control cycle where the two references differ.
    The verdict is the same, bit for bit, as that of runs started at rest
    (``dynamics.simulate.Checkpoint``): up to that checkpoint the parent's runs are the runs
    on this reference. ``until_s`` (per profile, or ``None``): end the runs at this time (s;
    ``None`` = at the end of the reference); such a verdict is ``partial``.
    """
    n = len(settings.scenarios)
    parents = [None] * len(profiles) if parents is None else list(parents)
    until_s = [None] * len(profiles) if until_s is None else list(until_s)
    lanes: list[Lane] = []
    refs: list[Reference] = []
    cuts: list[int | None] = []
    for prof, parent, until in zip(profiles, parents, until_s, strict=True):
        rows = int(math.ceil((prof.duration_s + settings.hold_s) / settings.dt_s)) + 1
        cut = None if until is None else int(math.ceil(until / settings.dt_s))
        cut = None if cut is None or cut >= rows - 1 else max(cut, 1)
        # A run starts before its last cycle (``Lane.start``).
        starts = _checkpoints(prof, parent, settings, (rows - 1 if cut is None else cut) - 1)
        ref, first = _reference(prof, starts, settings, cut)
        refs.append((ref, first))
        cuts.append(cut)
        for sc, ck in zip(settings.scenarios, starts, strict=True):
            # ``_checkpoints`` picks ``ck`` before the lane's last cycle (``Lane.start``).
            lane = _lane(ref, prof.vehicle, settings, sc)
            lanes.append(replace(lane, n_steps=cut, start=ck, reference_from=first))
    results = simulate(
        lanes,
        record_every=settings.record_every,
        stop_on_rollover=True,
        stop_on_breach=pass_fail_only,
        stop_after_slip_s=settings.slip_tolerance_s if pass_fail_only else None,
        checkpoint_every=CHECKPOINT_EVERY,
    )
    return [
        replace(
            _judge(prof, results[k * n : (k + 1) * n], clearance, settings, settings.scenarios),
            reference=refs[k][0],
            reference_from=refs[k][1],
            partial=cuts[k] is not None,
            profile=prof,
            settings=settings,
        )
        for k, prof in enumerate(profiles)
    ]


def _same_rows(profile: Profile, parent: Verdict, dt_s: float) -> int:
    """How many leading rows (control cycles) of ``profile``'s reference are those of the
    reference ``parent``'s runs tracked (0 when that cannot be told).

    Up to the first grid point where the two profiles differ they are the same arrays, and the
    reference at a time t (the shaped motion's moving average over [t − T, t], then the path
    table at it) is evaluated sample by sample from the profile's segments up to t only: the
    rows before the time of the last common grid point are the same, bit for bit (a test
    compares such a reference with the whole one).
    """
    old = parent.profile
    if (
        old is None
        or parent.reference is None
        or parent.reference.dt_s != dt_s
        or old.path is not profile.path
        or old.heading is not profile.heading
        or old.vehicle != profile.vehicle
        or old.shaping_s != profile.shaping_s
        or old.s.size != profile.s.size
    ):
        return 0
    differ = ~((old.s == profile.s) & (old.t == profile.t) & (old.sdot == profile.sdot))
    differ[:-1] |= old.u != profile.u
    k = int(np.argmax(differ)) if np.any(differ) else profile.s.size - 1
    if k < 1:
        return 0
    t_same = float(old.t[k - 1])
    rows = int(math.ceil(t_same / dt_s))  # rows n with n dt < t_same
    while rows > 0 and (rows - 1) * dt_s >= t_same:
        rows -= 1
    return min(rows, parent.reference_from + parent.reference.pose.shape[0])


def _checkpoints(
    profile: Profile, parent: Verdict | None, settings: VerifySettings, last: int
) -> list[Checkpoint | None]:
    """Per scenario, the checkpoint of ``parent``'s run to start ``profile``'s from (the last
    one before their references part, and at or before the run's cycle ``last``), or
    ``None`` (start at rest).

    Only a run of the same lanes can be gone on from: the parent's runs must have been made
    under the same settings (controller, scenarios, control period) and for the same vehicle
    (the plant and the controller's model), else its stored states are another system's.
    """
    none = [None] * len(settings.scenarios)
    if parent is None or parent.settings != settings:
        return none
    rows = min(_same_rows(profile, parent, settings.dt_s), last)
    starts = [
        None if r.checkpoints is None or rows < 1 else r.checkpoints.before(rows)
        for r in parent.results
    ]
    return none if any(ck is None for ck in starts) else starts


def _reference(
    profile: Profile,
    starts: Sequence[Checkpoint | None],
    settings: VerifySettings,
    cut: int | None = None,
) -> tuple[Reference, int]:
    """``profile``'s reference (up to row ``cut`` for runs ended there, ``None`` = all) and the
    control cycle of its first row: with checkpoints to start from, only the rows from the
    earliest are evaluated (the runs read none before it, ``Lane.reference_from``)."""
    args = (settings.dt_s, settings.hold_s, settings.reference_table_ds_m)
    if any(ck is None for ck in starts):
        return profile.to_reference(*args, until_row=cut), 0
    first = min(ck.cycle for ck in starts)  # before the last row, ``cut - 1`` (``verify_many``)
    return profile.to_reference(*args, from_row=first, until_row=cut), first


def verify(
    profile: Profile, clearance: ClearanceFn, settings: VerifySettings = VerifySettings()
) -> Verdict:
    """Simulate one profile in every scenario (see the module docstring for the criterion)."""
    return verify_many([profile], clearance, settings)[0]
