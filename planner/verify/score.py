"""Closed-loop verification of speed profiles, local tightening, and branch and bound over routes.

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

Where it fails, the limits are tightened *locally* (factors τ < 1 of ``planner.speed.profile`` in a
window around each failing arc length; the force limits first, the speed bounds too only when that
finds nothing) and the profile is recomputed, until it passes. The uniform speed-scale bisection
(one τ for the whole path) is kept as the baseline with the same criterion. Both verify the
profile's motion shaped by a short moving average (``VerifySettings.reference_shaping_s``), so the
controller never tracks a step of the path acceleration; that shaped motion is what they return.
Every perturbation scenario of a robust plan runs as a lane of one ``simulate`` call; the local
search tries its trial profiles one at a time, mildest first (a failing run stops at its breach,
so only a passing one runs to the end). On a long route it tightens one failure site at a time,
in arc-length order, each trial's runs starting from the stored state of the run it refines just
before the trial's reference departs from that run's (``dynamics.simulate.Checkpoint``): the
verdict returned is still one closed-loop run from start to goal, bit for bit.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Annotated

import numpy as np
from annotated_types import Interval
from scipy import ndimage

from dynamics.control import ControllerSpec
from dynamics.plant import Burden, Plant
from dynamics.reference import Reference
from dynamics.simulate import Checkpoint, Lane, LaneResult, simulate
from dynamics.vehicle import Vehicle
from planner.constraints import check_fields
from planner.speed.profile import Profile, time_optimal_profile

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
        shrink: factor applied to τ in a failing window per round.
        window_m: half-width of the tightening window at rest (m); it grows by
            ``window_time_s`` × the local speed.
        window_time_s: see ``window_m`` (s).
        min_tightening: smallest τ tried; below it the candidate has no safe speed.
        reference_table_ds_m: spacing of the path table the references are interpolated from
            (m; ``None`` = exact evaluation at every control cycle).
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
        sweep_from_s: a local search of a profile at least this long (s) tightens its failure
            sites one at a time in arc-length order (``_sweep``), each trial's run starting
            from the checkpoint before its site and ending a settling time after it; shorter
            ones tighten every failing window at once each round. On a long route failures
            lie far apart (the launch, the arrival): the windows of both made every trial's
            reference differ from the start, so every trial ran the whole route again.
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
    reference_table_ds_m: float | None = 0.005
    bisect_tolerance: float = 0.02
    refine_time_tolerance: float = 0.002
    reference_shaping_s: float = 0.02
    sweep_from_s: float = 60.0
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
        reference: the reference the runs tracked, of ``profile`` (both ``None`` once the
            search is done with them).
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


def _lane(reference, vehicle: Vehicle, settings: VerifySettings, scenario: Scenario) -> Lane:
    model = (
        vehicle if scenario.model_mass_scale == 1.0 else vehicle.scaled(scenario.model_mass_scale)
    )
    # The controller's model knows nothing of the burden; F_safe and μ do not enter eq. (1).
    controller = ControllerSpec(
        kind=settings.controller_kind, preset=settings.controller_preset, model=model
    )
    burden = Burden(wheel=scenario.burden_wheel) if scenario.burden else None
    return Lane(reference=reference, controller=controller, plant=Plant(vehicle, burden))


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
                k = int(np.argmin(np.abs(res.t - min_fz_t)))
                min_xy = (float(res.pose[k, 0]), float(res.pose[k, 1]))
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
        starts = _checkpoints(prof, parent, settings)
        rows = int(math.ceil((prof.duration_s + settings.hold_s) / settings.dt_s)) + 1
        cut = None if until is None else int(math.ceil(until / settings.dt_s))
        cut = None if cut is None or cut >= rows - 1 else max(cut, 1)
        ref = _reference(prof, parent, starts, settings, cut)
        refs.append(ref)
        cuts.append(cut)
        for sc, ck in zip(settings.scenarios, starts, strict=True):
            lane = replace(_lane(ref, prof.vehicle, settings, sc), n_steps=cut)
            lanes.append(
                replace(lane, start=ck) if ck is not None and ck.cycle < lane.steps else lane
            )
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
            reference=refs[k],
            partial=cuts[k] is not None,
            profile=prof,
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
    return min(rows, parent.reference.pose.shape[0])


def _checkpoints(
    profile: Profile, parent: Verdict | None, settings: VerifySettings
) -> list[Checkpoint | None]:
    """Per scenario, the checkpoint of ``parent``'s run to start ``profile``'s from (the last
    one before their references part), or ``None`` (start at rest)."""
    none = [None] * len(settings.scenarios)
    if parent is None:
        return none
    rows = _same_rows(profile, parent, settings.dt_s)
    starts = [
        None if r.checkpoints is None or rows < 1 else r.checkpoints.before(rows)
        for r in parent.results
    ]
    return none if any(ck is None for ck in starts) else starts


def _reference(
    profile: Profile,
    parent: Verdict | None,
    starts: Sequence[Checkpoint | None],
    settings: VerifySettings,
    cut: int | None = None,
) -> Reference:
    """``profile``'s reference (up to row ``cut`` for runs ended there, ``None`` = all): with
    checkpoints to start from, the rows before the earliest are ``parent``'s (they are the
    same, ``_same_rows``) and only the others are evaluated."""
    args = (settings.dt_s, settings.hold_s, settings.reference_table_ds_m)
    if parent is None or parent.reference is None or any(ck is None for ck in starts):
        return profile.to_reference(*args, until_row=cut)
    first = min(ck.cycle for ck in starts)
    if cut is not None and first > cut - 1:
        return profile.to_reference(*args, until_row=cut)
    rest = profile.to_reference(*args, from_row=first, until_row=cut)
    old = parent.reference
    return Reference(
        dt_s=old.dt_s,
        pose=np.concatenate([old.pose[:first], rest.pose]),
        velocity=np.concatenate([old.velocity[:first], rest.velocity]),
        accel=np.concatenate([old.accel[:first], rest.accel]),
    )


def verify(
    profile: Profile, clearance: ClearanceFn, settings: VerifySettings = VerifySettings()
) -> Verdict:
    """Simulate one profile in every scenario (see the module docstring for the criterion)."""
    return verify_many([profile], clearance, settings)[0]


@dataclass(frozen=True)
class Verified:
    """A profile that passed verification (or the last attempt, when none did).

    Attributes:
        profile: the verified (possibly tightened) profile.
        verdict: its simulation verdict.
        lower_bound_s: traversal time of the untightened profile (s).
        method: ``"local"`` or ``"uniform"``.
        iterations: verification rounds used.
        simulated_profiles: how many trial profiles were simulated.
        outpaced: the search stopped because no profile left to try could beat ``bound_s`` of
            the verification (every remaining one is slower); ``profile`` is then the last one
            tried and did not pass.
        simulated_cycles: control cycles simulated over all lanes (lanes that stop at their
            first breach count only what they ran).
        pending: the bisection still to run on a passing profile (``verify_local(...,
            defer=True)``), called with the bound (s) it may prune with; ``None`` once done.
        floor_s: with ``pending``, the time of the failing trial it starts from (s): what the
            bisection returns is never faster (a milder τ than a failing one is not tried).
    """

    profile: Profile
    verdict: Verdict
    lower_bound_s: float
    method: str
    iterations: int
    simulated_profiles: int
    outpaced: bool = False
    simulated_cycles: int = 0
    pending: Callable[[float], Verified] | None = field(default=None, repr=False, compare=False)
    floor_s: float = 0.0

    @property
    def passed(self) -> bool:
        """Whether the verified profile passed."""
        return self.verdict.passed

    @property
    def duration_s(self) -> float:
        """Traversal time of the verified profile (s)."""
        return self.profile.duration_s


class _Search:
    """One tightening search of ``base``: it simulates trial profiles (counting the profiles and
    the control cycles) and builds the ``Verified`` record that ends it.

    ``bound_s`` (branch and bound): a trial at least this slow cannot win (``slow``).
    """

    def __init__(
        self,
        base: Profile,
        clearance: ClearanceFn,
        settings: VerifySettings,
        method: str,
        bound_s: float,
    ) -> None:
        self.base = base
        self.clearance = clearance
        self.settings = settings
        self.method = method
        self.bound_s = bound_s
        self.simulated = 0
        self.cycles = 0
        # Rounds of an earlier tightening pass, counted into every result's iterations.
        self.rounds_before = 0
        # A sweep's runs start from the checkpoints of ``parent``'s (see ``verify_many``) and
        # end at ``until(profile)`` (s; None = at the end).
        self.parent: Verdict | None = None
        self.until: Callable[[Profile], float | None] | None = None

    def check(self, profiles: Sequence[Profile], pass_fail_only: bool = False) -> list[Verdict]:
        """``verify_many`` of the profiles."""
        if not profiles:
            return []
        parents = None if self.parent is None else [self.parent] * len(profiles)
        until = None if self.until is None else [self.until(p) for p in profiles]
        verdicts = verify_many(
            profiles, self.clearance, self.settings, pass_fail_only, parents, until
        )
        self.simulated += len(profiles)
        self.cycles += sum(r.steps - r.first_cycle for v in verdicts for r in v.results)
        return verdicts

    def first_pass(
        self, first: Profile, more: Sequence[Callable[[], Profile]]
    ) -> tuple[list[Profile], list[Verdict]]:
        """``first`` then the profiles ``more`` builds, each made and simulated (pass/fail only)
        in order up to the first that passes, and their verdicts.

        The caller wants the first passing one of an order (the mildest tightening first): a
        failing lane stops at its first breach, so trying them one at a time costs about one
        full-length run per call, where running them all as parallel lanes ran every passing
        one to the end and then kept only the mildest (and made every profile first).
        """
        profiles: list[Profile] = []
        verdicts: list[Verdict] = []
        for build in [lambda: first, *more]:
            profiles.append(build())
            verdicts.extend(self.check(profiles[-1:], pass_fail_only=True))
            if verdicts[-1].passed:
                break
        return profiles, verdicts

    def in_full(self, profile: Profile, verdict: Verdict) -> Verdict:
        """``verdict`` of ``profile``, simulated again in full if some lane of it stopped at its
        first breach (its failures further on are then unknown).

        Only the trial a round without a pass goes on from is completed: running every failed
        trial again in full (as this search did before) cost one more full-length run per
        trial and round. Taking the current profile's failures beyond the stop instead placed
        windows over the cascade of an early slip (narrow-aisle route #1: 1.067 -> 1.10).
        """
        if not any(r.stopped_on_breach for r in verdict.results):
            return verdict
        full = verify_many([profile], self.clearance, self.settings)[0]
        self.cycles += sum(r.steps - r.first_cycle for r in full.results)
        return full

    def slow(self, profile: Profile) -> bool:
        """Whether ``profile`` is too slow to win against the bound, whether it passes or not."""
        return profile.duration_s >= self.bound_s

    def done(
        self, profile: Profile, verdict: Verdict, iterations: int, outpaced: bool = False
    ) -> Verified:
        """The search's result: ``profile`` with its verdict after ``iterations`` rounds (the
        verdict without its reference and checkpoints: nothing starts from them any more)."""
        results = tuple(replace(r, checkpoints=None) for r in verdict.results)
        return Verified(
            profile=profile,
            verdict=replace(verdict, reference=None, profile=None, results=results),
            lower_bound_s=float(self.base.t[-1]),
            method=self.method,
            iterations=iterations + self.rounds_before,
            simulated_profiles=self.simulated,
            outpaced=outpaced,
            simulated_cycles=self.cycles,
        )


def _bisect(
    search: _Search,
    trial: Callable[[float], Profile],
    lo: float,
    hi: float,
    best: tuple[Profile, Verdict],
    t_fail: float,
    probes: int,
    max_rounds: float = math.inf,
    time_tolerance: float | None = None,
    ok: Callable[[Verdict], bool] = lambda v: v.passed,
) -> tuple[tuple[Profile, Verdict], int, float]:
    """The mildest passing tightening factor between a passing ``lo`` and a failing ``hi``.

    Each round tries ``probes`` factors evenly inside (lo, hi), the mildest first, one at a time
    and pass or fail only, up to the first that passes (a passing run goes to the end, a failing
    one stops at its breach: at most one full-length run per round), and keeps the interval
    between it and the next milder failing probe, until it is narrower than
    ``bisect_tolerance`` × hi, ``max_rounds`` rounds ran, or (with a ``time_tolerance``) the
    passing profile is at most that fraction slower than the failing one (time ``t_fail`` s).
    Probes too slow to win (``search.slow``) are not simulated: they only narrow the interval.

    Args:
        trial: the profile of a factor.
        best: ``lo``'s profile and verdict.
        ok: what passing means (a sweep's: nothing fails up to its site's end).

    Returns:
        ``((profile, verdict) of the mildest passing factor, rounds run, that factor)``.
    """
    rounds = 0
    best_f = lo
    while (
        rounds < max_rounds
        and hi - lo > search.settings.bisect_tolerance * hi
        and (time_tolerance is None or best[0].duration_s - t_fail > time_tolerance * t_fail)
    ):
        rounds += 1
        new_lo, new_hi = lo, hi
        for f in np.linspace(lo, hi, probes + 2)[-2:0:-1].tolist():
            p = trial(f)
            if search.slow(p):
                # So is every stronger probe: they only narrow the interval.
                new_lo = f
                break
            v = search.check([p], pass_fail_only=True)[0]
            if ok(v):
                new_lo, best, best_f = f, (p, v), f
                break
            new_hi, t_fail = f, p.duration_s
        lo, hi = new_lo, new_hi
    return best, rounds, best_f


def _window_weight(
    profile: Profile, fail_s: Sequence[float], settings: VerifySettings
) -> np.ndarray:
    """Where to slow down, in [0, 1] per grid point, Shape (N + 1,).

    1 inside the windows around the failures, windows closer than ``2 window_m`` merged (a short
    gap at full speed between two slowed stretches is where the next failure would be), then a
    linear ramp of ``window_m`` on either side so the slow-down does not start as a step.
    """
    s = profile.s
    sf = np.asarray(fail_s, dtype=float).reshape(-1)
    half = settings.window_m + settings.window_time_s * profile.speed_at(sf)
    # The cause of a failure lies mostly before it (the error builds up while driving in).
    # Grid points with lo <= s <= hi of some failure, marked through a difference array.
    first = np.searchsorted(s, sf - 1.5 * half, side="left")
    stop = np.searchsorted(s, sf + 0.5 * half, side="right")
    marks = np.zeros(s.size + 1, dtype=np.int64)
    np.add.at(marks, first, 1)
    np.add.at(marks, stop, -1)
    mask = np.cumsum(marks[:-1]) > 0
    if not np.any(mask):
        return mask.astype(float)
    ds = float(np.mean(np.diff(s)))
    gap = max(int(round(2.0 * settings.window_m / ds)), 1)
    mask = ndimage.binary_closing(np.pad(mask, gap), structure=np.ones(gap + 1))[gap:-gap]
    dist = ndimage.distance_transform_edt(~mask) * ds
    return np.clip(1.0 - dist / settings.window_m, 0.0, 1.0)


def verify_local(
    base: Profile,
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    factors: Sequence[float] = (0.9, 0.75),
    bound_s: float = math.inf,
    defer: bool = False,
) -> Verified:
    """Verify ``base``; where it fails, shrink τ in windows around the failures and retry.

    Each round tries one trial per factor (τ × factor inside the failing windows), mildest
    first and pass/fail only, up to the first that passes; it wins, refined by bisection between
    it and the next milder factor. If none passes, the round continues from the mildest trial
    that cured the failures inside the windows (else ``_progressed``'s), run again in full for
    the failures found elsewhere.

    τ tightens the force limits only (``time_optimal_profile(tighten_speed=False)``): the runs
    fail where a force limit binds (a wheel slips or unloads) and the margin is needed there;
    scaling the wheel-speed bound too slowed every cruise inside a window for nothing (verified
    / lower bound 1.022 → 1.009 median on the example map's candidates). When that search ends
    without a pass (a failure only a slower speed cures, e.g. a tracking error or the operating
    speed in a cruise), it is run again with τ on the speed bounds as well.

    ``bound_s`` (branch and bound: the best time verified so far) prunes the search: a tighter τ
    never gives a faster profile, so a trial at least that slow cannot win. Bisection probes that
    slow are not simulated (they only narrow the interval), and when even the mildest trial of a
    round is that slow, only it is simulated (whether the factors above it can pass is all that
    is left to learn); the result is ``outpaced`` when nothing faster than ``bound_s`` can pass.

    ``defer``: return at the first passing trial, its bisection left in ``Verified.pending``
    (branch and bound runs it only if its ``floor_s`` can still beat the best verified time).

    A profile at least ``settings.sweep_from_s`` long is tightened site by site instead
    (``_sweep``; ``defer`` does not apply): its trials run only from the checkpoint before
    their site to a settling time after it. On the short routes of
    ``bench/verification_ratio.py`` the rounds above verify faster (forced onto them the
    sweep gave max verified / T_lb 1.048 on the example, 1.086 on narrow aisles, vs 1.030,
    1.067), so they keep them.
    """
    search = _Search(base, clearance, settings, "local", bound_s)
    base = base.shaped(settings.reference_shaping_s)
    sweep = base.duration_s >= settings.sweep_from_s
    start = _first_run(search, base) if sweep else (base, search.check([base])[0])
    if start[1].passed:
        return search.done(*start, 1)
    factors = sorted((float(f) for f in factors), reverse=True)
    rounds = _sweep if sweep else _tighten_locally
    forces = rounds(search, start, factors, False, defer)
    if forces.passed or forces.outpaced:
        return forces
    search.rounds_before = forces.iterations - 1
    return rounds(search, start, factors, True, defer)


def _tighten_locally(
    search: _Search,
    start: tuple[Profile, Verdict],
    factors: list[float],
    tighten_speed: bool,
    defer: bool,
) -> Verified:
    """``verify_local``'s rounds from the failing (shaped) profile and verdict ``start``."""
    settings, base, current = search.settings, start[0], start
    tau = np.ones(base.s.size)
    it = 1
    for it in range(2, settings.max_iterations + 2):
        weight = _window_weight(current[0], current[1].fail_s, settings)
        if not np.any(weight > 0.0):
            weight[:] = 1.0
        taus = [_shrunk(tau, weight, f, settings) for f in factors]
        mildest = _reprofile(base, taus[0], tighten_speed)
        if search.slow(mildest):
            # Every trial of this round and every later round is slower than the bound; only
            # a factor above the mildest one can still win, and only if the mildest passes.
            taus, factors = taus[:1], factors[:1]
        # Mildest first, pass/fail only, up to the first pass (``_Search.first_pass``). When none
        # passes, the next round's windows need every failure of the trial it goes on from: that
        # one trial is run again in full (``_Search.in_full``).
        more = [partial(_reprofile, base, t, tighten_speed) for t in taus[1:]]
        trials, verdicts = search.first_pass(mildest, more)
        if verdicts[-1].passed:
            # Bisect the window factor between the passing one and the milder failing one (1 when
            # the mildest passed), to the uniform baseline's precision.
            k = len(verdicts) - 1
            f_fail, failed = (factors[k - 1], trials[k - 1]) if k > 0 else (1.0, current[0])
            trial = partial(_window_trial, base, tau, weight, settings, tighten_speed)
            finish = partial(
                _finish, search, trial, factors[k], f_fail, (trials[k], verdicts[k]),
                failed.duration_s, it,
            )  # fmt: skip
            if not defer:
                return finish(search.bound_s)
            ver = search.done(trials[k], verdicts[k], it)
            return replace(ver, pending=finish, floor_s=float(failed.duration_s))
        if search.slow(trials[0]):
            return search.done(*current, it, outpaced=True)
        k = _next_trial(base, weight > 0.0, verdicts, current[1])
        tau, current = taus[k], (trials[k], search.in_full(trials[k], verdicts[k]))
        if search.slow(current[0]):
            # Later rounds only tighten τ further: nothing left can beat the bound.
            return search.done(*current, it, outpaced=True)
        if float(tau.min()) <= settings.min_tightening:
            break
    return search.done(*current, it)


def _time_at(profile: Profile, s_m: float) -> float:
    """When ``profile``'s (shaped) motion reaches arc length ``s_m`` (s; at most its end)."""
    return float(np.interp(s_m, profile.s, profile.t)) + profile.shaping_s


def _site(profile: Profile, fail_s: Sequence[float], settings: VerifySettings) -> np.ndarray:
    """``_window_weight`` of the failures kept only over the first failure's window (its
    connected stretch of weight > 0), Shape (N + 1,): the site a sweep's round tightens."""
    weight = _window_weight(profile, fail_s, settings)
    inside = weight > 0.0
    if not fail_s or not np.any(inside):
        return np.ones(profile.s.size)
    labels, _ = ndimage.label(inside)
    at = int(np.searchsorted(profile.s, min(fail_s)).clip(0, profile.s.size - 1))
    label = labels[at] if labels[at] else labels[np.flatnonzero(inside)[0]]
    return np.where(labels == label, weight, 0.0)


def _site_failures(search: _Search, current: tuple[Profile, Verdict]) -> Verdict:
    """``current``'s verdict with every failure up to ``settle_s`` × 2 after its first one: the
    runs stopped at their breach go on (from their last checkpoint) without stopping up to
    there, so the site's window covers all it has to (``_Search.in_full``'s reason)."""
    profile, verdict = current
    if not verdict.fail_s or not any(r.stopped_on_breach for r in verdict.results):
        return verdict
    end_s = _time_at(profile, min(verdict.fail_s)) + 2.0 * search.settings.settle_s
    search.parent, search.until = verdict, lambda _p: end_s
    return search.check([profile])[0]


def _sweep(
    search: _Search,
    start: tuple[Profile, Verdict],
    factors: list[float],
    tighten_speed: bool,
    defer: bool,
) -> Verified:
    """``verify_local``'s rounds for a long route: one failure site at a time, in arc-length
    order.

    A round tightens τ by each factor (mildest first) over the first failure's window only
    (``_site``) and runs each trial from the current run's last checkpoint before the trial's
    reference departs from it, up to ``settle_s`` after the window: the prefix is the current
    run's, already passed. The first trial that cures the site (nothing fails up to the window's
    end) is refined by bisection on the factor like ``_finish`` (same criterion), then run on to
    the end of the route (from its own last checkpoint); its first failure, if any, is the next
    round's site. If no factor cures the site, the round goes on from the strongest trial. The
    verdict returned is of a run from start to goal, stitched from restarted runs that are
    bit-identical to one uninterrupted run of the profile (``dynamics.simulate.Checkpoint``).
    ``defer`` is not used: the bisection of a site costs only runs over that site.
    """
    settings, base, current = search.settings, start[0], start
    tau = np.ones(base.s.size)
    it = 1
    for it in range(2, 3 * settings.max_iterations + 2):
        verdict = _site_failures(search, current)
        site = _site(current[0], verdict.fail_s, settings)
        end_m = float(current[0].s[np.flatnonzero(site > 0.0)[-1]])
        search.parent = verdict
        search.until = lambda p, end_m=end_m: _time_at(p, end_m) + settings.settle_s
        cured = lambda v, end_m=end_m: v.passed or min(v.fail_s, default=math.inf) > end_m  # noqa: E731
        taus = [_shrunk(tau, site, f, settings) for f in factors]
        trials: list[Profile] = []
        verdicts: list[Verdict] = []
        for t in taus:
            trials.append(_reprofile(base, t, tighten_speed))
            if search.slow(trials[-1]):
                break
            verdicts.extend(search.check(trials[-1:], pass_fail_only=True))
            if cured(verdicts[-1]):
                break
        if not verdicts:
            return search.done(*current, it, outpaced=True)
        k = len(verdicts) - 1
        if cured(verdicts[k]):
            f_fail, failed = (factors[k - 1], trials[k - 1]) if k > 0 else (1.0, current[0])
            trial = partial(_window_trial, base, tau, site, settings, tighten_speed)
            best, _, f_best = _bisect(
                search, trial, factors[k], f_fail, (trials[k], verdicts[k]), failed.duration_s,
                probes=2, time_tolerance=settings.refine_time_tolerance, ok=cured,
            )  # fmt: skip
            tau = _shrunk(tau, site, f_best, settings)
        else:
            best, tau = (trials[k], verdicts[k]), taus[k]
        current = _run_on(search, best)
        if current[1].passed:
            return search.done(*current, it)
        if search.slow(current[0]):
            return search.done(*current, it, outpaced=True)
        if float(tau.min()) <= settings.min_tightening:
            break
    return search.done(*current, it)


#: A sweep's first run of the untightened profile goes this far (s) before it goes on to the goal
#: (from its checkpoint there): a long route usually fails first at its launch, and the rest of
#: its reference is then evaluated only once, for the run that has cured it.
FIRST_STRETCH_S = 10.0


def _first_run(search: _Search, base: Profile) -> tuple[Profile, Verdict]:
    """``base`` run pass/fail up to its first failure (a sweep needs only that one: the rest of
    its site's are found by ``_site_failures``), in two stretches (``FIRST_STRETCH_S``)."""
    search.until = lambda _p: FIRST_STRETCH_S
    return _run_on(search, (base, search.check([base], pass_fail_only=True)[0]))


def _run_on(search: _Search, run: tuple[Profile, Verdict]) -> tuple[Profile, Verdict]:
    """``run`` with its runs, ended before the reference's end, gone on to it (pass/fail, from
    their last checkpoint)."""
    profile, verdict = run
    search.until = None
    if not verdict.partial or any(r.stopped_on_breach for r in verdict.results):
        search.parent = None
        return run
    search.parent = verdict
    ran_on = search.check([profile], pass_fail_only=True)[0]
    search.parent = None
    return profile, ran_on


def _finish(
    search: _Search,
    trial: Callable[[float], Profile],
    lo: float,
    hi: float,
    best: tuple[Profile, Verdict],
    t_fail: float,
    it: int,
    bound_s: float,
) -> Verified:
    """The bisection of a window factor between a passing ``lo`` and a failing ``hi``
    (``_bisect``'s arguments; ``it``: the rounds so far), pruned by ``bound_s`` (s)."""
    search.bound_s = bound_s
    best, _, _ = _bisect(
        search, trial, lo, hi, best, t_fail, probes=2,
        time_tolerance=search.settings.refine_time_tolerance,
    )  # fmt: skip
    return search.done(*best, it)


def _next_trial(
    base: Profile, window: np.ndarray, verdicts: Sequence[Verdict], current: Verdict
) -> int:
    """The trial a round without a pass goes on from: the mildest that cured every failure
    inside the ``window`` (grid points, Shape (N + 1,) bool), else ``_progressed``'s choice."""
    for k, v in enumerate(verdicts):
        at = np.searchsorted(base.s, v.fail_s).clip(0, base.s.size - 1)
        if not np.any(window[at]):
            return k
    return _progressed(verdicts, current, len(verdicts) - 1)


def _progressed(verdicts: Sequence[Verdict], current: Verdict, fallback: int) -> int:
    """The mildest trial whose first failure lies further along the path than ``current``'s,
    else ``fallback``.

    A run that slips or tips early fails everywhere after (the error and the burden's swing carry
    on), so one round's windows cover much of the path and a trial that still fails inside them
    may have cured what it could: the next failure is further on. Continuing from the strongest
    trial instead compounded the factors over the whole stretch each round (τ 0.42 where the
    uniform baseline needs 0.66, on a 28 m narrow-aisle route of a 0.6 m vehicle).
    """
    first = min(current.fail_s, default=-math.inf)
    for k, v in enumerate(verdicts):
        if v.fail_s and min(v.fail_s) > first:
            return k
    return fallback


def _shrunk(tau: np.ndarray, weight: np.ndarray, factor: float, settings: VerifySettings):
    return np.maximum(tau * (1.0 - (1.0 - factor) * weight), settings.min_tightening)


def _reprofile(base: Profile, tau: np.ndarray, tighten_speed: bool = True) -> Profile:
    """``base`` re-solved under tightening factors τ (Shape (N + 1,); on the speed bounds too
    with ``tighten_speed``), shaped as ``base``."""
    return time_optimal_profile(
        base.path,
        base.heading,
        base.vehicle,
        s_grid=base.s,
        tightening=tau,
        zones=base.zones,
        tighten_speed=tighten_speed,
    ).shaped(base.shaping_s)


def _window_trial(
    base: Profile,
    tau: np.ndarray,
    weight: np.ndarray,
    settings: VerifySettings,
    tighten_speed: bool,
    factor: float,
) -> Profile:
    """``base`` re-solved with τ × ``factor`` inside the windows (``weight``, ``_shrunk``)."""
    return _reprofile(base, _shrunk(tau, weight, factor, settings), tighten_speed)


def _uniform_trial(base: Profile, tau: float) -> Profile:
    """``base`` re-solved with one τ everywhere."""
    return _reprofile(base, np.full(base.s.size, tau))


def verify_uniform(
    base: Profile,
    clearance: ClearanceFn,
    settings: VerifySettings = VerifySettings(),
    lanes_per_round: int = 3,
    bound_s: float = math.inf,
) -> Verified:
    """Baseline: the largest uniform τ that passes, by bisection (several τ as lanes per round).

    Uniform τ scales the time by 1/√τ exactly (before the shaping), so this is the uniform
    speed-scale baseline.
    ``bound_s`` (branch and bound): τ whose profile is at least that slow cannot win. When the
    bracketing reaches them, only the largest is simulated (pass/fail): if it fails the search
    stops (``outpaced``), else the refinement above it goes on; refinement probes that slow are
    not simulated.
    """
    search = _Search(base, clearance, settings, "uniform", bound_s)
    base = base.shaped(settings.reference_shaping_s)
    last = (base, search.check([base])[0])  # the mildest trial known to fail
    if last[1].passed:
        return search.done(*last, 1)
    trial = partial(_uniform_trial, base)
    lo, hi = settings.min_tightening, 1.0  # lo: not known to pass; hi fails
    best: tuple[Profile, Verdict] | None = None
    it = 1
    # Bracket first: shrink geometrically until a τ passes.
    tau = 1.0
    while best is None and it <= settings.max_iterations:
        it += 1
        taus = [
            max(tau * settings.shrink**k, settings.min_tightening)
            for k in range(1, lanes_per_round + 1)
        ]
        trials = [trial(t) for t in taus]
        slow = search.slow(trials[0])
        if slow:
            # Every τ from here down is slower than the bound: only τ above the largest one
            # can still win, and only if it passes.
            taus, trials = taus[:1], trials[:1]
        verdicts = search.check(trials, pass_fail_only=slow)
        if slow and not verdicts[0].passed:
            return search.done(*last, it, outpaced=True)
        for t, p, v in zip(taus, trials, verdicts, strict=True):
            if v.passed:
                best, lo = (p, v), t
                break
            hi, last = t, (p, v)
        tau = taus[-1]
        if tau <= settings.min_tightening:
            break
    if best is None:
        return search.done(*last, it)
    # Refine between the passing lo and the failing hi (to the τ tolerance alone).
    best, rounds, _ = _bisect(
        search, trial, lo, hi, best, last[0].duration_s, lanes_per_round,
        max_rounds=settings.max_iterations - it + 1,
    )  # fmt: skip
    return search.done(*best, it + rounds)


@dataclass(frozen=True)
class Trial:
    """A route to verify in branch and bound: its profile (lower bound) and clearance.

    Attributes:
        key: the caller's label (e.g. the candidate's rank).
        profile: the untightened profile; ``None`` when none exists (``reason`` says why).
        clearance: local clearance along the path.
        reason: why no profile exists (``profile is None``).
        dense: when given, ``profile`` is only a lower bound on the profile to verify (e.g. the
            grid-only one, admissible at its grid points: the dense one on the same grid obeys
            every limit it obeys, and more, so it is never faster), and this makes that profile,
            or returns why there is none. Branch and bound calls it only for a trial it
            would otherwise verify.
    """

    key: int
    profile: Profile | None
    clearance: ClearanceFn | None
    reason: str = ""
    dense: Callable[[], Profile | str] | None = field(default=None, repr=False, compare=False)

    @property
    def lower_bound_s(self) -> float:
        """Traversal time of the untightened profile (s), inf when there is none."""
        return math.inf if self.profile is None else self.profile.duration_s


@dataclass(frozen=True)
class Ranked:
    """Branch-and-bound outcome of one trial.

    Attributes:
        key: the trial's key.
        status: ``chosen``, ``slower`` (verified but slower, or shown unable to beat the best
            because every profile of it left to try was slower: ``verified.outpaced``),
            ``pruned`` (its lower bound exceeds the best verified time, so it was not simulated),
            ``rejected`` (no verified profile within the tightening budget) or
            ``no_safe_speed`` (no profile at all).
        reason: why it lost (empty for the chosen one).
        verified: the verification record (None when not simulated).
        profile: the profile ``Trial.dense`` made (the trial's untightened profile, whose time
            is its lower bound), ``None`` when it was not made.
    """

    key: int
    status: str
    reason: str
    verified: Verified | None
    profile: Profile | None = field(default=None, repr=False)


def branch_and_bound(
    trials: Sequence[Trial],
    settings: VerifySettings = VerifySettings(),
    method: str = "local",
    exhaustive: bool = False,
    deadline: Callable[[], bool] | None = None,
) -> tuple[int | None, list[Ranked]]:
    """Verify trials in order of their lower bound; stop once the next bound exceeds the best.

    Verified times are never below their lower bounds (tightening only slows a profile), so the
    result equals verifying every trial (``exhaustive=True``), at a fraction of the simulations.
    A trial with ``Trial.dense`` enters with its lower bound; when it comes first, its profile
    is made and it goes back in order with that profile's time, so only the trials that would
    be verified are made dense (the others stay pruned on their lower bound). Likewise a local
    verification returns at its first pass (which bounds the best time) and goes back in order
    with the time its bisection cannot beat (``Verified.floor_s``): the bisection is run only if
    no other trial verifies faster first.

    Args:
        method: ``"local"`` (default) or ``"uniform"`` tightening.
        deadline: called between trials; True stops the search (remaining trials are pruned with
            the reason "time budget exhausted"; a passing one whose bisection was left keeps
            that pass).

    Returns:
        ``(key of the chosen trial or None, one Ranked per trial in the given order)``.
    """
    if method not in ("local", "uniform"):
        raise ValueError(f"method must be 'local' or 'uniform', got {method!r}")
    # (bound, position, dense profile or None, deferred verification or None): equal bounds go
    # in the given order.
    queue = [(tr.lower_bound_s, k, None, None) for k, tr in enumerate(trials)]
    heapq.heapify(queue)
    out: dict[int, Ranked] = {}
    best_t = math.inf
    while queue:
        bound, k, made, held = heapq.heappop(queue)
        tr = trials[k]
        if tr.profile is None:
            out[k] = Ranked(tr.key, "no_safe_speed", tr.reason or "no admissible speed", None)
            continue
        if not exhaustive and bound > best_t:
            out[k] = _beaten(tr.key, bound, best_t, made, held)
            continue
        if deadline is not None and deadline():
            for _, k2, made2, held2 in [(bound, k, made, held), *queue]:
                out.setdefault(k2, _cut(trials[k2].key, made2, held2, best_t))
            break
        if made is None and held is None and tr.dense is not None:
            dense = tr.dense()
            if isinstance(dense, str):
                out[k] = Ranked(tr.key, "no_safe_speed", dense, None)
            else:
                heapq.heappush(queue, (dense.duration_s, k, dense, None))
            continue
        ver = _verify_next(tr, made, held, settings, method, math.inf if exhaustive else best_t)
        if ver.pending is not None:
            best_t = min(best_t, ver.duration_s)
            heapq.heappush(queue, (ver.floor_s, k, made, ver))
            continue
        out[k] = replace(_ranked(tr.key, ver, best_t), profile=made)
        if out[k].status == "chosen":
            best_t = min(best_t, ver.duration_s)
    return _rank_all(trials, out)


def _verify_next(
    tr: Trial,
    made: Profile | None,
    held: Verified | None,
    settings: VerifySettings,
    method: str,
    bound_s: float,
) -> Verified:
    """The next step of a trial's verification: the bisection ``held`` left, or its profile's
    (``made``, else the trial's) verification, deferring the bisection of a local one."""
    if held is not None:
        return held.pending(bound_s)
    profile = tr.profile if made is None else made
    if method == "uniform":
        return verify_uniform(profile, tr.clearance, settings, bound_s=bound_s)
    return verify_local(profile, tr.clearance, settings, bound_s=bound_s, defer=True)


def _beaten(
    key: int, bound: float, best_t: float, made: Profile | None, held: Verified | None
) -> Ranked:
    """A trial whose ``bound`` (its lower bound, or the floor of its bisection left ``held``)
    exceeds the best verified time ``best_t``."""
    if held is None:
        why = f"its lower bound {bound:.2f} s exceeds the best verified {best_t:.2f} s"
        return Ranked(key, "pruned", why, None, made)
    why = (
        f"verified {held.duration_s:.2f} s; refining it cannot beat the best verified "
        f"{best_t:.2f} s (it stays above its failing trial's {bound:.2f} s)"
    )
    return Ranked(key, "slower", why, replace(held, pending=None), made)


def _cut(key: int, made: Profile | None, held: Verified | None, best_t: float) -> Ranked:
    """A trial left when the time budget ran out: pruned, or its pass kept unrefined."""
    if held is None:
        return Ranked(key, "pruned", "time budget exhausted", None, made)
    return replace(_ranked(key, replace(held, pending=None), best_t), profile=made)


def _rank_all(trials: Sequence[Trial], out: dict[int, Ranked]) -> tuple[int | None, list[Ranked]]:
    """The chosen trial (the fastest passing; the first in order on a tie) and every trial's
    outcome in the given order: the other passing ones become ``slower``."""
    passing = [k for k in sorted(out) if out[k].status == "chosen"]
    best_k = min(passing, key=lambda k: out[k].verified.duration_s) if passing else None
    for k in passing:
        if k != best_k:
            r = out[k]
            best = out[best_k].verified.duration_s
            why = f"verified {r.verified.duration_s:.2f} s > best {best:.2f} s"
            out[k] = replace(r, status="slower", reason=why)
    ranked = [out[k] for k in range(len(trials))]
    return (trials[best_k].key if best_k is not None else None), ranked


def _ranked(key: int, ver: Verified, best_t: float) -> Ranked:
    """One verified trial's outcome against the best verified time so far (``best_t`` s):
    ``chosen`` when it passed (until a faster one comes), else why not."""
    if ver.outpaced:
        why = (
            f"cannot beat the best verified {best_t:.2f} s: the tightened profiles of it "
            "left to try are all slower or fail (a tighter limit is never faster)"
        )
        return Ranked(key, "slower", why, ver)
    if not ver.passed:
        why = "; ".join(ver.verdict.reasons) or "verification failed"
        return Ranked(key, "rejected", f"no verified speed profile: {why}", ver)
    return Ranked(key, "chosen", "", ver)
