"""Start/goal attachment and k diverse candidate routes over the weighted skeleton (§4.4).

A query attaches the start and goal poses by collision-free straight segments to the nearest
visible skeleton points (several options, on different edges, so that the attachment does not
force a bad corridor), adds them to the edge-expanded graph of the weighted skeleton (turn costs
need it) and searches it. Candidates are found by the penalty method: after each accepted route
the weights of the corridors it uses are raised, so the next search prefers other corridors; a
route that shares more than ``max_shared_fraction`` of its length with an accepted one is a
near-duplicate and is rejected. The candidates are returned by increasing true weight, the first
being the unpenalised optimum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely
from scipy.spatial import cKDTree

from dynamics.limits import max_translation_speed
from dynamics.vehicle import Vehicle
from planner.skeleton import boundary_distance
from planner.weights import deflection_rad, line_graph, turn_cost_s, turn_time, weight_graph

__all__ = [
    "Candidate",
    "NoPath",
    "Pose",
    "QueryError",
    "find_candidates",
    "max_min_clearance",
    "weight_graph",
]

#: Spacing (m) at which attachment segments are sampled for their clearance.
ATTACH_SAMPLE_M = 0.1

_REASON_TEXT = {
    "outside_map": "it is outside the map",
    "in_obstacle": "it is inside an obstacle",
    "in_ezone_clearance": "it is in the E-zone: closer to an obstacle or wall than the vehicle's "
    "swept radius plus the localisation error",
    "in_ezone_localisation": "it is in the localisation E-zone: the markers there do not give "
    "the required precision",
    "outside_territory": "it is outside the useful territory",
}


@dataclass(frozen=True)
class Pose:
    """A planar pose of the mass centre: position (m, map frame) and yaw (rad)."""

    x_m: float
    y_m: float
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise QueryError(f"pose {name} must be a finite number, got {value!r}", "invalid")


class QueryError(ValueError):
    """A start or goal that cannot be used; ``.reason`` says why, ``.nearest_valid`` where to go."""

    def __init__(self, message: str, reason: str, nearest_valid: tuple[float, float] | None = None):
        super().__init__(message)
        self.reason = reason
        self.nearest_valid = nearest_valid


class NoPath(Exception):  # noqa: N818 - the contract's name
    """Start and goal are valid but not connected; ``.reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Candidate:
    """A candidate route.

    Attributes:
        points: the route polyline, start to goal, Shape (K, 2), m.
        length_m: its length.
        min_clearance_m: its bottleneck distance to the territory boundary.
        weight_s: its time weight (edges + turns + attachments), s.
        clearance_m: distance to the territory boundary at each point, Shape (K,), m.
        nodes: the skeleton nodes it passes, in order.
        corridors: skeleton edges ``(min(u, v), max(u, v))`` it drives along, with the length
            driven on each (m).
    """

    points: np.ndarray
    length_m: float
    min_clearance_m: float
    weight_s: float
    clearance_m: np.ndarray
    nodes: tuple[int, ...]
    corridors: dict[tuple[int, int], float] = field(default_factory=dict)


def _geometry(territory: object) -> shapely.Polygon | shapely.MultiPolygon:
    geom = getattr(territory, "geometry", territory)
    if not isinstance(geom, shapely.Polygon | shapely.MultiPolygon):
        raise TypeError("territory must be a Territory or a shapely Polygon/MultiPolygon")
    return geom


def _check_pose(territory: object, geom, pose: Pose, role: str) -> None:
    if shapely.contains_xy(geom, pose.x_m, pose.y_m):
        return
    if hasattr(territory, "locate"):
        reason = str(territory.locate(pose.x_m, pose.y_m))
        if reason == "ok":
            reason = "outside_territory"
    else:
        reason = "outside_territory"
    if hasattr(territory, "nearest_valid"):
        nearest = tuple(float(v) for v in territory.nearest_valid(pose.x_m, pose.y_m))
    else:
        nearest = _nearest_inside(geom, pose.x_m, pose.y_m)
    text = _REASON_TEXT.get(reason, reason.replace("_", " "))
    where = f"; nearest valid point ({nearest[0]:.3f}, {nearest[1]:.3f})" if nearest else ""
    raise QueryError(
        f"{role} ({pose.x_m:.3f}, {pose.y_m:.3f}) cannot be used: {text}{where}", reason, nearest
    )


def _nearest_inside(geom, x: float, y: float) -> tuple[float, float] | None:
    """The nearest point of the territory, nudged inwards so it passes the inside test."""
    p = shapely.Point(x, y)
    q = shapely.get_coordinates(shapely.shortest_line(geom, p))[0]
    for step in (1e-6, 1e-4, 1e-3, 1e-2):
        d = q - np.array([x, y])
        n = float(np.hypot(*d)) or 1.0
        r = q + step * d / n
        if shapely.contains_xy(geom, r[0], r[1]):
            return float(r[0]), float(r[1])
    return float(q[0]), float(q[1])


@dataclass(frozen=True)
class _Attach:
    """A skeleton point seen from a pose: edge (u < v), polyline index, point, distance."""

    u: int
    v: int
    index: int
    point: tuple[float, float]
    distance_m: float


def _skeleton_points(graph: nx.Graph) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Interior polyline vertices of all edges (the attachment targets). Shape (N, 2)."""
    xy, ref = [], []
    for u, v, d in graph.edges(data=True):
        k = len(d["polyline"])
        if k > 2:
            xy.append(d["polyline"][1:-1])
            ref.extend((min(u, v), max(u, v), i) for i in range(1, k - 1))
    if not xy:
        return np.zeros((0, 2)), []
    return np.concatenate(xy), ref


def _visible(geom, origin: np.ndarray, targets: np.ndarray) -> np.ndarray:
    lines = shapely.linestrings(np.stack([np.broadcast_to(origin, targets.shape), targets], axis=1))
    return shapely.covered_by(lines, geom)


def _attachments(
    geom, tree: cKDTree, xy: np.ndarray, ref: list, pose: Pose, n_attach: int
) -> list[_Attach]:
    """Nearest visible skeleton points, one per edge, on up to ``n_attach`` edges."""
    if len(xy) == 0:
        return []
    origin = np.array([pose.x_m, pose.y_m])
    k = min(64, len(xy))
    while True:
        dist, idx = tree.query(origin, k=k)
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        vis = _visible(geom, origin, xy[idx])
        found: dict[tuple[int, int], _Attach] = {}
        for d, i in zip(dist[vis], idx[vis], strict=True):
            u, v, j = ref[i]
            if (u, v) not in found:
                found[(u, v)] = _Attach(u, v, j, (float(xy[i, 0]), float(xy[i, 1])), float(d))
            if len(found) >= n_attach:
                break
        if found or k >= len(xy):
            return sorted(found.values(), key=lambda a: a.distance_m)
        k = min(4 * k, len(xy))


def _segment_samples(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(int(math.ceil(float(np.hypot(*(b - a))) / ATTACH_SAMPLE_M)), 1)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return a + t * (b - a)


def _piece(graph: nx.Graph, u: int, v: int, i: int, j: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Polyline, clearance and time of edge (u < v) from vertex i to vertex j (either order)."""
    d = graph.edges[u, v]
    lo, hi = min(i, j), max(i, j)
    xy, c = d["polyline"][lo : hi + 1], d["clearance_m"][lo : hi + 1]
    t = float(d["time_cum_s"][hi] - d["time_cum_s"][lo])
    if i > j:
        xy, c = xy[::-1], c[::-1]
    return xy, c, t


def _direction(xy: np.ndarray, at_start: bool, look_m: float) -> np.ndarray:
    """Direction of a polyline leaving its first point (or arriving at its last)."""
    pts = xy if at_start else xy[::-1]
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
    look = min(look_m, s[-1])
    p = np.array([np.interp(look, s, pts[:, 0]), np.interp(look, s, pts[:, 1])])
    d = p - pts[0]
    return d if at_start else -d


@dataclass
class _QueryGraph:
    graph: nx.DiGraph
    # per query-graph edge: polyline piece (K, 2), clearance (K,), corridor key or None, length
    pieces: dict = field(default_factory=dict)


def _build_query_graph(
    wg: nx.Graph,
    geom,
    start: Pose,
    goal: Pose,
    starts: list[_Attach],
    goals: list[_Attach],
    vehicle: Vehicle,
) -> _QueryGraph:
    a_max = wg.graph["accel_max_mps2"]
    v_line = max_translation_speed(vehicle)
    q = nx.DiGraph(line_graph(wg))
    pieces: dict = {}
    # the line-graph transition (a, b) → (b, c) drives edge b–c from b
    for a, b in q.edges:
        u, v = a[1], b[1]
        e = (min(u, v), max(u, v))
        xy, cl = wg.edges[e]["polyline"], wg.edges[e]["clearance_m"]
        pieces[(a, b)] = (xy, cl, e) if u < v else (xy[::-1], cl[::-1], e)

    p_start = np.array([start.x_m, start.y_m])
    p_goal = np.array([goal.x_m, goal.y_m])

    def attach_segment(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        seg = _segment_samples(p, r)
        return seg, boundary_distance(geom, seg), float(np.hypot(*(r - p))) / v_line

    def stop_turn(
        incoming: np.ndarray, outgoing: np.ndarray, clearance: float, v_c: float
    ) -> float:
        return float(
            turn_cost_s(deflection_rad(incoming, outgoing), clearance, v_c, vehicle, a_max)
        )

    for n, att in enumerate(starts):
        sid = ("start", n)
        r = np.array(att.point)
        seg, seg_c, t_seg = attach_segment(p_start, r)
        q.add_edge("S", sid, weight_s=t_seg)
        pieces[("S", sid)] = (seg, seg_c, None)
        d = wg.edges[att.u, att.v]
        for end, j in ((att.u, 0), (att.v, len(d["polyline"]) - 1)):
            other = att.v if end == att.u else att.u
            xy, cl, t = _piece(wg, att.u, att.v, att.index, j)
            look = max(float(cl[0]), 0.3)
            turn = stop_turn(r - p_start, _direction(xy, True, look), float(cl[0]), v_line)
            q.add_edge(sid, (other, end), weight_s=turn + t)
            pieces[(sid, (other, end))] = (xy, cl, (att.u, att.v))
    for n, att in enumerate(goals):
        r = np.array(att.point)
        seg, seg_c, t_seg = attach_segment(r, p_goal)
        d = wg.edges[att.u, att.v]
        for end, j in ((att.u, 0), (att.v, len(d["polyline"]) - 1)):
            gid = ("goal", n, end)
            other = att.v if end == att.u else att.u
            xy, cl, t = _piece(wg, att.u, att.v, j, att.index)
            look = max(float(cl[-1]), 0.3)
            turn = stop_turn(_direction(xy, False, look), p_goal - r, float(cl[-1]), v_line)
            q.add_edge(gid, "G", weight_s=turn + t_seg)
            pieces[(gid, "G")] = (seg, seg_c, None)
            for z in wg.neighbors(end):
                if z in (end, other):
                    continue
                w = turn_time(wg, z, end, other) + t
                q.add_edge((z, end), gid, weight_s=w)
                pieces[((z, end), gid)] = (xy, cl, (att.u, att.v))
            # start and goal on the same edge, driven towards the goal along it
            for m, s_att in enumerate(starts):
                if (s_att.u, s_att.v) != (att.u, att.v):
                    continue
                toward_goal_from_end = (end == att.u and s_att.index < att.index) or (
                    end == att.v and s_att.index > att.index
                )
                if not toward_goal_from_end:
                    continue
                sid = ("start", m)
                xy2, cl2, t2 = _piece(wg, att.u, att.v, s_att.index, att.index)
                look = max(float(cl2[0]), 0.3)
                turn = stop_turn(
                    np.array(s_att.point) - p_start,
                    _direction(xy2, True, look),
                    float(cl2[0]),
                    v_line,
                )
                q.add_edge(sid, gid, weight_s=turn + t2)
                pieces[(sid, gid)] = (xy2, cl2, (att.u, att.v))
    if bool(_visible(geom, p_start, p_goal[None])[0]):
        seg, seg_c, t_seg = attach_segment(p_start, p_goal)
        q.add_edge("S", "G", weight_s=t_seg)
        pieces[("S", "G")] = (seg, seg_c, None)
    return _QueryGraph(q, pieces)


def _route(qg: _QueryGraph, path: list, wg: nx.Graph) -> Candidate:
    pts, cls = [], []
    corridors: dict[tuple[int, int], float] = {}
    nodes: list[int] = []
    weight = 0.0
    for a, b in zip(path[:-1], path[1:], strict=True):
        weight += qg.graph.edges[a, b]["weight_s"]
        xy, cl, e = qg.pieces[(a, b)]
        if len(xy) == 0:
            continue
        if pts and np.allclose(pts[-1][-1], xy[0]):
            xy, cl = xy[1:], cl[1:]
        if len(xy):
            pts.append(xy)
            cls.append(cl)
        if e is not None:
            length = float(np.sum(np.hypot(*np.diff(qg.pieces[(a, b)][0], axis=0).T)))
            corridors[e] = corridors.get(e, 0.0) + length
        if isinstance(b, tuple) and len(b) == 2 and not isinstance(b[0], str):
            nodes.append(b[1])
    points = np.concatenate(pts)
    clearance = np.concatenate(cls)
    keep = np.r_[True, np.any(np.abs(np.diff(points, axis=0)) > 0, axis=1)]
    points, clearance = points[keep], clearance[keep]
    length = float(np.sum(np.hypot(*np.diff(points, axis=0).T)))
    return Candidate(
        points=points,
        length_m=length,
        min_clearance_m=float(clearance.min()),
        weight_s=float(weight),
        clearance_m=clearance,
        nodes=tuple(dict.fromkeys(nodes)),
        corridors=corridors,
    )


def _shared_fraction(a: Candidate, b: Candidate) -> float:
    shared = sum(min(la, b.corridors[e]) for e, la in a.corridors.items() if e in b.corridors)
    return shared / max(min(a.length_m, b.length_m), 1e-9)


def _component_of(geom, x: float, y: float) -> int:
    parts = shapely.get_parts(geom)
    hit = np.flatnonzero(shapely.contains_xy(parts, x, y))
    return int(hit[0]) if len(hit) else -1


def _prepare_query(graph, territory, start, goal, vehicle, n_attach):
    for role, pose in (("start", start), ("goal", goal)):
        if not isinstance(pose, Pose):
            raise QueryError(f"{role} must be a Pose(x_m, y_m, yaw_rad), got {pose!r}", "invalid")
    geom = _geometry(territory)
    shapely.prepare(geom)
    _check_pose(territory, geom, start, "start")
    _check_pose(territory, geom, goal, "goal")
    if _component_of(geom, start.x_m, start.y_m) != _component_of(geom, goal.x_m, goal.y_m):
        raise NoPath(
            "start and goal lie in different, unconnected parts of the useful territory: no "
            "collision-free path joins them for this vehicle and localisation precision"
        )
    wg = graph
    if any("time_s" not in d for _, _, d in graph.edges(data=True)) or (
        graph.graph.get("vehicle_key") != repr(vehicle)
    ):
        wg = weight_graph(graph, vehicle)
    xy, ref = _skeleton_points(wg)
    tree = cKDTree(xy) if len(xy) else None
    starts = _attachments(geom, tree, xy, ref, start, n_attach) if tree is not None else []
    goals = _attachments(geom, tree, xy, ref, goal, n_attach) if tree is not None else []
    qg = _build_query_graph(wg, geom, start, goal, starts, goals, vehicle)
    return geom, wg, qg


def find_candidates(
    graph: nx.Graph,
    territory: object,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    k: int = 5,
    *,
    n_attach: int = 4,
    max_shared_fraction: float = 0.5,
    penalty: float = 1.0,
) -> list[Candidate]:
    """Up to k diverse candidate routes by increasing weight.

    Args:
        graph: a skeleton from ``build_skeleton``, weighted by ``weight_graph`` for this vehicle
            (it is weighted here if not).
        territory: a ``Territory`` (its ``locate`` / ``nearest_valid`` explain bad poses) or its
            shapely geometry.
        k: how many candidates at most (>= 1).
        n_attach: how many skeleton edges each of start and goal may attach to.
        max_shared_fraction: a route sharing more than this fraction of the shorter route's
            length with an accepted candidate is a near-duplicate and is rejected.
        penalty: relative weight increase of the corridors of each found route.

    Raises:
        QueryError: start or goal not in the territory (``.reason``, ``.nearest_valid``).
        NoPath: start and goal are not connected.
    """
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    _, wg, qg = _prepare_query(graph, territory, start, goal, vehicle, n_attach)
    q = qg.graph
    factor: dict[tuple[int, int], float] = {}

    def weight(a, b, d) -> float:
        e = qg.pieces[(a, b)][2]
        return d["weight_s"] * factor.get(e, 1.0)

    accepted: list[Candidate] = []
    seen: set[tuple] = set()
    for _ in range(4 * k):
        try:
            path = nx.dijkstra_path(q, "S", "G", weight=weight)
        except nx.NetworkXNoPath:
            if accepted:
                break
            raise NoPath(
                "start and goal are in the same part of the territory but no skeleton route "
                "joins their attachments"
            ) from None
        route = _route(qg, path, wg)
        key = tuple(map(str, path))
        if key not in seen and all(
            _shared_fraction(route, c) <= max_shared_fraction for c in accepted
        ):
            accepted.append(route)
            if len(accepted) >= k:
                break
        seen.add(key)
        if not route.corridors:
            break  # the direct segment: nothing to penalise
        for e in route.corridors:
            factor[e] = factor.get(e, 1.0) * (1.0 + penalty)
    return sorted(accepted, key=lambda c: c.weight_s)


def max_min_clearance(
    graph: nx.Graph,
    territory: object,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    *,
    n_attach: int = 4,
) -> Candidate:
    """The route over the skeleton (with the same attachments) of largest bottleneck clearance.

    The widest path of an undirected graph runs along its maximum spanning tree; routes along the
    medial axis realise the territory's max-min clearance, which is what tests compare against
    an independent grid search.
    """
    _, wg, qg = _prepare_query(graph, territory, start, goal, vehicle, n_attach)
    und = nx.Graph()
    for (a, b), (_xy, cl, _) in qg.pieces.items():
        if not qg.graph.has_edge(a, b):
            continue
        w = float(np.min(cl)) if len(cl) else math.inf
        ka, kb = _state_node(a), _state_node(b)
        if ka == kb:
            continue
        if not und.has_edge(ka, kb) or und.edges[ka, kb]["width"] < w:
            und.add_edge(ka, kb, width=w, piece=(a, b))
    if "S" not in und or "G" not in und or not nx.has_path(und, "S", "G"):
        raise NoPath("start and goal are not connected over the skeleton")
    tree = nx.maximum_spanning_tree(und, weight="width")
    nodes = nx.shortest_path(tree, "S", "G")
    pts, cls = [], []
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        xy, cl, _ = qg.pieces[und.edges[a, b]["piece"]]
        if und.edges[a, b]["piece"][0] != _unstate(a, und.edges[a, b]["piece"]):
            xy, cl = xy[::-1], cl[::-1]
        pts.append(xy)
        cls.append(cl)
    points, clearance = np.concatenate(pts), np.concatenate(cls)
    return Candidate(
        points=points,
        length_m=float(np.sum(np.hypot(*np.diff(points, axis=0).T))),
        min_clearance_m=float(clearance.min()),
        weight_s=math.nan,
        clearance_m=clearance,
        nodes=(),
    )


def _state_node(state):
    """Map a query-graph state to the place it stands for (a skeleton node or S/G/attachment)."""
    if isinstance(state, tuple) and len(state) == 2 and not isinstance(state[0], str):
        return ("node", state[1])
    if isinstance(state, tuple) and state[0] == "goal":
        return ("goalpt", state[1])
    return state


def _unstate(place, piece):
    """The query-graph state among ``piece`` that stands for ``place``."""
    return piece[0] if _state_node(piece[0]) == place else piece[1]
