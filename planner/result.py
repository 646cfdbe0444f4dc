"""What a query produces: one record per candidate as the stages fill it in, and the answer.

``CandidatePlan`` is the single record a candidate route carries through the stages (route →
skeleton spline → yaw law and profile → the path bent for time → verification); each path that
enters branch and bound is a ``PathVariant`` of it. Every stage returns the record with its own
fields set (``dataclasses.replace``), so no stage keeps lists aligned by index. ``PlanResult``
keeps the records; ``to_dict`` renders them as DESIGN §5's candidate rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.types import STATUSES, Pose

if TYPE_CHECKING:
    from collections.abc import Callable

    from dynamics.profile import VehicleProfile
    from dynamics.simulate import LaneResult
    from planner.graph.candidates import Candidate
    from planner.path.heading import Heading
    from planner.path.path_cache import CachedPath
    from planner.path.splines import PathSpline
    from planner.space.clearance import LazyClearance
    from planner.speed.profile import Profile
    from planner.speed.samples import PathSamples
    from planner.verify.branch import Ranked
    from planner.verify.search import Verified
    from planner.verify.verdict import VerifySettings

#: Spacing (m) of the spline samples in a candidate row's polyline.
CANDIDATE_POINT_STEP_M = 0.5


def spline_points(spline: PathSpline | None) -> list | None:
    """Points every ``CANDIDATE_POINT_STEP_M`` (or fewer) along a spline, rounded to mm."""
    if spline is None:
        return None
    n = max(int(spline.length_m / CANDIDATE_POINT_STEP_M), 2)
    return np.round(spline.position(np.linspace(0.0, spline.length_m, n)), 3).tolist()


@dataclass(frozen=True)
class PathVariant:
    """One path of a candidate that enters branch and bound.

    Attributes:
        geometry: ``clearance`` (the skeleton route's spline) or ``time`` (bent for time).
        spline: the path; ``None`` when none was found (``reason`` says why).
        path: the memoised view of ``spline`` the profiles evaluate (dropped after verification).
        clearance: clearance along the spline (m → m), computed on first use;
            ``min_clearance_m`` its minimum (m).
        heading: the fastest yaw law found on the coarse grid, ``coarse_s`` its time (s).
        profile: the untightened profile with it, whose duration is the lower bound T_lb;
            ``None`` when there is none (``reason`` says why). The dense profile once branch
            and bound made it (every path it simulated); before, and for a path it pruned
            without, the grid-only one on the same grid, which is never slower (``dense``).
        dense: makes the dense profile (or says why there is none) while ``profile`` is the
            grid-only one (``planner.verify.branch.Trial.dense``); dropped after verification.
        ranked: its branch-and-bound outcome (verify stage).
    """

    geometry: str
    spline: PathSpline | None = field(default=None, repr=False)
    path: CachedPath | None = field(default=None, repr=False, compare=False)
    clearance: LazyClearance | None = field(default=None, repr=False, compare=False)
    heading: Heading | None = None
    coarse_s: float | None = None
    profile: Profile | None = field(default=None, repr=False)
    reason: str = ""
    ranked: Ranked | None = None
    dense: Callable[[], Profile | str] | None = field(default=None, repr=False, compare=False)

    @property
    def lower_bound_s(self) -> float | None:
        """Traversal time of the untightened profile (s); ``None`` without a profile."""
        return None if self.profile is None else float(self.profile.duration_s)

    @property
    def min_clearance_m(self) -> float | None:
        """Smallest clearance along the path (m), computed when first asked for."""
        return None if self.clearance is None else self.clearance.minimum_m

    @property
    def chosen(self) -> bool:
        return self.ranked is not None and self.ranked.status == "chosen"


@dataclass(frozen=True)
class CandidatePlan:
    """One candidate route and what each stage made of it.

    Attributes:
        rank: its place among the routes (0 = the unpenalised optimum).
        route: the skeleton route (graph stage).
        skeleton: the route's own spline and its profile (``geometry="clearance"``).
        bent: the path bent for time, when it is faster on the coarse profile.
    """

    rank: int
    route: Candidate
    skeleton: PathVariant
    bent: PathVariant | None = None

    @classmethod
    def of_routes(cls, routes: list[Candidate]) -> list[CandidatePlan]:
        """One record per route, in rank order, before any stage filled it in."""
        return [cls(i, route, PathVariant("clearance")) for i, route in enumerate(routes)]

    @property
    def variants(self) -> tuple[PathVariant, ...]:
        return (self.skeleton,) if self.bent is None else (self.skeleton, self.bent)

    @property
    def chosen(self) -> bool:
        return any(v.chosen for v in self.variants)

    def shown(self) -> PathVariant:
        """The variant its row reports: the chosen one, else the one of the lower bound (the
        skeleton's on a tie)."""
        for v in self.variants:
            if v.chosen:
                return v
        return min(self.variants, key=lambda v: math.inf if v.profile is None else v.lower_bound_s)

    def to_dict(self) -> dict[str, Any]:
        """DESIGN §5's candidate row (figures, status, why it lost, polyline); ``geometry`` says
        which variant it shows, ``skeleton_*`` the skeleton route's."""
        v = self.shown()
        sp, ranked = v.spline, v.ranked
        row: dict[str, Any] = {
            "rank": self.rank,
            "status": ranked.status if ranked is not None else "rejected",
            "chosen": v.chosen,
            "rejected_reason": None,
            "length_m": float(sp.length_m) if sp is not None else float(self.route.length_m),
            "route_weight_s": float(self.route.weight_s),
            "min_clearance_m": float(self.route.min_clearance_m),
            "lower_bound_s": v.lower_bound_s,
            "verified_duration_s": None,
            "heading_mode": v.heading.mode if v.profile is not None else None,
            "points": spline_points(sp) or np.round(np.asarray(self.route.points), 3).tolist(),
        }
        if not v.chosen:
            why = v.reason if ranked is None else ranked.reason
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
        row["geometry"] = v.geometry
        row["skeleton_lower_bound_s"] = self.skeleton.lower_bound_s
        row["skeleton_points"] = (
            spline_points(self.skeleton.spline) if v.geometry == "time" else None
        )
        return row


def vehicle_summary(used: VehicleProfile) -> dict[str, Any]:
    """The vehicle profile a result was planned for: name, content hash, operating limits."""
    return {
        "name": used.name,
        "content_hash": used.content_hash,
        "swept_radius_m": used.vehicle.swept_radius_m,
        "total_mass_kg": used.vehicle.total_mass_kg,
        "limits": used.to_mapping()["limits"],
    }


@dataclass(frozen=True)
class Verification:
    """How the chosen candidate was verified.

    Attributes:
        method: ``local`` or ``uniform`` tightening; ``rounds`` its rounds.
        simulated_profiles, simulated_cycles: profiles simulated and control cycles run.
        scenarios: names of the worlds it passed; ``controller`` ``kind/preset``.
        slip_tolerance_s: total traction-saturation time allowed (s).
    """

    method: str
    rounds: int
    simulated_profiles: int
    simulated_cycles: int
    scenarios: tuple[str, ...]
    controller: str
    slip_tolerance_s: float

    @classmethod
    def of(cls, verified: Verified, settings: VerifySettings) -> Verification:
        return cls(
            method=verified.method,
            rounds=verified.iterations,
            simulated_profiles=verified.simulated_profiles,
            simulated_cycles=verified.simulated_cycles,
            scenarios=tuple(s.name for s in settings.scenarios),
            controller=f"{settings.controller_kind}/{settings.controller_preset}",
            slip_tolerance_s=settings.slip_tolerance_s,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "rounds": self.rounds,
            "simulated_profiles": self.simulated_profiles,
            "simulated_cycles": self.simulated_cycles,
            "scenarios": list(self.scenarios),
            "controller": self.controller,
            "slip_tolerance_s": self.slip_tolerance_s,
        }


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
        candidates: the record of every candidate route (``to_dict`` rows: figures, status,
            why it lost).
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
    candidates: tuple[CandidatePlan, ...] = ()
    verification: Verification | None = None
    stage_times_s: dict | None = None
    simulation: LaneResult | None = field(default=None, repr=False)
    vehicle: dict | None = None
    binding: tuple[dict, ...] = ()

    @classmethod
    def planned(
        cls,
        start: Pose,
        goal: Pose,
        records: list[CandidatePlan],
        samples: PathSamples,
        verification: Verification,
        **figures: Any,
    ) -> PlanResult:
        """``ok``: the figures of the chosen path (the first variant of ``records`` whose
        branch-and-bound status is ``chosen``) and of its verifying simulation; ``figures``: the
        query's own (``f_safe_n``, ``stage_times_s``, ``vehicle``)."""
        record, path = next((r, v) for r in records for v in r.variants if v.chosen)
        ver = path.ranked.verified  # type: ignore[union-attr]
        prof, vd, skeleton_s = ver.profile, ver.verdict, record.skeleton.lower_bound_s
        return cls(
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
            skeleton_spline=record.skeleton.spline,
            profile=prof,
            samples=samples,
            candidates=tuple(records),
            verification=verification,
            simulation=vd.results[0] if vd.results else None,
            binding=tuple(
                {"from_s": round(a, 4), "to_s": round(b, 4), "limit": name}
                for a, b, name in prof.binding
            ),
            **figures,
        )

    @classmethod
    def no_safe_speed(
        cls, start: Pose, goal: Pose, records: list[CandidatePlan], **figures: Any
    ) -> PlanResult:
        """``no_safe_speed``: every candidate ranked, none verified; the reason lists why each
        lost."""
        ranked = [v.ranked for r in records for v in r.variants if v.ranked is not None]
        whys = sorted({rk.reason for rk in ranked if rk.reason})
        return cls(
            "no_safe_speed",
            "no candidate has a verified safe speed profile: " + "; ".join(whys),
            start,
            goal,
            candidates=tuple(records),
            **figures,
        )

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
            "candidates": [c.to_dict() for c in self.candidates],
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
            "skeleton_route": spline_points(self.skeleton_spline),
            "verification": self.verification.to_dict() if self.verification else None,
            "stage_times_s": self.stage_times_s,
            "vehicle": self.vehicle,
            "binding": [dict(b) for b in self.binding],
        }
