"""The graph stage of a query: the k diverse candidate routes between start and goal over the
prepared map's weighted skeleton (``planner.graph.candidates``), one ``CandidatePlan`` record
each."""

from __future__ import annotations

import math
from typing import Any

from dynamics.vehicle import Vehicle
from planner.graph.candidates import find_candidates
from planner.result import CandidatePlan
from planner.types import Pose


def check_footprint(vehicle: Vehicle, prepared_for: Vehicle) -> None:
    """Refuse a query whose vehicle has another footprint than the one the map was prepared for:
    the territory is the set of poses where the prepared vehicle's swept circle fits, so it
    would let a larger vehicle into gaps it cannot pass.

    Raises:
        ValueError: the swept radii (m) differ.
    """
    if not math.isclose(vehicle.swept_radius_m, prepared_for.swept_radius_m):
        raise ValueError(
            "the map was prepared for a vehicle of swept radius "
            f"{prepared_for.swept_radius_m:.3f} m, not {vehicle.swept_radius_m:.3f} m: "
            "prepare it for this vehicle"
        )


def candidate_records(
    graph: Any,
    territory: object,
    start: Pose,
    goal: Pose,
    prepared_for: Vehicle,
    vehicle: Vehicle,
    k: int,
    margin_m: float,
) -> list[CandidatePlan]:
    """The k diverse candidate routes of ``graph`` (the skeleton weighted for ``prepared_for``,
    or its ``RoutingIndex``; ``find_candidates``) inside ``territory``, a record each.

    Routing weights are the prepared vehicle's (a ranking heuristic; same footprint); the limits
    of the query's own ``vehicle`` enter the profiles and the verification. ``margin_m`` is the
    spline margin the routes will be fitted with (a straight start-goal route must keep it).

    Raises:
        NoPath: no route joins start and goal.
        ValueError: ``vehicle`` has another footprint than ``prepared_for`` (``check_footprint``).
    """
    check_footprint(vehicle, prepared_for)
    routes = find_candidates(graph, territory, start, goal, prepared_for, k=k, margin_m=margin_m)
    return CandidatePlan.of_routes(routes)


__all__ = ["candidate_records", "check_footprint"]
