"""The fastest verified non-rollover path: the whole query pipeline (DESIGN §4) → ``PlanResult``.

Per map (``prepare_map``, cacheable by the caller): the useful territory and the weighted skeleton.
Per query (``plan_prepared``): attach start and goal, k diverse candidates, a spline per candidate,
the yaw law and time-optimal profile per candidate (its lower bound T_lb), then closed-loop
verification in order of T_lb with local tightening, stopping once the next T_lb exceeds the best
verified time (branch and bound).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely

from dynamics.profile import VehicleProfile
from dynamics.simulate import LaneResult
from dynamics.vehicle import Vehicle
from planner.graph.candidates import Candidate, find_candidates
from planner.graph.skeleton import build_skeleton
from planner.graph.weights import weight_graph
from planner.maps import LocalisationSettings, Map, map_content_hash
from planner.path.heading import Heading, heading_options, make_heading
from planner.path.optimise import keep_region, optimise_route
from planner.path.path_cache import CachedPath
from planner.path.splines import PathSpline, SplineError, fit_spline
from planner.plan_cache import Hurry, PlanCache, query_key
from planner.space.ezone import Territory, territory
from planner.speed.caps import SpeedZones
from planner.speed.profile import Profile, ProfileInfeasibleError, time_optimal_profile
from planner.types import STATUSES, NoPath, PlanTimeoutError, Pose, QueryError
from planner.verify.score import Ranked, Scenario, Trial, VerifySettings, branch_and_bound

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
MAX_SIMULATION_HORIZON_S = 600.0

#: Spacing (m) of the spline samples used for clearance and candidate polylines.
CLEARANCE_STEP_M = 0.05
CANDIDATE_POINT_STEP_M = 0.5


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
        if self.controller not in ("pid", "rfpt5", "rfpt6", "feedforward"):
            raise ValueError(f"controller must be pid, rfpt5 or rfpt6, got {self.controller!r}")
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
        for name in ("slip_tolerance_s", "spline_margin_m", "clearance_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.f_safe_n is not None and not (
            isinstance(self.f_safe_n, int | float) and math.isfinite(self.f_safe_n)
        ):
            raise ValueError(f"f_safe_n must be a finite number of newtons, got {self.f_safe_n!r}")
        if self.mu is not None and not (
            isinstance(self.mu, int | float) and math.isfinite(self.mu) and self.mu > 0
        ):
            raise ValueError(f"mu must be a finite positive number, got {self.mu!r}")
        if self.time_budget_s is not None and not (
            isinstance(self.time_budget_s, int | float) and self.time_budget_s > 0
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
    plans: PlanCache = field(default_factory=PlanCache, init=False, repr=False, compare=False)

    def exclusive(self) -> Any:
        """A context manager (re-entrant lock): hold it while this map's geometries are used."""
        return self.territory.exclusive()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("plans", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        object.__setattr__(self, "plans", PlanCache())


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
    )


@dataclass(frozen=True)
class PathSamples:
    """The chosen path sampled in time. Every array Shape (N,).

    Attributes:
        t (s), x, y (m), yaw (rad), v (m/s, speed of the mass centre), omega (rad/s, yaw rate),
        s (m, arc length), accel (m/s², path acceleration s̈).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    s: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class PlanResult:
    """The answer to a query (DESIGN §4–§5).

    Attributes:
        status: ``ok``, ``no_path``, ``no_safe_speed`` or ``invalid_query``.
        reason: why, when not ``ok`` (empty otherwise).
        start, goal: the query poses.
        duration_s, length_m: traversal time (s) and path length (m) of the chosen path.
        lower_bound_s: its untightened profile time T_lb (s).
        min_vertical_force_n: smallest vertical floor force in the verifying simulation (N),
            ``min_vertical_force_xy`` where (m), ``min_vertical_force_time_s`` when (s).
        f_safe_n: the rollover limit planned for (N).
        max_traction_use: largest |F_f| / (μ F_z) in the simulation; ``slip_time_s`` total slip.
        max_tracking_error_m: largest position error in the simulation (m).
        min_clearance_m: smallest distance from the path to the territory edge (m).
        heading_mode, heading_offset_rad: the chosen yaw law.
        spline: the chosen path; ``profile``: its verified speed profile.
        geometry: the chosen path's geometry: ``time`` (bent for time, ``planner.path.optimise``) or
            ``clearance`` (the skeleton route's spline).
        skeleton_lower_bound_s: the profile lower bound T_lb of the chosen candidate's skeleton
            route (s); ``geometry_saved_s``: it minus the chosen path's T_lb (s, 0 when the
            skeleton route was chosen); ``skeleton_spline``: that route's spline.
        samples: the chosen path sampled at <= 0.1 s and <= 0.1 m.
        candidates: one dict per candidate route (figures, status, why it lost).
        verification: method, rounds and simulated profiles of the chosen candidate.
        stage_times_s: wall time per stage (s).
        simulation: the verifying simulation of the first scenario (for plots).
    """

    status: str
    reason: str
    start: Pose
    goal: Pose
    duration_s: float | None = None
    length_m: float | None = None
    lower_bound_s: float | None = None
    min_vertical_force_n: float | None = None
    min_vertical_force_xy: tuple[float, float] | None = None
    min_vertical_force_time_s: float | None = None
    f_safe_n: float | None = None
    max_traction_use: float | None = None
    slip_time_s: float | None = None
    max_tracking_error_m: float | None = None
    min_clearance_m: float | None = None
    heading_mode: str | None = None
    heading_offset_rad: float | None = None
    spline: PathSpline | None = field(default=None, repr=False)
    geometry: str | None = None
    skeleton_lower_bound_s: float | None = None
    geometry_saved_s: float | None = None
    skeleton_spline: PathSpline | None = field(default=None, repr=False)
    profile: Profile | None = field(default=None, repr=False)
    samples: PathSamples | None = field(default=None, repr=False)
    candidates: tuple[dict, ...] = ()
    verification: dict | None = None
    stage_times_s: dict | None = None
    simulation: LaneResult | None = field(default=None, repr=False)
    vehicle: dict | None = None
    binding: tuple[dict, ...] = ()

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: DESIGN §5's keys (status, duration_s, length_m, min_vertical_force_n,
        path [{t, x, y, yaw, v}], candidates) plus the other figures."""
        path: list[dict[str, float]] = []
        if self.samples is not None:
            sm = self.samples
            path = [
                {
                    "t": round(float(sm.t[i]), 4),
                    "x": round(float(sm.x[i]), 4),
                    "y": round(float(sm.y[i]), 4),
                    "yaw": round(float(sm.yaw[i]), 5),
                    "v": round(float(sm.v[i]), 4),
                    "omega": round(float(sm.omega[i]), 5),
                    "s": round(float(sm.s[i]), 4),
                }
                for i in range(sm.t.size)
            ]
        where = None
        if self.min_vertical_force_xy is not None:
            where = {
                "x": self.min_vertical_force_xy[0],
                "y": self.min_vertical_force_xy[1],
                "t": self.min_vertical_force_time_s,
            }
        return {
            "status": self.status,
            "reason": self.reason,
            "duration_s": self.duration_s,
            "length_m": self.length_m,
            "min_vertical_force_n": self.min_vertical_force_n,
            "path": path,
            "candidates": [dict(c) for c in self.candidates],
            "start": {"x": self.start.x_m, "y": self.start.y_m, "yaw": self.start.yaw_rad},
            "goal": {"x": self.goal.x_m, "y": self.goal.y_m, "yaw": self.goal.yaw_rad},
            "lower_bound_s": self.lower_bound_s,
            "min_vertical_force_at": where,
            "f_safe_n": self.f_safe_n,
            "max_traction_use": self.max_traction_use,
            "slip_time_s": self.slip_time_s,
            "max_tracking_error_m": self.max_tracking_error_m,
            "min_clearance_m": self.min_clearance_m,
            "heading": {"mode": self.heading_mode, "offset_rad": self.heading_offset_rad},
            "nurbs": self.spline.to_nurbs().to_dict() if self.spline is not None else None,
            "geometry": self.geometry,
            "skeleton_lower_bound_s": self.skeleton_lower_bound_s,
            "geometry_saved_s": self.geometry_saved_s,
            "skeleton_route": _spline_points(self.skeleton_spline),
            "verification": self.verification,
            "stage_times_s": self.stage_times_s,
            "vehicle": self.vehicle,
            "binding": [dict(b) for b in self.binding],
        }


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


class _Clearance:
    """``_clearance_fn`` computed on first use: branch and bound simulates few candidates, and
    the exact distances of a long route cost more than its profile (0.3 s per 560 m route on
    the Moving AI warehouse at 3 m cells)."""

    def __init__(self, spline: PathSpline, geometry, boundary: Callable[[], Any]) -> None:
        self._args = (spline, geometry, boundary)
        self._fn: tuple[Callable, float] | None = None

    def _get(self) -> tuple[Callable, float]:
        if self._fn is None:
            spline, geometry, boundary = self._args
            self._fn = _clearance_fn(spline, geometry, boundary())
        return self._fn

    def __call__(self, s: np.ndarray) -> np.ndarray:
        return self._get()[0](s)

    @property
    def minimum_m(self) -> float:
        """Smallest clearance along the spline (m)."""
        return self._get()[1]


def _clearance_fn(spline: PathSpline, geometry, boundary=None) -> tuple[Callable, float]:
    """Clearance along ``spline`` (m): distance to the territory's boundary.

    ``boundary``: ``_prepared_boundary(geometry)``, to reuse across candidates (the same exact
    distance as ``planner.graph.skeleton.boundary_distance``, via GEOS's indexed prepared distance).
    """
    boundary = _prepared_boundary(geometry) if boundary is None else boundary
    s = np.linspace(
        0.0, spline.length_m, max(int(math.ceil(spline.length_m / CLEARANCE_STEP_M)), 2) + 1
    )
    c = np.asarray(shapely.distance(boundary, shapely.points(spline.position(s))), dtype=float)
    return (lambda q: np.interp(np.asarray(q, float), s, c)), float(c.min())


def _prepared_boundary(geometry):
    boundary = shapely.boundary(geometry)
    shapely.prepare(boundary)
    return boundary


def choose_heading(
    path: CachedPath,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    mode: str = "auto",
    ds_m: float = 0.3,
    zones: SpeedZones | None = None,
) -> tuple[Heading, float]:
    """The yaw law that makes ``path`` fastest, by the profile time on a coarse grid.

    Returns:
        ``(heading, coarse profile time in s)``.

    Raises:
        ProfileInfeasibleError: no yaw law admits any motion.
    """
    com = vehicle.center_of_mass_body
    symmetric = bool(com[0] == 0.0 and com[1] == 0.0)
    options = heading_options(path, start.yaw_rad, goal.yaw_rad, n_offsets=6, symmetric=symmetric)
    if mode == "tangent":
        options = [h for h in options if h.mode == "tangent"]
    elif mode == "fixed":
        options = [h for h in options if h.mode == "fixed"]
    best: tuple[Heading, float] | None = None
    last_error: ProfileInfeasibleError | None = None
    for h in options:
        try:
            t = time_optimal_profile(
                path, h, vehicle, ds_m=ds_m, dense=False, zones=zones
            ).duration_s
        except ProfileInfeasibleError as exc:
            last_error = exc
            continue
        if best is None or t < best[1]:
            best = (h, t)
    if best is None:
        raise last_error or ProfileInfeasibleError("no yaw law admits any motion", 0.0)
    return best


@dataclass(frozen=True)
class _Variant:
    """One path of a candidate entering branch and bound: its skeleton route's spline
    (``geometry="clearance"``) or the spline bent for time (``"time"``)."""

    candidate: int
    geometry: str
    spline: PathSpline | None
    cached: CachedPath | None
    trial: Trial
    heading: Heading | None = None
    bound_s: float | None = None
    clearance: _Clearance | None = None
    coarse_s: float | None = None

    @property
    def clear_min_m(self) -> float | None:
        """Smallest clearance along the path (m), computed when first asked for."""
        return None if self.clearance is None else self.clearance.minimum_m


def _profiled(
    i: int,
    geometry: str,
    cached: CachedPath,
    heading: Heading,
    coarse_s: float,
    clearance: _Clearance,
    vehicle: Vehicle,
    options: PlanOptions,
    zones: SpeedZones | None = None,
) -> _Variant:
    """The dense profile of one path with its yaw law, as a branch-and-bound trial."""
    spline = cached.path
    fn = cmin = clearance
    try:
        prof = time_optimal_profile(cached, heading, vehicle, ds_m=options.ds_m, zones=zones)
    except ProfileInfeasibleError as exc:
        return _Variant(
            i, geometry, spline, cached, Trial(i, None, fn, exc.reason), None, None, cmin
        )
    if prof.duration_s > MAX_SIMULATION_HORIZON_S:
        # Verifying it would simulate more than the horizon at 1 ms steps per scenario.
        why = f"traversal time over the simulation horizon of {MAX_SIMULATION_HORIZON_S:g} s"
        return _Variant(i, geometry, spline, cached, Trial(i, None, fn, why), None, None, cmin)
    trial = Trial(i, prof, fn)
    return _Variant(
        i, geometry, spline, cached, trial, heading, float(prof.duration_s), cmin, coarse_s
    )


def _profile_variants(
    candidates: list[Candidate],
    splines: list[PathSpline | None],
    reasons: list[str],
    geom: Any,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    options: PlanOptions,
    clock: _Clock,
    zones: SpeedZones | None = None,
) -> list[_Variant]:
    """Per candidate: yaw law and profile of its skeleton spline (one variant each, in candidate
    order) and, with ``geometry="time"``, of its bent path when that is faster on the coarse
    profile (appended after them, keyed by the same candidate)."""
    # The prepared boundary is shared by the candidates' clearances, made when one needs it.
    boundary = functools.cache(lambda: _prepared_boundary(geom))
    keep = None
    base: list[_Variant] = []
    bent: list[_Variant] = []
    for i, spline in enumerate(splines):
        if i:
            clock.check(f"computing speed profiles ({i} of {len(splines)} candidates done)")
        if spline is None:
            base.append(_Variant(i, "clearance", None, None, Trial(i, None, None, reasons[i])))
            continue
        clearance = _Clearance(spline, geom, boundary)
        cached = CachedPath(spline)
        try:
            heading, coarse = choose_heading(
                cached, start, goal, vehicle, options.heading, options.heading_ds_m, zones
            )
        except ProfileInfeasibleError as exc:
            trial = Trial(i, None, clearance, exc.reason)
            base.append(_Variant(i, "clearance", spline, cached, trial, None, None, clearance))
            continue
        base.append(
            _profiled(i, "clearance", cached, heading, coarse, clearance, vehicle, options, zones)
        )
        if options.geometry != "time" or clock.expired():
            # Past the deadline the optional bending is skipped; the next candidate's check (or
            # the stage's) then stops the query as it would without it.
            continue
        clock.stage("profile")
        if keep is None:
            keep = keep_region(geom, options.spline_margin_m, boundary())
        found = optimise_route(
            candidates[i].points,
            candidates[i].clearance_m,
            keep,
            _coarse_score(heading, start, goal, vehicle, options.heading_ds_m, zones),
            clearance_weight=float(options.clearance_weight),
        )
        clock.stage("geometry")
        if found is None:
            continue
        # The yaw law is searched again on the bent path: the skeleton's is often not its best
        # (a few % of the coarse time on the Nav2 warehouse).
        bent_cached = CachedPath(found.spline)
        try:
            h, bent_coarse = choose_heading(
                bent_cached, start, goal, vehicle, options.heading, options.heading_ds_m, zones
            )
        except ProfileInfeasibleError:
            continue
        clock.stage("geometry")
        if bent_coarse < coarse:
            clear = _Clearance(found.spline, geom, boundary)
            bent.append(
                _profiled(i, "time", bent_cached, h, bent_coarse, clear, vehicle, options, zones)
            )
    clock.stage("profile")
    return base + bent


def _same_heading(
    path: PathSpline, like: Heading, start: Pose, goal: Pose, vehicle: Vehicle
) -> Heading:
    """``like``'s yaw law (mode and offset) rebuilt on another path between the same poses."""
    com = vehicle.center_of_mass_body
    symmetric = bool(com[0] == 0.0 and com[1] == 0.0)
    return make_heading(
        path, start.yaw_rad, goal.yaw_rad, like.mode, like.offset_rad, symmetric=symmetric
    )


def _coarse_score(
    like: Heading,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    ds_m: float,
    zones: SpeedZones | None = None,
) -> Callable[[PathSpline], float]:
    """Coarse grid-only profile time (s) of a path with ``like``'s yaw law (inf if none)."""

    def score(path: PathSpline) -> float:
        h = _same_heading(path, like, start, goal, vehicle)
        try:
            return time_optimal_profile(
                CachedPath(path), h, vehicle, ds_m=ds_m, dense=False, zones=zones
            ).duration_s
        except ProfileInfeasibleError:
            return math.inf

    return score


def sample_path(profile: Profile, dt_s: float = 0.05, ds_m: float = 0.1) -> PathSamples:
    """The profile sampled at the grid times and every ``dt_s`` (and at most ``ds_m`` apart)."""
    t_grid = np.arange(0.0, profile.duration_s, dt_s)
    # The profile grid is at most ds_m apart in s when ds_m >= its spacing; add midpoints if not.
    s_step = float(np.max(np.diff(profile.s)))
    extra = max(int(math.ceil(s_step / ds_m)), 1)
    t_s = np.interp(
        np.linspace(0.0, profile.length_m, extra * (profile.s.size - 1) + 1), profile.s, profile.t
    )
    t = np.unique(np.concatenate([t_grid, t_s, [profile.duration_s]]))
    # Drop near-duplicates (they would collide once rounded for JSON); keep the end time.
    keep = np.concatenate([[True], np.diff(t) > 1e-3])
    t = t[keep]
    t[-1] = profile.duration_s
    s, sdot, sddot = profile.states_at(t)
    pos = profile.path.position(s)
    q, dq, _ = profile.heading.evaluate(profile.path, s)
    return PathSamples(
        t=t, x=pos[:, 0], y=pos[:, 1], yaw=q, v=sdot, omega=dq * sdot, s=s, accel=sddot
    )


def _spline_points(spline: PathSpline | None) -> list | None:
    """Points every ``CANDIDATE_POINT_STEP_M`` (or fewer) along a spline, rounded to mm."""
    if spline is None:
        return None
    n = max(int(spline.length_m / CANDIDATE_POINT_STEP_M), 2)
    return np.round(spline.position(np.linspace(0.0, spline.length_m, n)), 3).tolist()


def _rows(
    candidates: list[Candidate], variants: list[_Variant], ranked: list[Ranked], reasons: list[str]
) -> tuple[dict, ...]:
    """One row per candidate: its chosen variant, else its variant of the lower bound (the bent
    path when it has one and that is faster); ``geometry`` says which, ``skeleton_*`` the route."""
    rows = []
    for i, cand in enumerate(candidates):
        mine = [j for j, v in enumerate(variants) if v.candidate == i]
        chosen = [j for j in mine if ranked[j].status == "chosen"]
        j = chosen[0] if chosen else min(mine, key=lambda j: variants[j].trial.lower_bound_s)
        v = variants[j]
        row = _candidate_row(i, cand, v.spline, v.heading, ranked[j], v.bound_s, reasons[i])
        row["geometry"] = v.geometry
        row["skeleton_lower_bound_s"] = variants[i].bound_s
        row["skeleton_points"] = (
            _spline_points(variants[i].spline) if v.geometry == "time" else None
        )
        rows.append(row)
    return tuple(rows)


def _candidate_row(
    rank: int,
    cand: Candidate,
    spline: PathSpline | None,
    heading: Heading | None,
    ranked: Ranked | None,
    lower_bound: float | None,
    reason: str,
) -> dict[str, Any]:
    points = (
        spline.position(
            np.linspace(0.0, spline.length_m, max(int(spline.length_m / CANDIDATE_POINT_STEP_M), 2))
        )
        if spline is not None
        else np.asarray(cand.points)
    )
    row: dict[str, Any] = {
        "rank": rank,
        "status": ranked.status if ranked is not None else "rejected",
        "chosen": bool(ranked is not None and ranked.status == "chosen"),
        "rejected_reason": None,
        "length_m": float(spline.length_m) if spline is not None else float(cand.length_m),
        "route_weight_s": float(cand.weight_s),
        "min_clearance_m": float(cand.min_clearance_m),
        "lower_bound_s": lower_bound,
        "verified_duration_s": None,
        "heading_mode": heading.mode if heading is not None else None,
        "points": np.round(points, 3).tolist(),
    }
    why = reason if ranked is None else ranked.reason
    if not row["chosen"]:
        row["rejected_reason"] = why or "not verified"
    if ranked is not None and ranked.verified is not None:
        ver = ranked.verified
        vd = ver.verdict
        row.update(
            verified_duration_s=float(ver.duration_s) if ver.passed else None,
            min_vertical_force_n=float(vd.min_vertical_force_n),
            slip_time_s=float(vd.slip_time_s),
            max_traction_use=float(vd.max_traction_use),
            max_tracking_error_m=float(vd.max_tracking_error_m),
            verification_rounds=int(ver.iterations),
            simulated_profiles=int(ver.simulated_profiles),
            simulated_cycles=int(ver.simulated_cycles),
        )
    return row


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
    start_p, goal_p = _as_pose(start, "start"), _as_pose(goal, "goal")
    used = options.vehicle_profile(prepared.vehicle)
    vehicle = used.vehicle
    geom = prepared.territory.geometry
    if prepared.graph is None or geom.is_empty:
        return PlanResult(
            "no_path",
            "the map has no useful territory for this vehicle "
            f"(swept radius {vehicle.swept_radius_m:.3f} m)",
            start_p,
            goal_p,
            vehicle=_vehicle_summary(used),
        )
    if not math.isclose(vehicle.swept_radius_m, prepared.vehicle.swept_radius_m):
        raise ValueError(
            "the map was prepared for a vehicle of swept radius "
            f"{prepared.vehicle.swept_radius_m:.3f} m, not {vehicle.swept_radius_m:.3f} m: "
            "prepare it for this vehicle"
        )
    try:
        # Routing weights are the prepared vehicle's (a ranking heuristic; same geometry); the
        # limits of this query's vehicle enter the profiles and the verification.
        candidates = find_candidates(
            prepared.graph, prepared.territory, start_p, goal_p, prepared.vehicle, k=options.k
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
    clock.stage("candidates")
    clock.check("after finding candidates")

    splines: list[PathSpline | None] = []
    reasons: list[str] = []
    n_cand = len(candidates)
    for j, cand in enumerate(candidates):
        if j:
            # Per candidate: nothing is verified yet, so running out here is a timeout, and
            # the worker is freed one spline after the deadline instead of k splines after it.
            clock.check(f"fitting splines ({j} of {n_cand} candidates done)")
        try:
            splines.append(fit_spline(cand.points, geom, options.spline_margin_m, cand.clearance_m))
            reasons.append("")
        except SplineError as exc:
            splines.append(None)
            reasons.append(f"no smooth path: {exc}")
    clock.stage("splines")
    clock.check("after fitting splines")

    variants = _profile_variants(
        candidates, splines, reasons, geom, start_p, goal_p, vehicle, options, clock, prepared.zones
    )
    # Keyed by position: a candidate's bent path is a second trial of the same candidate.
    trials = [replace(v.trial, key=pos) for pos, v in enumerate(variants)]
    clock.check("after the speed profiles")

    settings = options.verify_settings()
    stopped: list[bool] = []

    def out_of_time() -> bool:
        if clock.expired():
            stopped.append(True)
            return True
        return False

    best, ranked = branch_and_bound(
        trials,
        settings,
        method=options.tightening,
        exhaustive=options.exhaustive,
        deadline=out_of_time,
    )
    clock.stage("verification")
    for v in variants:
        # The memoised profile problems are large and only the verification reuses them.
        if v.cached is not None:
            v.cached.clear()
    if best is None and stopped:
        # Candidates left unsimulated might have passed: "no safe speed" would be a guess.
        simulated = sum(r.verified is not None for r in ranked)
        raise PlanTimeoutError(
            f"the time budget ran out verifying candidates ({simulated} of {n_cand} "
            "simulated, none passed)"
        )
    rows = _rows(candidates, variants, ranked, reasons)
    if best is None:
        whys = sorted({r.reason for r in ranked if r.reason})
        return PlanResult(
            "no_safe_speed",
            "no candidate has a verified safe speed profile: " + "; ".join(whys),
            start_p,
            goal_p,
            f_safe_n=float(vehicle.f_safe),
            candidates=rows,
            stage_times_s=clock.stages,
            vehicle=_vehicle_summary(used),
        )
    ver = ranked[best].verified
    assert ver is not None and ver.passed
    chosen, skeleton = variants[best], variants[variants[best].candidate]
    prof = ver.profile
    vd = ver.verdict
    samples = sample_path(prof, options.sample_dt_s, options.sample_ds_m)
    clock.stage("samples")
    stages = dict(clock.stages)
    stages["total"] = round(time.perf_counter() - clock.t0, 6)
    return PlanResult(
        status="ok",
        reason="",
        start=start_p,
        goal=goal_p,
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
        min_clearance_m=chosen.clear_min_m,
        heading_mode=prof.heading.mode,
        heading_offset_rad=float(prof.heading.offset_rad),
        spline=chosen.spline,
        geometry=chosen.geometry,
        skeleton_lower_bound_s=skeleton.bound_s,
        geometry_saved_s=(
            None if skeleton.bound_s is None else float(skeleton.bound_s - ver.lower_bound_s)
        ),
        skeleton_spline=skeleton.spline,
        profile=prof,
        samples=samples,
        candidates=rows,
        verification={
            "method": ver.method,
            "rounds": ver.iterations,
            "simulated_profiles": ver.simulated_profiles,
            "simulated_cycles": ver.simulated_cycles,
            "scenarios": [s.name for s in settings.scenarios],
            "controller": f"{settings.controller_kind}/{settings.controller_preset}",
            "slip_tolerance_s": settings.slip_tolerance_s,
        },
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
    op = used.vehicle.operating
    return {
        "name": used.name,
        "content_hash": used.content_hash,
        "swept_radius_m": used.vehicle.swept_radius_m,
        "total_mass_kg": used.vehicle.total_mass_kg,
        "limits": {
            "max_speed_mps": op.max_speed_mps,
            "max_accel_mps2": op.max_accel_mps2,
            "max_decel_mps2": op.max_decel_mps2,
            "max_yaw_rate_radps": op.max_yaw_rate_radps,
            "traction_fraction": op.traction_fraction,
        },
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
    "make_heading",
    "plan",
    "plan_prepared",
    "prepare_map",
    "sample_path",
]
