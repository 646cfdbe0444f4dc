"""Time weights of the skeleton graph: edges by curvature-limited speed, vertices by turns (§4.4).

An edge costs the time to drive its polyline at the speed its curvature allows
(``dynamics.limits.max_speed_on_curvature``: tip-over, traction and the rim-speed cap). A vertex
transition costs the time lost to the turn: the largest arc that fits the clearance d at the
junction has radius ``ρ = d cos(θ/2) / (1 − cos(θ/2))`` for a deflection θ (the arc's closest
approach to the corner is ``ρ (1/cos(θ/2) − 1)``, which must not exceed d), its curvature 1/ρ
bounds the turn speed, and the time lost is that of braking from the cruise speed to the turn
speed and accelerating back at the worst-direction acceleration limit:
``(v_c − v_t)² / (a_max v_c)``. The omni vehicle can stop and leave in any direction, so the cost
never exceeds a full stop, ``v_c / a_max``.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
from scipy.ndimage import gaussian_filter1d

from dynamics.limits import (
    max_acceleration_any_direction,
    max_translation_speed,
)
from dynamics.vehicle import Vehicle

#: Resampling step (m) for the curvature estimate of an edge.
CURVATURE_STEP_M = 0.25
#: Curvature larger than this (1/m) is treated as a stop; keeps the limits' input finite.
MAX_CURVATURE_1PM = 1.0e6


def _arc_length(xy: np.ndarray) -> np.ndarray:
    """Cumulative length (m) at each vertex of a polyline, 0 first. Shape (K,) for (K, 2)."""
    return np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))


def resample_polyline(xy: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points at (nearly) uniform arc-length spacing along a polyline.

    Args:
        xy: Shape (K, 2), m.

    Returns:
        resampled points Shape (N, 2) and their arc length Shape (N,) (m), ends included.
    """
    s = _arc_length(xy)
    n = max(int(math.ceil(s[-1] / step_m)), 1) + 1
    s_new = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])]), s_new


def polyline_curvature(
    xy: np.ndarray, smoothing_m: float, step_m: float = CURVATURE_STEP_M
) -> tuple[np.ndarray, np.ndarray]:
    """Curvature (1/m) of a polyline smoothed over ``smoothing_m``, on a uniform resampling.

    The raw medial axis of a sampled boundary is jagged at the sampling scale; the vehicle may
    deviate from it by its clearance, so the curvature it has to follow is that of the polyline
    smoothed over a length of the order of the clearance.

    Returns:
        arc length Shape (N,) and |κ| Shape (N,).
    """
    pts, s = resample_polyline(xy, step_m)
    if len(s) < 3 or s[-1] <= 0.0:
        return s, np.zeros(len(s))
    ds = s[1] - s[0]
    sigma = max(smoothing_m / ds, 1.0)
    x = gaussian_filter1d(pts[:, 0], sigma, mode="nearest")
    y = gaussian_filter1d(pts[:, 1], sigma, mode="nearest")
    dx, dy = np.gradient(x, ds), np.gradient(y, ds)
    ddx, ddy = np.gradient(dx, ds), np.gradient(dy, ds)
    speed2 = np.maximum(dx * dx + dy * dy, 1e-12)
    kappa = np.abs(dx * ddy - dy * ddx) / speed2**1.5
    return s, np.minimum(kappa, MAX_CURVATURE_1PM)


def speed_on_curvature_mps(
    vehicle: Vehicle, curvature_1pm: np.ndarray, accel_max_mps2: float
) -> np.ndarray:
    """``dynamics.limits.max_speed_on_curvature`` with the worst-direction limit precomputed.

    The same law (``min(sqrt(a_max / κ), v_rim)``); computing ``a_max`` is an optimisation over
    headings that per-query code cannot afford for every turn, so it is passed in.
    """
    kappa = np.abs(np.asarray(curvature_1pm, dtype=float))
    with np.errstate(divide="ignore"):
        v = np.where(kappa > 0.0, np.sqrt(accel_max_mps2 / np.where(kappa > 0, kappa, 1.0)), np.inf)
    # The operating speed cap bounds the time weights as it bounds the profiles.
    cap = min(max_translation_speed(vehicle), vehicle.operating.speed_cap_mps)
    return np.minimum(v, cap)


def turn_radius_m(
    deflection_rad: float | np.ndarray, clearance_m: float | np.ndarray
) -> np.ndarray:
    """Largest arc radius (m) through a corner of given deflection that stays within the clearance.

    ``ρ = d cos(θ/2) / (1 − cos(θ/2))``; infinite for a straight transition (θ = 0), zero for a
    reversal (θ = π).
    """
    theta = np.clip(np.asarray(deflection_rad, float), 0.0, math.pi)
    d = np.maximum(np.asarray(clearance_m, float), 0.0)
    c = np.cos(theta / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(1.0 - c > 1e-15, d * c / (1.0 - c), np.inf)
    return rho


def turn_cost_s(
    deflection_rad: float | np.ndarray,
    clearance_m: float | np.ndarray,
    cruise_speed_mps: float | np.ndarray,
    vehicle: Vehicle,
    accel_max_mps2: float | None = None,
) -> np.ndarray:
    """Time (s) lost to a turn of deflection θ at a junction of clearance d (module docstring).

    Args:
        deflection_rad: 0 for straight on, π for a reversal.
        clearance_m: distance from the junction to the territory boundary.
        cruise_speed_mps: speed the adjoining edges allow near the junction.
        accel_max_mps2: worst-direction acceleration limit; computed from the vehicle if None.
    """
    if accel_max_mps2 is None:
        accel_max_mps2 = max_acceleration_any_direction(vehicle)[0]
    a_max = accel_max_mps2
    if not (math.isfinite(a_max) and a_max > 0.0):
        raise ValueError(
            "the vehicle cannot accelerate in every direction within its limits "
            f"(worst-direction limit {a_max} m/s²); check f_safe, mu and the motor limit"
        )
    rho = turn_radius_m(deflection_rad, clearance_m)
    with np.errstate(divide="ignore"):
        kappa = np.where(rho > 0.0, 1.0 / np.where(rho > 0.0, rho, 1.0), MAX_CURVATURE_1PM)
    kappa = np.minimum(kappa, MAX_CURVATURE_1PM)
    v_turn = np.where(
        kappa >= MAX_CURVATURE_1PM, 0.0, speed_on_curvature_mps(vehicle, kappa, a_max)
    )
    v_c = np.maximum(np.asarray(cruise_speed_mps, float), 1e-9)
    v_t = np.minimum(v_turn, v_c)
    return (v_c - v_t) ** 2 / (a_max * v_c)


def _leave_direction(graph: nx.Graph, node: int, nbr: int) -> np.ndarray:
    """Unit direction in which the edge node→nbr leaves node, over about one clearance."""
    xy = graph.edges[node, nbr]["polyline"]
    xy = xy if node < nbr else xy[::-1]
    if node == nbr or len(xy) < 2:
        return np.array([1.0, 0.0])
    # clip to [0.3 m, half the edge], the upper bound winning
    look = min(
        max(float(graph.nodes[node]["clearance_m"]), 0.3), 0.5 * graph.edges[node, nbr]["length_m"]
    )
    s = _arc_length(xy)
    p = np.array([np.interp(look, s, xy[:, 0]), np.interp(look, s, xy[:, 1])])
    d = p - xy[0]
    n = float(np.hypot(*d))
    return d / n if n > 0 else np.array([1.0, 0.0])


def deflection_rad(incoming: np.ndarray, outgoing: np.ndarray) -> np.ndarray:
    """Angle (rad, 0..π) between incoming and outgoing direction vectors, Shapes (..., 2) ->
    (...,); 0 where either vector is zero. Vectorised: a query's or a skeleton's turns at once."""
    a, b = np.asarray(incoming, float), np.asarray(outgoing, float)
    na, nb = np.hypot(a[..., 0], a[..., 1]), np.hypot(b[..., 0], b[..., 1])
    zero = (na == 0.0) | (nb == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]) / (na * nb)
    return np.where(zero, 0.0, np.arccos(np.clip(np.where(zero, 1.0, c), -1.0, 1.0)))


def weight_graph(graph: nx.Graph, vehicle: Vehicle) -> nx.Graph:
    """A copy of the skeleton with time weights for the given vehicle.

    Adds edge attributes ``time_s`` (curvature-limited driving time), ``time_cum_s`` (Shape (K,),
    cumulative time at each polyline vertex, same orientation as ``polyline``), ``end_speed_mps``
    ((speed at the ``min(u, v)`` end, at the ``max(u, v)`` end)); node attribute
    ``turn_time_s``: ``{(a, b): s}`` with ``a < b`` the neighbours, the cost of passing through the
    node between them (symmetric); graph attribute ``accel_max_mps2``.
    """
    out = graph.copy()
    a_max, _ = max_acceleration_any_direction(vehicle)
    out.graph["accel_max_mps2"] = float(a_max)
    out.graph["vehicle_key"] = repr(vehicle)
    edges = list(out.edges(data=True))
    pieces = []
    for _, _, d in edges:
        smoothing = float(np.clip(np.mean(d["clearance_m"]), CURVATURE_STEP_M, 2.0))
        pieces.append(polyline_curvature(d["polyline"], smoothing))
    if edges:
        # the law of dynamics.limits.max_speed_on_curvature with the a_max found above: that
        # function would repeat the worst-direction search, half of this function's time
        speeds = np.split(
            speed_on_curvature_mps(vehicle, np.concatenate([k for _, k in pieces]), a_max),
            np.cumsum([len(k) for _, k in pieces])[:-1],
        )
    else:
        speeds = []
    for (_, _, d), (s, _), v in zip(edges, pieces, speeds, strict=True):
        v = np.maximum(v, 1e-6)
        dt = np.diff(s) * 0.5 * (1.0 / v[:-1] + 1.0 / v[1:])
        t_cum = np.concatenate(([0.0], np.cumsum(dt)))
        d["time_cum_s"] = np.interp(_arc_length(d["polyline"]), s, t_cum)
        d["time_s"] = float(t_cum[-1])
        near = max(1.0, 2.0 * CURVATURE_STEP_M)
        d["end_speed_mps"] = (float(v[s <= near].min()), float(v[s >= s[-1] - near].min()))
    # every node's turn pairs first, then one vectorised cost evaluation for all of them
    pairs: list[tuple[int, int, int]] = []
    incoming, outgoing, clear, v_c = [], [], [], []
    for node in out.nodes:
        out.nodes[node]["turn_time_s"] = {}
        nbrs = [n for n in out.neighbors(node) if n != node]
        if len(nbrs) < 2:
            continue
        dirs = {n: _leave_direction(out, node, n) for n in nbrs}
        end_speed = {n: out.edges[node, n]["end_speed_mps"][0 if node < n else 1] for n in nbrs}
        clearance = out.nodes[node]["clearance_m"]
        for i, a in enumerate(nbrs):
            for b in nbrs[i + 1 :]:
                pairs.append((node, a, b))
                incoming.append(-dirs[a])
                outgoing.append(dirs[b])
                clear.append(clearance)
                v_c.append(min(end_speed[a], end_speed[b]))
    if pairs:
        theta = deflection_rad(np.array(incoming), np.array(outgoing))
        cost = turn_cost_s(theta, np.array(clear), np.array(v_c), vehicle, a_max)
        for (node, a, b), c in zip(pairs, cost.tolist(), strict=True):
            out.nodes[node]["turn_time_s"][(min(a, b), max(a, b))] = c
    return out


def turn_time(graph: nx.Graph, a: int, node: int, b: int) -> float:
    """Turn cost (s) of passing through ``node`` from neighbour ``a`` to neighbour ``b``."""
    return graph.nodes[node]["turn_time_s"][(min(a, b), max(a, b))]


def line_graph(graph: nx.Graph) -> nx.DiGraph:
    """Edge-expanded graph of a weighted skeleton: turn costs live on its edges.

    Nodes are directed skeleton edges ``(u, v)`` ("arrived at v along u–v"); an edge
    ``(u, v) → (v, w)``, ``w != u``, carries ``turn_time_s`` (the turn at v) and
    ``weight_s = turn_time_s + time_s(v, w)``.
    """
    lg = nx.DiGraph()
    for u, v in graph.edges:
        lg.add_node((u, v))
        lg.add_node((v, u))
    for v in graph.nodes:
        nbrs = [n for n in graph.neighbors(v) if n != v]
        for a in nbrs:
            for b in nbrs:
                if a == b:
                    continue
                t = turn_time(graph, a, v, b)
                lg.add_edge((a, v), (v, b), turn_time_s=t, weight_s=t + graph.edges[v, b]["time_s"])
    return lg
