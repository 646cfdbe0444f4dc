"""The fastest verified non-rollover path: the whole query pipeline (DESIGN §4) → ``PlanResult``.

Per map (``prepare_map``, cacheable by the caller): the useful territory and the weighted skeleton.
Per query (``plan_prepared``): attach start and goal, k diverse candidates, a spline per candidate,
the yaw law and time-optimal profile per candidate (its lower bound T_lb), then closed-loop
verification in order of T_lb with local tightening, stopping once the next T_lb exceeds the best
verified time (branch and bound).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

from dynamics.profile import VehicleProfile
from dynamics.vehicle import Vehicle
from planner.graph.candidates import RoutingIndex, find_candidates, routing_index
from planner.graph.skeleton import build_skeleton
from planner.graph.weights import weight_graph
from planner.maps import LocalisationSettings, Map, map_content_hash
from planner.path.optimise import keep_region
from planner.path.path_cache import CachedPath
from planner.path.stage import bent_spline, fit_candidate
from planner.plan_cache import Hurry, PlanCache, query_key
from planner.result import CandidatePlan, PathVariant, PlanResult, Verification
from planner.space.clearance import LazyClearance, prepared_boundary
from planner.space.ezone import Territory, territory
from planner.speed.caps import SpeedZones
from planner.speed.samples import PathSamples, sample_path
from planner.speed.stage import (
    SpeedQuery,
    choose_heading,
    coarse_score,
    dense_profile,
    search_heading,
)
from planner.types import NoPath, Outcome, PlanTimeoutError, Pose, QueryError
from planner.verify.score import Scenario, VerifySettings
from planner.verify.stage import verify_candidates

#: Path geometries a query may ask for (``PlanOptions.geometry``).
GEOMETRIES = ("time", "clearance")

#: Named robust scenario sets (every plan must pass all of a set's scenarios).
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

#: Finest grids a query may ask for (m, s): finer ones only cost memory and time (a 1e-9 s sample
#: step asked for 62 GiB); and the most scenarios, the longest closed-loop simulation (s).
MIN_GRID_STEP = {"ds_m": 0.01, "heading_ds_m": 0.05, "sample_dt_s": 1e-3, "sample_ds_m": 1e-3}
MAX_ROBUST_SCENARIOS = 16


def _scenario_from(obj: Any) -> Scenario:
    if isinstance(obj, Scenario):
        return obj
    if isinstance(obj, Mapping):
        allowed = {"name", "burden", "burden_wheel", "model_mass_scale"}
        unknown = set(obj) - allowed
        if unknown:
            raise ValueError(
                f"unknown scenario field(s) {sorted(unknown)}; accepted: {sorted(allowed)}"
            )
        return Scenario(**dict(obj))
    raise ValueError(f"a robust scenario must be a Scenario or a mapping, got {obj!r}")


#: Verifying controllers a query may choose.
CONTROLLERS = ("pid", "rfpt5", "rfpt6", "feedforward")
#: Upper bounds of the non-negative tolerances: a margin of kilometres or a slip allowance of
#: hours is a mistake, not a request.
OPTION_MAXIMA = {"slip_tolerance_s": 60.0, "spline_margin_m": 10.0, "clearance_weight": 1e6}


_NUMERIC_OPTIONS = (
    "burden_wheel", "model_mass_scale", "k", "f_safe_n", "mu", "slip_tolerance_s",
    "spline_margin_m", "ds_m", "heading_ds_m", "sample_dt_s", "sample_ds_m", "time_budget_s",
    "max_speed_mps", "clearance_weight",
)  # fmt: skip


def _is_number(value: Any) -> bool:
    # bool is an int to Python, never a number to a client ("time_budget_s": true).
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True)
class PlanOptions:
    """What a query may choose (all optional; defaults follow DESIGN §2–§4).

    Attributes:
        vehicle: the vehicle, or a ``dynamics.profile.VehicleProfile`` (its name and content
            hash are reported); ``None`` = the prepared map's (the seed vehicle).
        max_speed_mps: a speed cap (m/s) on top of the vehicle's ``operating.max_speed_mps``
            (the lower of the two applies); ``None`` = the vehicle's.
        controller: ``pid``, ``rfpt5`` or ``rfpt6`` (default), the verifying controller.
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
        ds_m: arc-length grid of the final profiles (m); ``heading_ds_m`` that of the yaw search.
        sample_dt_s: largest time step of the returned path samples (s); their spacing is also at
            most ``sample_ds_m``.
        time_budget_s: wall-time budget of the query (s), counted from the call of
            ``plan_prepared``; checked between stages and between candidates.
        deadline: a callback returning True when the caller wants the query to stop (checked
            between stages and between candidates). Past either, candidates already verified
            are kept (the rest are pruned, "time budget exhausted"); with none verified yet the
            query raises ``PlanTimeoutError``.
    """

    vehicle: Vehicle | VehicleProfile | None = None
    max_speed_mps: float | None = None
    controller: str = "rfpt6"
    preset: str = "tuned"
    burden: bool = True
    burden_wheel: int = 0
    model_mass_scale: float = 1.0
    k: int = 5
    f_safe_n: float | None = None
    mu: float | None = None
    traction_limit: bool = True
    robust: str | tuple[Scenario, ...] | None = None
    heading: str = "auto"
    tightening: str = "local"
    geometry: str = "time"
    clearance_weight: float = 0.0
    exhaustive: bool = False
    slip_tolerance_s: float = 0.02
    spline_margin_m: float = 0.1
    ds_m: float = 0.1
    heading_ds_m: float = 0.3
    sample_dt_s: float = 0.05
    sample_ds_m: float = 0.1
    time_budget_s: float | None = None
    deadline: Callable[[], bool] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in _NUMERIC_OPTIONS:
            value = getattr(self, name)
            if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 53:
                # Beyond float64's integers (and maybe its range): no option means that.
                raise ValueError(
                    f"{name} must be a number of sensible size, got an integer of about "
                    f"{int(value.bit_length() * 0.30103) + 1} digits"
                )
        if self.vehicle is not None and not isinstance(self.vehicle, Vehicle | VehicleProfile):
            raise ValueError(
                "vehicle must be a dynamics.Vehicle or a VehicleProfile, got "
                f"{type(self.vehicle).__name__}"
            )
        v = self.max_speed_mps
        if v is not None and (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v > 0)
        ):
            raise ValueError(f"max_speed_mps must be a finite number > 0 m/s, got {v!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        for name in ("burden", "traction_limit", "exhaustive"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.preset not in ("tuned", "seed"):
            raise ValueError(f"preset must be 'tuned' or 'seed', got {self.preset!r}")
        if isinstance(self.k, bool) or not isinstance(self.k, int) or not 1 <= self.k <= 50:
            raise ValueError(f"k must be an integer in 1..50, got {self.k!r}")
        if self.heading not in ("auto", "tangent", "fixed"):
            raise ValueError(f"heading must be auto, tangent or fixed, got {self.heading!r}")
        if self.tightening not in ("local", "uniform"):
            raise ValueError(f"tightening must be 'local' or 'uniform', got {self.tightening!r}")
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"geometry must be 'time' or 'clearance', got {self.geometry!r}")
        positive = {
            "ds_m": self.ds_m,
            "heading_ds_m": self.heading_ds_m,
            "sample_dt_s": self.sample_dt_s,
            "sample_ds_m": self.sample_ds_m,
        }
        for name, value in positive.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
            if value < MIN_GRID_STEP[name]:
                raise ValueError(f"{name} must be at least {MIN_GRID_STEP[name]:g}, got {value!r}")
        if self.sample_dt_s > 0.1 or self.sample_ds_m > 0.1:
            raise ValueError("path samples must be at most 0.1 s and 0.1 m apart")
        for name, top in OPTION_MAXIMA.items():
            value = getattr(self, name)
            if not (_is_number(value) and 0 <= value <= top):
                raise ValueError(f"{name} must be a number in [0, {top:g}], got {value!r}")
        if self.f_safe_n is not None and not (
            _is_number(self.f_safe_n) and math.isfinite(self.f_safe_n) and self.f_safe_n >= 0
        ):
            raise ValueError(
                f"f_safe_n must be a finite number of newtons >= 0, got {self.f_safe_n!r}"
            )
        if self.mu is not None and not (
            _is_number(self.mu) and math.isfinite(self.mu) and self.mu > 0
        ):
            raise ValueError(f"mu must be a finite positive number, got {self.mu!r}")
        if self.time_budget_s is not None and not (
            _is_number(self.time_budget_s)
            and math.isfinite(self.time_budget_s)
            and self.time_budget_s > 0
        ):
            raise ValueError(f"time_budget_s must be a positive number, got {self.time_budget_s!r}")
        robust = self.robust
        if isinstance(robust, str):
            if robust not in SCENARIO_SETS:
                raise ValueError(
                    f"unknown robust scenario set {robust!r}; choose one of {sorted(SCENARIO_SETS)}"
                )
        elif robust is not None:
            scenarios = tuple(_scenario_from(s) for s in robust)
            if not scenarios:
                raise ValueError("a robust scenario set needs at least one scenario")
            if len(scenarios) > MAX_ROBUST_SCENARIOS:
                raise ValueError(f"at most {MAX_ROBUST_SCENARIOS} robust scenarios per query")
            object.__setattr__(self, "robust", scenarios)
        # Validates the nominal scenario's fields with the scenario's own messages.
        Scenario("nominal", bool(self.burden), self.burden_wheel, float(self.model_mass_scale))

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


def _as_pose(p: Any, role: str) -> Pose:
    if isinstance(p, Pose):
        return p
    if isinstance(p, Mapping):
        return Pose(float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0)))
    try:
        values = [float(v) for v in p]
    except (TypeError, ValueError):
        raise QueryError(f"{role} must be a Pose or (x, y, yaw), got {p!r}", "invalid") from None
    if len(values) not in (2, 3):
        raise QueryError(f"{role} must be (x, y[, yaw]), got {p!r}", "invalid")
    return Pose(*values)


@dataclass
class _Clock:
    budget_s: float | None
    deadline: Callable[[], bool] | None
    t0: float = field(default_factory=time.perf_counter)
    last: float = field(default_factory=time.perf_counter)
    stages: dict = field(default_factory=dict)

    def stage(self, name: str) -> None:
        now = time.perf_counter()
        self.stages[name] = round(self.stages.get(name, 0.0) + now - self.last, 6)
        self.last = now

    def expired(self) -> bool:
        over = self.budget_s is not None and time.perf_counter() - self.t0 > self.budget_s
        return bool(over or (self.deadline is not None and self.deadline()))

    def check(self, where: str) -> None:
        if self.expired():
            raise PlanTimeoutError(f"the time budget ran out {where}")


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
    clock = _Clock(options.time_budget_s, options.deadline)
    with prepared.exclusive():
        return _plan_prepared(prepared, start, goal, options, clock)


def _plan_reused(prepared: PreparedMap, start: Any, goal: Any, options: PlanOptions) -> PlanResult:
    t0 = time.perf_counter()
    start_p, goal_p = _as_pose(start, "start"), _as_pose(goal, "goal")
    key = query_key(start_p, goal_p, options.resolve_vehicle(prepared.vehicle), options)
    found = prepared.plans.get(key)
    if found is not None:
        return found
    hurry = Hurry(options.time_budget_s, options.deadline)
    clock = _Clock(options.time_budget_s, hurry.deadline if options.deadline else None, t0, t0)
    with prepared.exclusive():
        result = _plan_prepared(prepared, start_p, goal_p, options, clock)
    if not hurry.cut(time.perf_counter() - t0):
        prepared.plans.put(key, result)
    return result


def _plan_prepared(
    prepared: PreparedMap, start: Any, goal: Any, options: PlanOptions, clock: _Clock
) -> PlanResult:
    """The stages in order, over one ``CandidatePlan`` record per candidate route."""
    start_p, goal_p = _as_pose(start, "start"), _as_pose(goal, "goal")
    used = options.vehicle_profile(prepared.vehicle)
    geom = prepared.territory.geometry
    if prepared.graph is None or geom.is_empty:
        why = "the map has no useful territory for this vehicle "
        why += f"(swept radius {used.vehicle.swept_radius_m:.3f} m)"
        return PlanResult("no_path", why, start_p, goal_p, vehicle=_vehicle_summary(used))
    _check_footprint(prepared, used.vehicle)
    try:
        # Routing weights are the prepared vehicle's (a ranking heuristic; same geometry); the
        # limits of this query's vehicle enter the profiles and the verification.
        routes = find_candidates(
            prepared.routes(), prepared.territory, start_p, goal_p, prepared.vehicle, k=options.k
        )
    except NoPath as exc:
        clock.stage("candidates")
        return PlanResult(
            "no_path",
            exc.reason,
            start_p,
            goal_p,
            stage_times_s=clock.stages,
            vehicle=_vehicle_summary(used),
        )
    records = [CandidatePlan(i, route, PathVariant("clearance")) for i, route in enumerate(routes)]
    clock.stage("candidates")
    clock.check("after finding candidates")

    fit = partial(fit_candidate, geometry=geom, margin_m=options.spline_margin_m)
    records = _each(records, clock, "fitting splines", fit)
    clock.stage("splines")
    clock.check("after fitting splines")

    q = SpeedQuery(
        start_p,
        goal_p,
        used.vehicle,
        options.heading,
        options.heading_ds_m,
        options.ds_m,
        prepared.zones,
    )
    paths = _Paths(geom, options)
    profile = partial(_profile_candidate, q=q, paths=paths, options=options, clock=clock)
    records = _each(records, clock, "computing speed profiles", profile)
    clock.stage("profile")
    clock.check("after the speed profiles")

    settings = options.verify_settings()
    records, stopped = verify_candidates(
        records, settings, options.tightening, options.exhaustive, clock.expired
    )
    clock.stage("verification")
    return _answer(start_p, goal_p, used, records, settings, options, clock, stopped)


def _check_footprint(prepared: PreparedMap, vehicle: Vehicle) -> None:
    """ValueError if the map was prepared for a vehicle of another footprint."""
    if not math.isclose(vehicle.swept_radius_m, prepared.vehicle.swept_radius_m):
        raise ValueError(
            "the map was prepared for a vehicle of swept radius "
            f"{prepared.vehicle.swept_radius_m:.3f} m, not {vehicle.swept_radius_m:.3f} m: "
            "prepare it for this vehicle"
        )


def _each(
    records: list[CandidatePlan],
    clock: _Clock,
    doing: str,
    stage: Callable[[CandidatePlan], CandidatePlan],
) -> list[CandidatePlan]:
    """``stage`` applied to every record, checking the budget between candidates: nothing is
    verified yet, so running out here is a timeout, and the worker is freed one candidate after
    the deadline instead of k candidates after it."""
    out = []
    for i, record in enumerate(records):
        if i:
            clock.check(f"{doing} ({i} of {len(records)} candidates done)")
        out.append(stage(record))
    return out


class _Paths:
    """The territory's prepared boundary and margin region, built on first use and shared by
    the query's paths."""

    def __init__(self, geometry: Any, options: PlanOptions) -> None:
        self.geometry, self._margin_m = geometry, options.spline_margin_m
        self._boundary: Any = None
        self._keep: Any = None

    def boundary(self) -> Any:
        if self._boundary is None:
            self._boundary = prepared_boundary(self.geometry)
        return self._boundary

    def keep(self) -> Any:
        if self._keep is None:
            self._keep = keep_region(self.geometry, self._margin_m, self.boundary())
        return self._keep

    def variant(self, geometry: str, spline: Any) -> PathVariant:
        """A path of that geometry with its memoised view and its clearance, computed on first
        use: branch and bound simulates few candidates, and the exact distances of a long route
        cost more than its profile (0.3 s per 560 m route on the Moving AI warehouse at 3 m
        cells)."""
        clearance = LazyClearance(spline, self.geometry, self.boundary)
        return PathVariant(geometry, spline, CachedPath(spline), clearance)


def _profile_candidate(
    record: CandidatePlan, q: SpeedQuery, paths: _Paths, options: PlanOptions, clock: _Clock
) -> CandidatePlan:
    """The speed stage of one candidate: the yaw law and profile of its skeleton spline and, with
    ``geometry="time"``, of its route bent for time when that is faster on the coarse profile."""
    if record.skeleton.spline is None:
        return record
    base = search_heading(paths.variant("clearance", record.skeleton.spline), q)
    if base.heading is not None:
        base = dense_profile(base, q)
    record = replace(record, skeleton=base)
    if base.heading is None or options.geometry != "time" or clock.expired():
        # Past the deadline the optional bending is skipped; the next candidate's check (or the
        # stage's) then stops the query as it would without it.
        return record
    clock.stage("profile")
    score = coarse_score(base.heading, q.start, q.goal, q.vehicle, q.heading_ds_m, q.zones)
    spline = bent_spline(record, paths.keep(), score, float(options.clearance_weight))
    clock.stage("geometry")
    if spline is None:
        return record
    # The yaw law is searched again on the bent path: the skeleton's is often not its best
    # (a few % of the coarse time on the Nav2 warehouse).
    bent = search_heading(paths.variant("time", spline), q)
    if bent.heading is None:
        return record
    clock.stage("geometry")
    if bent.coarse_s >= base.coarse_s:
        return record
    return replace(record, bent=dense_profile(bent, q))


def _answer(
    start: Pose,
    goal: Pose,
    used: VehicleProfile,
    records: list[CandidatePlan],
    settings: VerifySettings,
    options: PlanOptions,
    clock: _Clock,
    stopped: bool,
) -> PlanResult:
    """The result once every candidate is ranked: the chosen path's verified profile, sampled;
    ``no_safe_speed`` without one; ``PlanTimeoutError`` if the budget stopped the search first
    (candidates left unsimulated might have passed: "no safe speed" would be a guess)."""
    chosen = next(((r, v) for r in records for v in r.variants if v.chosen), None)
    ranked = [v.ranked for r in records for v in r.variants]
    if chosen is None and stopped:
        simulated = sum(rk.verified is not None for rk in ranked)
        raise PlanTimeoutError(
            f"the time budget ran out verifying candidates ({simulated} of {len(records)} "
            "simulated, none passed)"
        )
    vehicle = used.vehicle
    if chosen is None:
        whys = sorted({rk.reason for rk in ranked if rk.reason})
        return PlanResult(
            "no_safe_speed",
            "no candidate has a verified safe speed profile: " + "; ".join(whys),
            start,
            goal,
            f_safe_n=float(vehicle.f_safe),
            candidates=tuple(records),
            stage_times_s=clock.stages,
            vehicle=_vehicle_summary(used),
        )
    record, path = chosen
    ver = path.ranked.verified
    prof, vd, skeleton = ver.profile, ver.verdict, record.skeleton
    samples = sample_path(prof, options.sample_dt_s, options.sample_ds_m)
    clock.stage("samples")
    stages = {**clock.stages, "total": round(time.perf_counter() - clock.t0, 6)}
    skeleton_s = skeleton.lower_bound_s
    return PlanResult(
        status="ok",
        reason="",
        start=start,
        goal=goal,
        duration_s=float(prof.duration_s),
        length_m=float(prof.length_m),
        lower_bound_s=float(ver.lower_bound_s),
        min_vertical_force_n=float(vd.min_vertical_force_n),
        min_vertical_force_xy=vd.min_vertical_force_xy,
        min_vertical_force_time_s=float(vd.min_vertical_force_time_s),
        f_safe_n=float(vehicle.f_safe),
        max_traction_use=float(vd.max_traction_use),
        slip_time_s=float(vd.slip_time_s),
        max_tracking_error_m=float(vd.max_tracking_error_m),
        min_clearance_m=path.min_clearance_m,
        heading_mode=prof.heading.mode,
        heading_offset_rad=float(prof.heading.offset_rad),
        spline=path.spline,
        geometry=path.geometry,
        skeleton_lower_bound_s=skeleton_s,
        geometry_saved_s=None if skeleton_s is None else float(skeleton_s - ver.lower_bound_s),
        skeleton_spline=skeleton.spline,
        profile=prof,
        samples=samples,
        candidates=tuple(records),
        verification=Verification.of(ver, settings),
        stage_times_s=stages,
        simulation=vd.results[0] if vd.results else None,
        vehicle=_vehicle_summary(used),
        binding=tuple(
            {"from_s": round(a, 4), "to_s": round(b, 4), "limit": name}
            for a, b, name in prof.binding
        ),
    )


def _vehicle_summary(used: VehicleProfile) -> dict[str, Any]:
    """The vehicle profile a result was planned for: name, content hash, operating limits."""
    return {
        "name": used.name,
        "content_hash": used.content_hash,
        "swept_radius_m": used.vehicle.swept_radius_m,
        "total_mass_kg": used.vehicle.total_mass_kg,
        "limits": used.to_mapping()["limits"],
    }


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
            "invalid_query",
            str(exc),
            _safe_pose(start),
            _safe_pose(goal),
            candidates=(),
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
        return _as_pose(p, "pose")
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
