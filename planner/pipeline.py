"""The fastest verified non-rollover path: the whole query pipeline (DESIGN §4) → ``PlanResult``.

Per map (``prepare_map``, cacheable by the caller): the useful territory and the weighted skeleton.
Per query (``plan_prepared``): attach start and goal, k diverse candidates, a spline per candidate,
the yaw law and time-optimal profile per candidate (its lower bound T_lb), then closed-loop
verification in order of T_lb with local tightening, stopping once the next T_lb exceeds the best
verified time (branch and bound).

Read top-down: what a query may choose (``PlanOptions``), the per-map part (``prepare_map``),
then ``plan`` → ``plan_prepared`` → ``_stages``, the stages in order over one ``CandidatePlan``
record per candidate route (``planner.result``), one call per stage into the sub-package that
owns it (``planner.graph.stage``, ``planner.path.stage``, ``planner.speed.stage``,
``planner.verify.stage``); below it, the result made of the ranked records (``_answer``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Annotated, Any, Literal

from annotated_types import Ge, Gt, Interval, Len

from dynamics.profile import VehicleProfile
from dynamics.vehicle import Vehicle
from planner.budget import Clock
from planner.constraints import (
    PYTHON_ONLY,
    bounds,
    check_fields,
    field_types,
    json_fields,
    unknown_fields_error,
)
from planner.graph.candidates import RoutingIndex, routing_index
from planner.graph.skeleton import build_skeleton
from planner.graph.stage import candidate_records
from planner.graph.weights import weight_graph
from planner.maps import LocalisationSettings, Map, map_content_hash
from planner.path.stage import fit_candidate
from planner.path.variants import PathVariants
from planner.plan_cache import Hurry, PlanCache, query_key
from planner.result import CandidatePlan, PlanResult, Verification, vehicle_summary
from planner.space.ezone import Territory, territory
from planner.speed.caps import SpeedZones
from planner.speed.samples import PathSamples, sample_path
from planner.speed.stage import SpeedQuery, choose_heading, profile_candidate
from planner.types import NoPath, Outcome, PlanTimeoutError, Pose, QueryError, as_pose
from planner.verify.stage import verify_candidates
from planner.verify.verdict import BurdenWheel, ModelMassScale, Scenario, VerifySettings

#: Named robust scenario sets (every plan must pass all of a set's scenarios).
ScenarioSetName = Literal["burden-wheels", "mass-mismatch", "standard"]
SCENARIO_SETS: dict[str, tuple[Scenario, ...]] = {
    "burden-wheels": tuple(Scenario(f"burden-{w}", True, i) for i, w in enumerate("ABC")),
    "mass-mismatch": (
        Scenario("model-0.8", True, 0, 0.8),
        Scenario("model-1.2", True, 0, 1.2),
    ),
    "standard": (
        *(Scenario(f"burden-{w}", True, i) for i, w in enumerate("ABC")),
        Scenario("model-0.8", True, 0, 0.8),
        Scenario("no-burden", False, 0, 1.0),
    ),
}

#: The most robust scenarios a query may ask for (each is a closed-loop simulation per profile).
MAX_ROBUST_SCENARIOS = 16

#: Verifying controllers a query may choose.
Controller = Literal["pid", "rfpt5", "rfpt6", "feedforward"]
#: Path geometries a query may ask for (``PlanOptions.geometry``).
Geometry = Literal["time", "clearance"]


@dataclass(frozen=True)
class PlanOptions:
    """What a query may choose (all optional; defaults follow DESIGN §2–§4).

    Each field declares what it accepts in its annotation (``planner.constraints``): checked on
    construction (``ValueError`` naming the field) and, from the same declaration, by the HTTP
    boundary's pydantic model, whose OpenAPI schema lists every option with these descriptions.
    Upper bounds are limits on memory and time a single query could otherwise blow up (a 1e-9 s
    sample step asked for 62 GiB), or mistakes (a margin of kilometres, a slip allowance of hours).

    Attributes:
        vehicle: the vehicle, or a ``dynamics.profile.VehicleProfile`` (its name and content
            hash are reported); ``None`` = the prepared map's (the seed vehicle).
        max_speed_mps: a speed cap (m/s) on top of the vehicle's ``operating.max_speed_mps``
            (the lower of the two applies); ``None`` = the vehicle's.
        controller: the verifying controller: ``pid``, ``rfpt5``, ``rfpt6`` (default) or
            ``feedforward``.
        preset: controller gain preset, ``tuned`` (default) or ``seed``.
        burden: verify with the coupled burden attached (default True).
        burden_wheel: 0, 1, 2: the wheel (A, B, C) the burden is tied to.
        model_mass_scale: the controller's model mass relative to the true vehicle (1 = exact).
        k: number of candidate routes.
        f_safe_n: minimum admissible vertical force per wheel (N); ``None`` = the vehicle's.
        mu: traction coefficient; ``None`` = the vehicle's. ``traction_limit=False`` disables it.
        traction_limit: whether traction (|F_f| <= μ F_z) limits the profile and the plant.
        robust: scenario set every plan must pass: a name of ``SCENARIO_SETS``, or a sequence of
            ``Scenario`` / mappings of its fields; ``None`` = the single scenario given by
            ``burden``, ``burden_wheel`` and ``model_mass_scale``.
        heading: ``auto`` (fastest of tangent + offsets and fixed), ``tangent`` or ``fixed``.
        tightening: ``local`` (default) or ``uniform`` (the baseline).
        geometry: ``time`` (default): each candidate's path is also bent inside the territory for
            traversal time (``planner.path.optimise``; the faster of it and the skeleton route is
            kept), or ``clearance``: the skeleton route's largest-clearance path only.
        clearance_weight: with ``geometry="time"``, how strongly the bent path is pulled back to
            the centre line (1/m², 0 = time only; large values approach ``clearance``).
        exhaustive: verify every candidate instead of stopping by branch and bound.
        slip_tolerance_s: total traction-saturation time a verified run may have (s).
        spline_margin_m: distance the splines keep from the territory edge (m).
        ds_m: arc-length grid of the final profiles (m).
        heading_ds_m: arc-length grid of the yaw-law search (m).
        sample_dt_s: largest time step of the returned path samples (s).
        sample_ds_m: largest arc-length step of the returned path samples (m).
        time_budget_s: wall-time budget of the query (s), counted from the call of
            ``plan_prepared``; checked between stages and between candidates.
        deadline: a callback returning True when the caller wants the query to stop (checked
            between stages and between candidates). Past either, candidates already verified
            are kept (the rest are pruned, "time budget exhausted"); with none verified yet the
            query raises ``PlanTimeoutError``.
    """

    vehicle: Vehicle | VehicleProfile | None = field(default=None, metadata=PYTHON_ONLY)
    max_speed_mps: Annotated[float, Gt(0)] | None = None
    controller: Controller = "rfpt6"
    preset: Literal["tuned", "seed"] = "tuned"
    burden: bool = True
    burden_wheel: BurdenWheel = 0
    model_mass_scale: ModelMassScale = 1.0
    k: Annotated[int, Interval(ge=1, le=50)] = 5
    f_safe_n: Annotated[float, Ge(0)] | None = None
    mu: Annotated[float, Gt(0)] | None = None
    traction_limit: bool = True
    robust: (
        ScenarioSetName | Annotated[tuple[Scenario, ...], Len(1, MAX_ROBUST_SCENARIOS)] | None
    ) = None
    heading: Literal["auto", "tangent", "fixed"] = "auto"
    tightening: Literal["local", "uniform"] = "local"
    geometry: Geometry = "time"
    clearance_weight: Annotated[float, Interval(ge=0, le=1e6)] = 0.0
    exhaustive: bool = False
    slip_tolerance_s: Annotated[float, Interval(ge=0, le=60)] = 0.02
    spline_margin_m: Annotated[float, Interval(ge=0, le=10)] = 0.1
    ds_m: Annotated[float, Ge(0.01)] = 0.1
    heading_ds_m: Annotated[float, Ge(0.05)] = 0.3
    sample_dt_s: Annotated[float, Interval(ge=1e-3, le=0.1)] = 0.05
    sample_ds_m: Annotated[float, Interval(ge=1e-3, le=0.1)] = 0.1
    time_budget_s: Annotated[float, Gt(0)] | None = None
    deadline: Callable[[], bool] | None = field(
        default=None, compare=False, repr=False, metadata=PYTHON_ONLY
    )

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any]) -> PlanOptions:
        """Options from a JSON-like mapping of field names (what the service and batch files
        pass).

        Raises:
            ValueError: an unknown (or Python-only) name, listing the accepted ones; a value
                its field does not accept, naming the field.
        """
        error = unknown_fields_error(options, json_fields(cls), "plan option")
        if error is not None:
            raise error
        return cls(**options)

    def vehicle_profile(self, default: Vehicle) -> VehicleProfile:
        """The profile the query plans for, with f_safe, μ and the speed cap applied."""
        given = self.vehicle
        if isinstance(given, VehicleProfile):
            name, base = given.name, given.vehicle
        else:
            name = "seed" if given is None and default == Vehicle() else "custom"
            base = given or default
        return VehicleProfile(name=name, vehicle=self._applied(base))

    def resolve_vehicle(self, default: Vehicle) -> Vehicle:
        """The vehicle the query plans for: ``vehicle`` or ``default``, with f_safe/μ applied."""
        return self.vehicle_profile(default).vehicle

    def _applied(self, v: Vehicle) -> Vehicle:
        changes: dict[str, Any] = {}
        if self.max_speed_mps is not None:
            op = v.operating
            cap = min(op.speed_cap_mps, float(self.max_speed_mps))
            changes["operating"] = replace(op, max_speed_mps=cap)
        if self.f_safe_n is not None:
            changes["f_safe_n"] = float(self.f_safe_n)
        if not self.traction_limit:
            changes["mu"] = None
        elif self.mu is not None:
            changes["mu"] = float(self.mu)
        return replace(v, **changes) if changes else v

    def scenarios(self) -> tuple[Scenario, ...]:
        """The worlds a plan must pass."""
        if isinstance(self.robust, str):
            return SCENARIO_SETS[self.robust]
        if self.robust:
            return tuple(self.robust)
        return (Scenario("nominal", bool(self.burden), self.burden_wheel, self.model_mass_scale),)

    def verify_settings(self) -> VerifySettings:
        """The verification settings these options imply."""
        return VerifySettings(
            controller_kind=self.controller,
            controller_preset=self.preset,
            scenarios=self.scenarios(),
            slip_tolerance_s=float(self.slip_tolerance_s),
        )


#: Finest grids a query may ask for (m, s; the fields' lower bounds): finer ones only cost memory
#: and time.
MIN_GRID_STEP = {
    name: bounds(field_types(PlanOptions)[name])["ge"]
    for name in ("ds_m", "heading_ds_m", "sample_dt_s", "sample_ds_m")
}


@dataclass(frozen=True)
class PreparedMap:
    """Per-map work, reusable across queries (pickle it to cache it).

    Attributes:
        map_name, map_hash: the map's name and content hash.
        territory: the useful territory.
        graph: the skeleton, weighted for ``vehicle``.
        vehicle: the vehicle the territory and weights were computed for.
        settings: the localisation settings used.
        zones: the map's speed zones ready for queries (``None`` without any).
        routing: the routing index of ``graph`` for ``vehicle`` (``planner.graph.candidates``),
            built with the map; not pickled (rebuilt on loading, a few ms).
        prepare_time_s: wall time of the preparation (s).
        example_query: the map's suggested query (``metadata["example_query"]``), if any.

    Thread safety: the territory's GEOS prepared geometries are not safe to query from two
    threads at once (``Territory``); ``plan_prepared`` holds ``exclusive()`` for the query, and
    code that uses a shared map's territory, graph or routing index from several threads holds
    it too. The lock is the territory's, so maps made from one another by
    ``dataclasses.replace`` (sharing the territory) share it.

    ``plans``: the verified plans of earlier queries (``plan_prepared(..., reuse=True)``), this
    instance's own: not pickled, and empty in a map made by ``dataclasses.replace``.
    """

    map_name: str
    map_hash: str
    territory: Territory
    graph: Any
    vehicle: Vehicle
    settings: LocalisationSettings
    prepare_time_s: float
    example_query: dict | None = None
    zones: SpeedZones | None = None
    routing: RoutingIndex | None = field(default=None, repr=False, compare=False)
    plans: PlanCache = field(default_factory=PlanCache, init=False, repr=False, compare=False)

    def exclusive(self) -> Any:
        """A context manager (re-entrant lock): hold it while this map's geometries are used."""
        return self.territory.exclusive()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("plans", None)
        state.pop("routing", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        object.__setattr__(self, "plans", PlanCache())
        object.__setattr__(self, "routing", _routing_of(self.graph, self.territory, self.vehicle))

    def routes(self) -> Any:
        """What ``find_candidates`` routes over: the routing index when it belongs to this
        map's graph (a map made by ``dataclasses.replace`` with another graph has none)."""
        routing = self.routing
        return routing if routing is not None and routing.graph is self.graph else self.graph


def _routing_of(graph: Any, terr: Territory, vehicle: Vehicle) -> RoutingIndex | None:
    return routing_index(graph, terr, vehicle) if graph is not None else None


def footprint_vehicle(vehicle: Vehicle | None = None) -> Vehicle:
    """The vehicle a map is prepared for on behalf of ``vehicle``: the seed vehicle scaled to the
    same swept radius (lengths scaled, masses kept), so every vehicle of one footprint shares
    one preparation. The territory depends only on the swept radius; the routing weights
    (a ranking heuristic) are the scaled seed's; the query's own vehicle sets the limits of
    the profiles and the verification."""
    seed = Vehicle()
    r = seed.swept_radius_m if vehicle is None else vehicle.swept_radius_m
    if math.isclose(r, seed.swept_radius_m, rel_tol=1e-12, abs_tol=0.0):
        return seed
    k = r / seed.circumradius_m
    return Vehicle(side_m=seed.side_m * k, body_height_m=seed.body_height_m * k)


def prepare_map(
    map: Map,  # noqa: A002 - the contract's name
    vehicle: Vehicle | None = None,
    settings: LocalisationSettings | None = None,
) -> PreparedMap:
    """Territory and weighted skeleton of ``map`` for ``vehicle`` (the per-map, cacheable part)."""
    t0 = time.perf_counter()
    vehicle = vehicle or Vehicle()
    settings = settings or map.localisation or LocalisationSettings()
    terr = territory(map, vehicle, settings)
    graph = (
        weight_graph(build_skeleton(terr.geometry), vehicle) if not terr.geometry.is_empty else None
    )
    routing = _routing_of(graph, terr, vehicle)
    query = map.metadata.get("example_query") if map.metadata else None
    return PreparedMap(
        map_name=map.name,
        map_hash=map_content_hash(map),
        territory=terr,
        graph=graph,
        vehicle=vehicle,
        settings=settings,
        prepare_time_s=time.perf_counter() - t0,
        example_query=dict(query) if isinstance(query, Mapping) else None,
        zones=SpeedZones.of(map.speed_zones),
        routing=routing,
    )


def plan(
    map: Map,  # noqa: A002 - the contract's name
    start: Any,
    goal: Any,
    options: PlanOptions | None = None,
    settings: LocalisationSettings | None = None,
) -> PlanResult:
    """Plan a query on a map (prepares the map first; use ``prepare_map`` + ``plan_prepared`` to
    reuse the per-map work). An unusable start or goal gives ``status="invalid_query"``."""
    options = options or PlanOptions()
    prepared = prepare_map(map, options.vehicle or Vehicle(), settings)
    try:
        return plan_prepared(prepared, start, goal, options)
    except QueryError as exc:
        return PlanResult(
            "invalid_query", str(exc), _safe_pose(start), _safe_pose(goal), candidates=()
        )


def plan_prepared(
    prepared: PreparedMap,
    start: Any,
    goal: Any,
    options: PlanOptions | None = None,
    reuse: bool = False,
) -> PlanResult:
    """Plan one query on a prepared map.

    ``reuse``: answer a query planned before on this map (same poses, vehicle and options; the
    time budget aside) with its stored result, and store this one (``planner.plan_cache``).

    Raises:
        QueryError: start or goal unusable in itself (outside the territory, NaN): the HTTP layer
            answers 4xx. ``plan`` turns it into ``status="invalid_query"`` instead.
        PlanTimeoutError: the time budget ran out before any candidate was verified.

    Safe to call from several threads on one map: queries on the same map take turns
    (``PreparedMap.exclusive``); the time spent waiting counts against the time budget.
    """
    options = options or PlanOptions()
    if reuse:
        return _plan_reused(prepared, start, goal, options)
    clock = Clock(options.time_budget_s, options.deadline)
    with prepared.exclusive():
        return _stages(prepared, as_pose(start, "start"), as_pose(goal, "goal"), options, clock)


def _stages(
    prepared: PreparedMap, start: Pose, goal: Pose, options: PlanOptions, clock: Clock
) -> PlanResult:
    """The stages in order, over one ``CandidatePlan`` record per candidate route: each stage
    returns the records with its own fields set."""
    used = options.vehicle_profile(prepared.vehicle)
    geom = prepared.territory.geometry
    if prepared.graph is None or geom.is_empty:
        why = f"(swept radius {used.vehicle.swept_radius_m:.3f} m)"
        return _no_path(
            start, goal, used, f"the map has no useful territory for this vehicle {why}"
        )
    k = options.k
    try:
        records = candidate_records(  # planner.graph
            prepared.routes(),
            prepared.territory,
            start,
            goal,
            prepared.vehicle,
            used.vehicle,
            k=k,
            margin_m=options.spline_margin_m,
        )
    except NoPath as exc:
        clock.stage("candidates")
        return _no_path(start, goal, used, exc.reason, clock.stages)
    clock.done("candidates", "after finding candidates")

    fit = partial(fit_candidate, geometry=geom, margin_m=options.spline_margin_m)  # planner.path
    records = clock.each(records, "fitting splines", fit)
    clock.done("splines", "after fitting splines")

    grids = (options.heading, options.heading_ds_m, options.ds_m)
    q = SpeedQuery(start, goal, used.vehicle, *grids, prepared.zones)
    paths = PathVariants(geom, options.spline_margin_m)  # planner.path
    bend = {"geometry": options.geometry, "clearance_weight": float(options.clearance_weight)}
    profile = partial(profile_candidate, q=q, paths=paths, clock=clock, **bend)
    records = clock.each(records, "computing speed profiles", profile)  # planner.speed
    clock.done("profile", "after the speed profiles")

    settings = options.verify_settings()
    records, stopped = verify_candidates(  # planner.verify: branch and bound
        records, settings, options.tightening, options.exhaustive, clock.expired
    )
    clock.stage("verification")
    return _answer(q, used, records, settings, options, clock, stopped)


def _plan_reused(prepared: PreparedMap, start: Any, goal: Any, options: PlanOptions) -> PlanResult:
    """``plan_prepared(..., reuse=True)``: the stored result of the same query, or the stages
    run and their result stored unless the budget cut them short."""
    t0 = time.perf_counter()
    start_p, goal_p = as_pose(start, "start"), as_pose(goal, "goal")
    key = _reuse_key(prepared, start_p, goal_p, options)
    found = prepared.plans.get(key)
    if found is not None:
        return found
    hurry = Hurry(options.time_budget_s, options.deadline)
    clock = Clock(options.time_budget_s, hurry.deadline if options.deadline else None, t0, t0)
    with prepared.exclusive():
        result = _stages(prepared, start_p, goal_p, options, clock)
    if not hurry.cut(time.perf_counter() - t0):
        prepared.plans.put(key, result)
    return result


def _reuse_key(prepared: PreparedMap, start: Pose, goal: Pose, options: PlanOptions) -> tuple:
    return query_key(start, goal, options.resolve_vehicle(prepared.vehicle), options)


def is_stored(prepared: PreparedMap, start: Any, goal: Any, options: PlanOptions) -> bool:
    """Whether the map's stored plans hold this query's plan (``plan_prepared(..., reuse=True)``
    stored it or answered from it): the result any later identical query gets."""
    key = _reuse_key(prepared, as_pose(start, "start"), as_pose(goal, "goal"), options)
    return key in prepared.plans


# ---- the result of the stages -----------------------------------------------------------------


def _no_path(
    start: Pose, goal: Pose, used: VehicleProfile, why: str, stages: dict | None = None
) -> PlanResult:
    return PlanResult(
        "no_path", why, start, goal, stage_times_s=stages, vehicle=vehicle_summary(used)
    )


def _answer(
    q: SpeedQuery,
    used: VehicleProfile,
    records: list[CandidatePlan],
    settings: VerifySettings,
    options: PlanOptions,
    clock: Clock,
    stopped: bool,
) -> PlanResult:
    """The result once every candidate is ranked: the chosen path's verified profile, sampled;
    ``no_safe_speed`` without one; ``PlanTimeoutError`` if the budget stopped the search first
    (candidates left unsimulated might have passed: "no safe speed" would be a guess)."""
    chosen = next((v for r in records for v in r.variants if v.chosen), None)
    figures = {"f_safe_n": float(used.vehicle.f_safe), "vehicle": vehicle_summary(used)}
    if chosen is None and stopped:
        paths = [v for r in records for v in r.variants]
        simulated = sum(v.ranked.verified is not None for v in paths)
        raise PlanTimeoutError(
            f"the time budget ran out verifying candidates ({simulated} of {len(paths)} paths "
            f"of the {len(records)} candidates simulated, none passed)"
        )
    if chosen is None:
        stages = clock.stages
        return PlanResult.no_safe_speed(q.start, q.goal, records, stage_times_s=stages, **figures)
    verified = chosen.ranked.verified
    samples = sample_path(verified.profile, options.sample_dt_s, options.sample_ds_m)
    clock.stage("samples")
    verification = Verification.of(verified, settings)
    return PlanResult.planned(
        q.start, q.goal, records, samples, verification, stage_times_s=clock.with_total(), **figures
    )


def plan_outcome(
    prepared: PreparedMap,
    start: Any,
    goal: Any,
    options: PlanOptions | None = None,
    reuse: bool = False,
) -> Outcome:
    """``plan_prepared`` as an ``Outcome``: the plan dict, or why there is none (an unusable
    start or goal, the time budget spent), for callers that report rather than raise."""
    try:
        result = plan_prepared(prepared, start, goal, options, reuse=reuse)
        return Outcome.of_result(result.to_dict())
    except QueryError as exc:
        return Outcome.of_query_error(exc)
    except PlanTimeoutError as exc:
        return Outcome.of_timeout(str(exc))


def _safe_pose(p: Any) -> Pose:
    try:
        return as_pose(p, "pose")
    except (QueryError, KeyError, TypeError, ValueError):
        return Pose(0.0, 0.0, 0.0)


__all__ = [
    "SCENARIO_SETS",
    "PathSamples",
    "PlanOptions",
    "PlanResult",
    "PlanTimeoutError",
    "PreparedMap",
    "choose_heading",
    "plan",
    "plan_outcome",
    "plan_prepared",
    "prepare_map",
    "sample_path",
]
