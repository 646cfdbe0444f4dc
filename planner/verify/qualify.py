"""Graph qualification: simulate every skeleton edge and junction turn in closed loop.

The seed closes by proposing to use the simulation "for qualifying the graphs of the possible
trajectory". Here each edge, and each turn through a junction (the last stretch of the incoming
edge and the first of the outgoing one), is driven by the verified pipeline of a plan: a spline
kept inside the territory, the time-optimal speed profile under the vehicle's limits, then the
exact plant under the adaptive controller with local tightening until the run is safe
(``planner.verify.local.verify_local``). The outcome per item:

- ``safe_speed_mps``: the highest speed of the verified (safe) profile;
- ``extra_time_s``: verified traversal time − its quasi-static lower bound, i.e. what closed-loop
  dynamics (burden, controller tracking) cost on top of the quasi-static model.

``apply_qualification`` turns these into the graph's dynamic weights: an edge's ``time_s`` and a
turn's ``turn_time_s`` grow by their extra time (an item with no safe speed becomes impassable),
so later routing prefers what was shown to be fast in simulation, not only on paper.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import networkx as nx
import numpy as np
import shapely

from dynamics.vehicle import Vehicle
from planner.path.heading import make_heading
from planner.path.splines import SplineError, fit_spline
from planner.speed.profile import ProfileInfeasibleError, time_optimal_profile
from planner.verify.local import verify_local
from planner.verify.verdict import VerifySettings

#: Length (m) of the incoming and outgoing stretch simulated for a junction turn.
TURN_STRETCH_M = 3.0
#: Time weight (s) given to an item with no safe speed: effectively impassable, still finite.
IMPASSABLE_S = 1.0e9
#: Margin (m) the qualification spline keeps to the territory boundary.
SPLINE_MARGIN_M = 0.05


def qualification_items(graph: nx.Graph) -> list[dict[str, Any]]:
    """Every edge ``{"kind": "edge", "u", "v"}`` and turn ``{"kind": "turn", "a", "node", "b"}``.

    Turns are unordered in the weights (``turn_time_s[(min, max)]``), so each pair appears once.
    """
    items: list[dict[str, Any]] = [
        {"kind": "edge", "u": int(u), "v": int(v)} for u, v in graph.edges if u != v
    ]
    for node in graph.nodes:
        nbrs = sorted(n for n in graph.neighbors(node) if n != node)
        for i, a in enumerate(nbrs):
            for b in nbrs[i + 1 :]:
                items.append({"kind": "turn", "a": int(a), "node": int(node), "b": int(b)})
    return items


def _oriented(graph: nx.Graph, u: int, v: int) -> np.ndarray:
    """The polyline of edge u–v running from u to v, Shape (K, 2), m."""
    d = graph.edges[u, v]
    xy = np.asarray(d["polyline"], dtype=float)
    pu = np.asarray(graph.nodes[u]["pos"], dtype=float)
    if np.hypot(*(xy[0] - pu)) > np.hypot(*(xy[-1] - pu)):
        xy = xy[::-1]
    return xy


def _clip_length(xy: np.ndarray, length_m: float, from_end: bool) -> np.ndarray:
    """The first (or last) ``length_m`` of a polyline, Shape (K', 2)."""
    pts = xy[::-1] if from_end else xy
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]
    if cum[-1] <= length_m:
        out = pts
    else:
        k = int(np.searchsorted(cum, length_m))
        frac = (length_m - cum[k - 1]) / max(seg[k - 1], 1e-12)
        end = pts[k - 1] + frac * (pts[k] - pts[k - 1])
        out = np.vstack([pts[:k], end])
    return out[::-1] if from_end else out


def item_path(graph: nx.Graph, item: Mapping[str, Any]) -> np.ndarray:
    """The polyline driven for a qualification item, Shape (K, 2), m."""
    if item["kind"] == "edge":
        return _oriented(graph, item["u"], item["v"])
    a, node, b = item["a"], item["node"], item["b"]
    incoming = _clip_length(_oriented(graph, a, node), TURN_STRETCH_M, from_end=True)
    outgoing = _clip_length(_oriented(graph, node, b), TURN_STRETCH_M, from_end=False)
    return np.vstack([incoming, outgoing[1:]])


def _dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.hypot(*np.diff(xy, axis=0).T) > 1e-6]
    return xy[keep]


def qualify_item(
    graph: nx.Graph,
    territory_geometry: shapely.Geometry,
    vehicle: Vehicle,
    item: Mapping[str, Any],
    settings: VerifySettings | None = None,
) -> dict[str, Any]:
    """Simulate one edge or turn; its safe speed and closed-loop extra time.

    Returns a JSON-ready dict: the item's keys plus ``passed``, ``safe_speed_mps``,
    ``lower_bound_s``, ``verified_s``, ``extra_time_s``, ``min_vertical_force_n``, ``length_m``
    and ``reason`` (why it could not be qualified, or ``None``).
    """
    out: dict[str, Any] = dict(item)
    xy = _dedupe(item_path(graph, item))
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    out["length_m"] = length
    if len(xy) < 2 or length < 0.1:
        # Nothing to drive: no dynamics to qualify, and no extra time.
        out.update(passed=True, safe_speed_mps=None, lower_bound_s=0.0, verified_s=0.0)
        out.update(extra_time_s=0.0, min_vertical_force_n=None, reason=None)
        return out
    try:
        spline = fit_spline(xy, territory_geometry, SPLINE_MARGIN_M)
        tangent = spline.tangent(np.array([0.0, spline.length_m]))
        yaw0 = math.atan2(tangent[0, 1], tangent[0, 0])
        yaw1 = math.atan2(tangent[1, 1], tangent[1, 0])
        heading = make_heading(spline, yaw0, yaw1, "tangent")
        profile = time_optimal_profile(spline, heading, vehicle)
    except (SplineError, ProfileInfeasibleError, ValueError) as exc:
        out.update(passed=False, safe_speed_mps=0.0, lower_bound_s=None, verified_s=None)
        out.update(extra_time_s=None, min_vertical_force_n=None, reason=str(exc))
        return out
    boundary = shapely.boundary(territory_geometry)

    def clearance(s: np.ndarray) -> np.ndarray:
        p = spline.position(np.asarray(s, dtype=float))
        return shapely.distance(boundary, shapely.points(p))

    verified = verify_local(profile, clearance, settings or VerifySettings())
    verdict = verified.verdict
    out["passed"] = bool(verified.passed)
    out["lower_bound_s"] = float(verified.lower_bound_s)
    out["verified_s"] = float(verified.duration_s)
    out["min_vertical_force_n"] = float(verdict.min_vertical_force_n)
    if verified.passed:
        out["safe_speed_mps"] = float(np.max(verified.profile.sdot))
        out["extra_time_s"] = max(0.0, float(verified.duration_s - verified.lower_bound_s))
        out["reason"] = None
    else:
        out["safe_speed_mps"] = 0.0
        out["extra_time_s"] = None
        out["reason"] = "; ".join(verdict.reasons) or "no safe speed found"
    return out


def apply_qualification(graph: nx.Graph, results: Iterable[Mapping[str, Any]]) -> nx.Graph:
    """A copy of the weighted graph with the qualified (dynamic) weights.

    Edge ``time_s`` (and ``time_cum_s`` in proportion) and node ``turn_time_s`` grow by each
    item's ``extra_time_s``; an item that failed gets ``IMPASSABLE_S``. The quasi-static values
    are kept as ``quasi_static_time_s`` / ``quasi_static_turn_time_s``; edges also get
    ``safe_speed_mps``. ``graph.graph["qualified"]`` counts the items applied.
    """
    out = graph.copy()
    for node in out.nodes:
        # Node attribute dicts are shared by graph.copy(); replace, never mutate in place.
        turns = dict(out.nodes[node].get("turn_time_s", {}))
        out.nodes[node]["turn_time_s"] = turns
        out.nodes[node]["quasi_static_turn_time_s"] = dict(turns)
    n = 0
    for r in results:
        extra = r.get("extra_time_s")
        if r["kind"] == "edge":
            u, v = r["u"], r["v"]
            if not out.has_edge(u, v):
                continue
            d = out.edges[u, v]
            qs = float(d.get("quasi_static_time_s", d["time_s"]))
            new = qs + float(extra) if r.get("passed") and extra is not None else IMPASSABLE_S
            d["quasi_static_time_s"] = qs
            d["time_s"] = new
            if "time_cum_s" in d and qs > 0:
                d["time_cum_s"] = np.asarray(d["time_cum_s"], dtype=float) * (new / qs)
            d["safe_speed_mps"] = r.get("safe_speed_mps")
        else:
            node, key = r["node"], (min(r["a"], r["b"]), max(r["a"], r["b"]))
            if node not in out.nodes:
                continue
            turns = out.nodes[node]["turn_time_s"]
            qs = float(out.nodes[node]["quasi_static_turn_time_s"].get(key, 0.0))
            ok = r.get("passed") and extra is not None
            turns[key] = qs + float(extra) if ok else IMPASSABLE_S
        n += 1
    out.graph["qualified"] = n
    return out
