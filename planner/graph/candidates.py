"""Start/goal attachment and k diverse candidate routes over the weighted skeleton (§4.4).

A query attaches the start and goal poses by collision-free straight segments to the nearest
visible skeleton points (several options, on different edges, so that the attachment does not
force a bad corridor), adds them to the edge-expanded graph of the weighted skeleton (turn costs
need it) and searches it. Candidates are found by the penalty method: after each accepted route
the weights of the corridors it uses are raised, so the next search prefers other corridors; a
route that shares more than ``max_shared_fraction`` of its length with an accepted one (on the
same skeleton edges), or lies within ``MIN_SEPARATION_M`` of it, is a near-duplicate and is
rejected. The straight start–goal segment, when visible, competes like a corridor. The candidates
are returned by increasing true weight, the first being the unpenalised optimum.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely
from numba import njit
from scipy.spatial import cKDTree

from dynamics.jit import INLINED, KERNEL
from dynamics.limits import max_translation_speed
from dynamics.vehicle import Vehicle
from planner.graph.local_route import shortest_path_inside
from planner.graph.segment_screen import NEAR, UNSURE, screen_segments
from planner.graph.weights import (
    deflection_rad,
    line_graph,
    resample_polyline,
    turn_cost_s,
    turn_time,
    weight_graph,
)
from planner.space.clearance import exact_boundary_distance, geometry_boundary_index
from planner.types import NoPath, Pose, QueryError

__all__ = [
    "Candidate",
    "NoPath",
    "Pose",
    "QueryError",
    "RoutingIndex",
    "find_candidates",
    "max_min_clearance",
    "routing_index",
    "weight_graph",
]

#: Corridor key of the straight start-goal segment (when the start sees the goal).
DIRECT = (-1, -1)
#: Routes closer than this everywhere (Hausdorff distance, m) are the same path.
MIN_SEPARATION_M = 0.25
#: Sampling step (m) of a route the separation test measures the other's vertices against.
SEPARATION_STEP_M = 0.05
#: Start and goal closer than this (m) are one position: there is no path to plan between them.
MIN_QUERY_DISTANCE_M = 1e-3
#: Straight segments keep this much (or their ends' clearance, if less) from the boundary (m).
GRAZE_M = 0.05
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
    """A skeleton point seen from a pose: edge (u < v), polyline index, distance, and its row in
    the routing index's targets (its point: ``RoutingIndex.points[row]``)."""

    u: int
    v: int
    index: int
    distance_m: float
    row: int


def _interner(old: dict, new: dict, offset: int, store: list) -> Callable[[object], int]:
    """An id per distinct value: ``old``'s ids first, else a new id (``offset`` + its position
    in ``store``, where the value is appended) remembered in ``new``."""

    def intern(x: object) -> int:
        i = old.get(x)
        if i is None:
            i = new.get(x)
            if i is None:
                i = new[x] = offset + len(store)
                store.append(x)
        return i

    return intern


@dataclass(frozen=True, eq=False)
class _LineArrays:
    """Transitions of the edge-expanded graph as arrays in sparse-matrix layout (by source state;
    transitions of one source in the order they were given), for ``_shortest_kernel``: the
    routing index's, or a query's overlay on them (``base``), whose new states and corridors
    are numbered after the base's and whose rows are searched after the base's.

    Attributes:
        states: the states this level adds, ids from ``offset`` on.
        dst: next state id of each transition, Shape (E,).
        weight_s: its unscaled weight, Shape (E,).
        corridor_id: id of its corridor, Shape (E,).
        corridors: the corridor keys this level adds (the base's: ``None`` first, never
            penalised), ids from the base's count on.
        ids, cids: state -> id, corridor -> id, of this level's additions.
        indptr: the transitions of state i are ``indptr[i]:indptr[i + 1]``, over every state
            (the base's and the overlay's), Shape (S + 1,).
        pairs: (source id, next id) -> its transitions' (weight_s, corridor id), in row order.
        base: the routing index's transitions under an overlay, else None.
    """

    states: list
    dst: np.ndarray
    weight_s: np.ndarray
    corridor_id: np.ndarray
    corridors: list
    ids: dict
    cids: dict
    indptr: np.ndarray
    pairs: dict
    base: _LineArrays | None = None

    @classmethod
    def of(cls, items, base: _LineArrays | None = None) -> _LineArrays:
        """From ``(state, [(next, weight_s, corridor), ...])`` items, as an overlay on ``base``
        if given (its maps are read, not copied: a query's overlay costs about its own size)."""
        n_states = base.n_states if base else 0
        n_corr = base.n_corridors if base else 0
        states: list = []
        corridors: list = [] if base else [None]
        ids: dict = {}
        cids: dict = {} if base else {None: 0}
        state_id = _interner(base.ids if base else {}, ids, n_states, states)
        corridor_id = _interner(base.cids if base else {}, cids, n_corr, corridors)
        src: list[int] = []
        dst: list[int] = []
        weight: list[float] = []
        cid: list[int] = []
        pairs: dict = {}
        for a, lst in items:
            if not lst:  # a state with no transitions is not numbered
                continue
            ia = state_id(a)
            for b, w, c in lst:
                ib, ic = state_id(b), corridor_id(c)
                src.append(ia)
                dst.append(ib)
                weight.append(w)
                cid.append(ic)
                _group(pairs, (ia, ib), (w, ic))
        sources = np.array(src, dtype=np.int64)
        by_source = np.argsort(sources, kind="stable")
        rows = sources[by_source]
        return cls(
            states,
            np.array(dst, dtype=np.int64)[by_source],
            np.array(weight, dtype=float).reshape(-1)[by_source],
            np.array(cid, dtype=np.int64)[by_source],
            corridors,
            ids,
            cids,
            np.searchsorted(rows, np.arange(n_states + len(states) + 1)),
            pairs,
            base,
        )

    @property
    def n_states(self) -> int:
        """States of the base and this level."""
        return len(self.indptr) - 1

    @property
    def n_corridors(self) -> int:
        """Corridors of the base and this level."""
        return (self.base.n_corridors if self.base else 0) + len(self.corridors)

    def state(self, i: int):
        """The state of id ``i``."""
        offset = self.base.n_states if self.base else 0
        return self.states[i - offset] if i >= offset else self.base.state(i)

    def state_id(self, x) -> int:
        """The id of state ``x``, -1 if it is not one."""
        i = self.ids.get(x)
        return i if i is not None else (self.base.state_id(x) if self.base else -1)

    def corridor(self, c) -> int | None:
        """The id of corridor ``c``, None if no transition drives it."""
        i = self.cids.get(c)
        return i if i is not None or self.base is None else self.base.corridor(c)

    def options(self, a: int, b: int) -> list[tuple[float, int]]:
        """(weight_s, corridor id) of each transition a → b, in row order (an overlay's
        transitions all touch one of its own states, so a pair is the base's or the overlay's)."""
        found = self.pairs.get((a, b))
        return found if found is not None or self.base is None else self.base.options(a, b)


@dataclass(frozen=True, eq=False)
class RoutingIndex:
    """Per-map, per-vehicle routing data derived from a weighted skeleton; reuse it across queries.

    Attributes:
        graph: the weighted skeleton.
        geometry: the territory geometry it belongs to.
        vehicle_key: ``repr`` of the vehicle the weights are for.
        points: attachment targets (interior polyline vertices), Shape (N, 2).
        refs: (u, v, index) of each target on edge u < v, Shape (N, 3).
        tree: k-d tree of ``points``.
        adjacency: edge-expanded graph as ``{state: [(next_state, weight_s, corridor), ...]}``
            with states ``(u, v)`` = "arrived at v along u–v" (see ``weights.line_graph``).
        isolated: skeleton nodes without edges (a convex-ish piece reduced to its centre) and
            their positions, Shape (M, 2): routes may pass through them.
        point_clearance: exact distance of each target to the territory boundary, Shape (N,), m.
        leave: direction in which the edge leaves each target towards its ``u`` end ([:, 0])
            and its ``v`` end ([:, 1]), measured over the target's clearance (>= 0.3 m, at most
            to the end), Shape (N, 2, 2) (not normalised).
        driven: per line-graph state ``(u, v)``, the edge as driven from u to v: polyline,
            clearance, corridor, length (m), first and last point (what a route joins).
        edge_id: an id per skeleton edge of each target (0 .. E - 1, E <= N), Shape (N,).
        edge_arrays: per skeleton edge ``(u, v)``, u < v (u == v for a loop): its polyline
            (Shape (K, 2), m), clearance (Shape (K,), m) and cumulative time (Shape (K,), s),
            read without the graph's views (a query slices a dozen of them).
        arrivals: per driven edge ``(end, other)``: the line-graph states ``(z, end)`` that may
            turn into it at ``end`` (``z`` a neighbour of ``end`` other than ``other``, in the
            graph's neighbour order) with that turn's time (s).
    """

    graph: nx.Graph
    geometry: object
    vehicle_key: str
    points: np.ndarray
    refs: np.ndarray
    tree: cKDTree | None
    adjacency: dict
    isolated: tuple[tuple[int, ...], np.ndarray]
    line_arrays: _LineArrays
    parts: np.ndarray
    point_clearance: np.ndarray
    leave: np.ndarray
    driven: Mapping
    edge_id: np.ndarray
    edge_arrays: Mapping
    arrivals: Mapping

    def part_of(self, x: float, y: float) -> int:
        """Index of the territory part holding (x, y) (m), -1 if none."""
        return int(self.parts_of(np.array([[x, y]]))[0])

    def parts_of(self, xy: np.ndarray) -> np.ndarray:
        """Index of the (first) territory part holding each point (Shape (N, 2), m), -1 if
        none. Shape (N,)."""
        hit = shapely.intersects_xy(self.parts[:, None], xy[:, 0], xy[:, 1])
        return np.where(hit.any(axis=0), hit.argmax(axis=0), -1)


def routing_index(graph: nx.Graph, territory: object, vehicle: Vehicle) -> RoutingIndex:
    """The per-map routing data (weights the graph for the vehicle if needed): build it once
    per prepared map (``PreparedMap.routing``) and pass it to :func:`find_candidates`."""
    geom = _geometry(territory)
    shapely.prepare(geom)
    wg = graph
    if any("time_s" not in d for _, _, d in graph.edges(data=True)) or (
        graph.graph.get("vehicle_key") != repr(vehicle)
    ):
        wg = weight_graph(graph, vehicle)
    xy, ref = [], []
    for u, v, d in wg.edges(data=True):
        k = len(d["polyline"])
        if k > 2:
            xy.append(d["polyline"][1:-1])
            idx = np.arange(1, k - 1)
            ref.append(np.column_stack([np.full(k - 2, min(u, v)), np.full(k - 2, max(u, v)), idx]))
    points = np.concatenate(xy) if xy else np.zeros((0, 2))
    refs = np.concatenate(ref) if ref else np.zeros((0, 3), dtype=np.int64)
    clearance = exact_boundary_distance(geometry_boundary_index(geom), points)
    edges, edge_id = _edge_ids(refs)
    adjacency: dict = {}
    for a, b, d in line_graph(wg).edges(data=True):
        corridor = (min(b), max(b))
        adjacency.setdefault(a, []).append((b, d["weight_s"], corridor))
    return RoutingIndex(
        graph=wg,
        geometry=geom,
        vehicle_key=repr(vehicle),
        points=points,
        refs=refs,
        tree=cKDTree(points) if len(points) else None,
        adjacency=adjacency,
        line_arrays=_LineArrays.of(adjacency.items()),
        isolated=(
            tuple(n for n in wg.nodes if wg.degree(n) == 0),
            np.array([wg.nodes[n]["pos"] for n in wg.nodes if wg.degree(n) == 0]).reshape(-1, 2),
        ),
        parts=_prepared_parts(geom),
        point_clearance=clearance,
        leave=_leave_directions(wg, refs, edges, edge_id),
        edge_id=edge_id,
        driven={state: _driven(wg, *state) for state in adjacency},
        edge_arrays={
            (min(u, v), max(u, v)): (d["polyline"], d["clearance_m"], d["time_cum_s"])
            for u, v, d in wg.edges(data=True)
        },
        arrivals=_arrivals(wg),
    )


def _arrivals(wg: nx.Graph) -> dict:
    """``RoutingIndex.arrivals``: per directed edge (end, other), the states (z, end) turning
    into it and the turn's time (s), z over ``wg.neighbors(end)`` without end and other.

    A self-loop (end == other) has none: ``weight_graph`` prices no turn into a loop and
    ``line_graph`` has no transition into its state, so a goal on a loop is reached only from a
    start on the same loop."""
    out: dict = {}
    for u, v in wg.edges:
        for end, other in ((u, v), (v, u)):
            out[(end, other)] = (
                ()
                if end == other
                else tuple(
                    ((z, end), turn_time(wg, z, end, other))
                    for z in wg.neighbors(end)
                    if z not in (end, other)
                )
            )
    return out


def _driven(wg: nx.Graph, u: int, v: int) -> tuple:
    """Edge u–v as driven from u: polyline, clearance, corridor, length, end points."""
    d = wg.edges[u, v]
    xy, cl = d["polyline"], d["clearance_m"]
    xy, cl, e = (xy, cl, (u, v)) if u < v else (xy[::-1], cl[::-1], (v, u))
    return xy, cl, e, float(d["length_m"]), tuple(xy[0].tolist()), tuple(xy[-1].tolist())


def _edge_ids(refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct edges of the attachment targets (``refs``, Shape (N, 3)) as (u, v) rows,
    Shape (E, 2), and each target's row among them (its edge id), Shape (N,)."""
    if len(refs) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    span = int(refs[:, 1].max()) + 1  # one integer key per edge (np.unique by rows is slow)
    keys, row = np.unique(refs[:, 0] * span + refs[:, 1], return_inverse=True)
    return np.column_stack(divmod(keys, span)), row.reshape(-1)


def _leave_directions(wg: nx.Graph, refs: np.ndarray, edges: np.ndarray, row: np.ndarray):
    """``_direction`` of the pieces from each attachment target (``refs``, Shape (N, 3); its
    edge's row ``row`` in ``edges`` (``_edge_ids``)) to its edge's two ends, all at once.
    Shape (N, 2, 2): towards ``u``, towards ``v``.

    The edges' polylines are laid end to end on one increasing arc-length axis (a 1 m gap
    between edges) and every look-ahead is clipped to its own edge's span of it, so one
    ``np.interp`` per coordinate finds them all."""
    if len(refs) == 0:
        return np.zeros((0, 2, 2))
    data = [wg.edges[u, v] for u, v in edges.tolist()]
    lines = [d["polyline"] for d in data]
    clear = np.concatenate([d["clearance_m"] for d in data])
    sizes = np.array([len(xy) for xy in lines])
    start = np.r_[0, np.cumsum(sizes)[:-1]]
    pts = np.concatenate(lines)
    step = np.r_[0.0, np.hypot(*np.diff(pts, axis=0).T)]
    step[start[1:]] = 1.0  # the gap between one edge's last vertex and the next one's first
    arc = np.cumsum(step)
    first = start[row]
    at = first + refs[:, 2]
    last = first + sizes[row] - 1
    look = np.maximum(clear[at], 0.3)
    out = np.empty((len(refs), 2, 2))
    for side, target in enumerate(
        (
            arc[at] - np.minimum(look, arc[at] - arc[first]),
            arc[at] + np.minimum(look, arc[last] - arc[at]),
        )
    ):
        p = np.column_stack([np.interp(target, arc, pts[:, 0]), np.interp(target, arc, pts[:, 1])])
        out[:, side] = p - pts[at]
    return out


def _prepared_parts(geom) -> np.ndarray:
    parts = shapely.get_parts(geom)
    shapely.prepare(parts)
    return parts


def _index_for(graph: nx.Graph | RoutingIndex, territory: object, vehicle: Vehicle) -> RoutingIndex:
    """``graph`` itself when it is the routing index of this territory and vehicle, else one built
    for this query (nothing is stored: the caller keeps an index to reuse it)."""
    geom = _geometry(territory)
    if isinstance(graph, RoutingIndex):
        same = graph.geometry is geom or graph.geometry.equals_exact(geom, 0.0)
        if graph.vehicle_key == repr(vehicle) and same:
            return graph
        graph = graph.graph
    return routing_index(graph, territory, vehicle)


def _visible(
    index: RoutingIndex,
    origin: np.ndarray,
    targets: np.ndarray,
    keep_m: float = GRAZE_M,
    clear: tuple[float, np.ndarray] | None = None,
) -> np.ndarray:
    """Which straight segments origin → target (Shape (N, 2)) are usable. Shape (N,) bool.

    ``origin`` (Shape (2,)) lies in the territory. A segment is usable when every point of it
    keeps at least ``min(keep_m, clearance of its two ends)`` from the boundary (exact
    segment-to-boundary distance): a segment touching an obstacle's corner leaves no room for
    any smoothing. Such a segment cannot cross the boundary, so it lies inside. Decided,
    cheapest first, by the two ends' clearance discs (``_disc_sure``), then ``_exact_visible``.
    ``clear``: the ends' exact clearances (origin's, targets' Shape (N,)) when the caller
    knows them.
    """
    if len(targets) == 0:
        return np.zeros(0, dtype=bool)
    if clear is None:
        bindex = geometry_boundary_index(index.geometry)
        d_ends = exact_boundary_distance(bindex, np.vstack([origin, targets]))
        clear = (float(d_ends[0]), d_ends[1:])
    need, sure = _disc_sure(origin, targets, *clear, keep_m)
    ok = np.ones(len(targets), dtype=bool)
    rest = np.flatnonzero(~sure)
    if len(rest):
        origins = np.broadcast_to(origin, (len(rest), 2))
        ok[rest] = _exact_visible(index, origins, targets[rest], need[rest])
    return ok


def _exact_visible(
    index: RoutingIndex, origins: np.ndarray, targets: np.ndarray, need: np.ndarray
) -> np.ndarray:
    """Whether each segment origin → target (Shapes (N, 2), m) keeps ``need`` (m, Shape (N,),
    ``_disc_sure``'s) from the territory boundary, inside it. Shape (N,) bool.

    The compiled screen (``segment_screen``) decides most, GEOS's ``dwithin`` on the boundary
    segments what it leaves; for ``need <= 0`` (an end on the boundary itself) only GEOS's
    inside test asks."""
    geom = index.geometry
    bindex = geometry_boundary_index(geom)
    ok = np.ones(len(targets), dtype=bool)

    def lines(which: np.ndarray) -> np.ndarray:
        return shapely.linestrings(np.stack([origins[which], targets[which]], axis=1))

    touching = need <= 0.0
    if np.any(touching):  # an end on the boundary: no clearance asked, only inside
        ok[touching] = shapely.covers(geom, lines(np.flatnonzero(touching)))
    far = np.flatnonzero(~touching)
    if bindex.grid is not None and len(far):
        verdict = screen_segments(bindex.grid, origins[far], targets[far], need[far])
        ok[far[verdict == NEAR]] = False
        far = far[verdict == UNSURE]
    if len(far):
        hit, _ = bindex.segments.query(lines(far), predicate="dwithin", distance=need[far])
        ok[far[hit]] = False
    return ok


def _disc_sure(
    origin: np.ndarray,
    targets: np.ndarray,
    d_origin: float | np.ndarray,
    d_targets: np.ndarray,
    keep_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The clearance (m) each segment origin → target (Shape (2,) or (N, 2) → (N, 2)) must keep
    (``_visible``'s rule, a hair below it), Shape (N,), and whether the discs of its ends'
    clearances (``d_origin``, ``d_targets``, m) prove it, Shape (N,) bool: the segment's
    clearance is at least ``(r_origin + r_target - length) / 2`` (where the two bounds meet).
    An end on the boundary (``need <= 0``) is never proven: it is ``_exact_visible``'s."""
    need = np.minimum(keep_m, np.minimum(d_origin, d_targets)) - 1e-9
    step = targets - origin
    length = np.hypot(step[:, 0], step[:, 1])
    return need, (0.5 * (d_origin + d_targets - length) >= need) & (need > 0.0)


def _attachments(
    index: RoutingIndex, origins: np.ndarray, d_origin: np.ndarray, n_attach: int, keep_m: float
) -> tuple[list[list[_Attach]], bool]:
    """For each pose (``origins``, Shape (P, 2), m; its exact clearance ``d_origin`` Shape (P,),
    m): its nearest visible skeleton points, one per edge, on up to ``n_attach`` edges, nearest
    first; and whether the straight segment from the first pose to the second keeps ``keep_m``
    (``_visible``'s rule), decided with them.

    Among a pose's 64 nearest targets (more only if none is visible), an edge's first visible
    one attaches it and the first ``n_attach`` edges so found are taken. The clearance discs
    decide most targets at once (``_disc_sure``); the others are tested together
    (``_exact_visible``), only those the answer can depend on (``_undecided``)."""
    out: list[list[_Attach]] = [[] for _ in range(len(origins))]
    d_need, d_sure = _disc_sure(origins[0], origins[1:2], d_origin[0], d_origin[1:2], keep_m)
    direct = bool(d_sure[0])
    straight = None if direct else (origins[:1], origins[1:2], d_need)  # still to be tested
    todo, k = list(range(len(origins))), min(64, len(index.points))
    while todo and index.tree is not None:
        dist, idx = (x.reshape(len(todo), k) for x in index.tree.query(origins[todo], k=k))
        seg_o = np.repeat(origins[todo], k, axis=0)
        seg_t = index.points[idx.ravel()]
        need, visible = _disc_sure(
            seg_o, seg_t, np.repeat(d_origin[todo], k), index.point_clearance[idx.ravel()], GRAZE_M
        )
        edges, sure = index.edge_id[idx].tolist(), visible.reshape(len(todo), k).tolist()
        test = [r * k + j for r, e in enumerate(edges) for j in _undecided(e, sure[r], n_attach)]
        if straight is not None:  # one exact test for all
            ends = [
                np.concatenate([x[test], y])
                for x, y in zip((seg_o, seg_t, need), straight, strict=True)
            ]
            verdict = _exact_visible(index, *ends)
            visible[test], direct, straight = verdict[:-1], bool(verdict[-1]), None
        elif test:
            visible[test] = _exact_visible(index, seg_o[test], seg_t[test], need[test])
        visible = visible.reshape(len(todo), k).tolist()
        again = []
        for row, p in enumerate(todo):
            out[p] = _first_per_edge(index, dist[row], idx[row], edges[row], visible[row], n_attach)
            if not out[p] and k < len(index.points):
                again.append(p)
        todo, k = again, min(4 * k, len(index.points))
    if straight is not None:  # no skeleton targets
        direct = bool(_exact_visible(index, *straight)[0])
    return out, direct


def _undecided(edges: list[int], sure: list[bool], n_attach: int) -> list[int]:
    """The positions among a pose's nearest targets (their edge ids ``edges`` and whether the
    discs prove them visible, ``sure``, nearest first) whose exact test can change the
    attachments: not proven, not after a proven target of their edge, and before the proven
    target that completes ``n_attach`` edges."""
    proven: set[int] = set()
    out = []
    for j, (e, ok) in enumerate(zip(edges, sure, strict=True)):
        if e in proven:
            continue
        if ok:
            proven.add(e)
            if len(proven) >= n_attach:
                break
        else:
            out.append(j)
    return out


def _first_per_edge(
    index: RoutingIndex,
    dist: np.ndarray,
    idx: np.ndarray,
    edges: list[int],
    visible: list[bool],
    n_attach: int,
) -> list[_Attach]:
    """The first visible target of each edge among ``idx`` (Shape (K,), nearest first, at
    ``dist`` m; their edge ids ``edges`` and visibility ``visible``), on the first ``n_attach``
    edges so found, as attachments by distance."""
    seen: set[int] = set()
    take = []
    for col, (e, ok) in enumerate(zip(edges, visible, strict=True)):
        if ok and e not in seen:
            seen.add(e)
            take.append(col)
            if len(take) >= n_attach:
                break
    rows = idx[take]
    found = [
        _Attach(u, v, j, d, i)
        for (u, v, j), d, i in zip(
            index.refs[rows].tolist(),
            dist[take].tolist(),
            rows.tolist(),
            strict=True,
        )
    ]
    return sorted(found, key=lambda a: a.distance_m)


def _segment_samples(ends: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, list[int]]:
    """Samples of each straight segment a → b (``ends``: Shapes (2,), m) at about
    :data:`ATTACH_SAMPLE_M`, both ends included: ``a + t (b - a)`` at ``np.linspace(0, 1, n +
    1)``'s t, all segments in one evaluation. Shape (M, 2), segment i's rows
    ``bounds[i]:bounds[i + 1]``; and ``bounds``."""
    a, b = (np.array(x, dtype=float).reshape(-1, 2) for x in zip(*ends, strict=True))
    d = b - a
    n = np.maximum(np.ceil(np.hypot(d[:, 0], d[:, 1]) / ATTACH_SAMPLE_M), 1.0).astype(np.int64)
    counts = n + 1
    first = np.cumsum(counts) - counts
    # linspace's own t: i * (1 / n), the last one exactly 1
    i = np.arange(int(counts.sum())) - np.repeat(first, counts)
    t = i * np.repeat(1.0 / n, counts)
    t[first + counts - 1] = 1.0
    xy = np.repeat(a, counts, axis=0) + t[:, None] * np.repeat(d, counts, axis=0)
    return xy, [*first.tolist(), len(xy)]


def _group(groups: dict, key, item) -> None:
    """Append ``item`` to ``groups[key]``, a new list if absent (``setdefault`` would build a
    list per call; a defaultdict would create entries on every read)."""
    found = groups.get(key)
    if found is None:
        groups[key] = [item]
    else:
        found.append(item)


def _piece(
    index: RoutingIndex, u: int, v: int, i: int, j: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Polyline (Shape (|j − i| + 1, 2), m), clearance (Shape (|j − i| + 1,), m) and time (s)
    of edge (u, v), u <= v (u == v for a loop), from its vertex i to vertex j (either order)."""
    polyline, clearance, time_cum = index.edge_arrays[(u, v)]
    lo, hi = (i, j) if i <= j else (j, i)
    xy, c = polyline[lo : hi + 1], clearance[lo : hi + 1]
    t = float(time_cum[hi] - time_cum[lo])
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
class _Query:
    """The per-query overlay on the routing index: start/goal states and their pieces."""

    index: RoutingIndex
    extra: dict = field(default_factory=dict)  # state -> [(next, weight_s, corridor)]
    pieces: dict = field(default_factory=dict)  # (state, next) -> (xy, clearance, corridor)
    compiled: tuple | None = None  # Query._search_arrays, once the overlay is complete
    scale: np.ndarray | None = None  # per corridor id: the penalties' product (``penalise``)
    lengths: dict = field(default_factory=dict)  # (state, next) -> m
    penalised: bool = False  # whether ``penalise`` scaled a corridor

    def length(self, a, b) -> float:
        """Length (m) of the piece a → b (remembered: the same pieces recur across searches; a
        whole skeleton edge has its length stored)."""
        key = (a, b)
        found = self.lengths.get(key)
        if found is None:
            if key in self.pieces:
                xy = self.pieces[key][0]
                found = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
            else:
                found = float(self.index.graph.edges[b]["length_m"])
            self.lengths[key] = found
        return found

    def piece(self, a, b) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
        """Polyline, clearance (Shapes (K, 2), (K,)) and corridor of the step a → b; a straight
        segment is sampled and measured when first asked for (most are never on a route)."""
        found = self.pieces.get((a, b))
        if found is not None:
            if found[1] is None:
                self.measure([(a, b)])
                found = self.pieces[(a, b)]
            return found
        u, v = b  # a line-graph transition drives edge u–v from u
        d = self.index.graph.edges[u, v]
        xy, cl = d["polyline"], d["clearance_m"]
        return (xy, cl, (u, v)) if u < v else (xy[::-1], cl[::-1], (v, u))

    def measure(self, steps: Iterable[tuple]) -> None:
        """Sample the straight segments among ``steps`` ((state, next) pairs) not sampled yet and
        measure their clearance, all in one exact distance query."""
        todo = [key for key in steps if key in self.pieces and self.pieces[key][1] is None]
        if not todo:
            return
        xy, bounds = _segment_samples([self.pieces[key][0] for key in todo])
        clear = exact_boundary_distance(geometry_boundary_index(self.index.geometry), xy)
        for key, lo, hi in zip(todo, bounds[:-1], bounds[1:], strict=True):
            self.pieces[key] = (xy[lo:hi], clear[lo:hi], self.pieces[key][2])

    def _search_arrays(self) -> tuple:
        """This query's transitions on the index's (``_LineArrays`` overlay), S's and G's ids and
        the search's work arrays (built once)."""
        if self.compiled is None:
            arrays = _LineArrays.of(self.extra.items(), self.index.line_arrays)
            n, e = arrays.n_states, len(arrays.dst) + len(arrays.base.dst) + 1
            work = (np.empty(n), np.empty(n, dtype=np.int64), np.empty(e))
            work += (np.empty(e, dtype=np.int64),)
            self.compiled = (arrays, arrays.state_id("S"), arrays.state_id("G"), work)
            self.scale = np.ones(arrays.n_corridors)
        return self.compiled

    def penalise(self, corridors: Iterable[tuple[int, int]], factor: float) -> None:
        """Scale the weights of ``corridors`` (keys: skeleton edges, ``DIRECT``) by ``factor``
        in later searches."""
        arrays = self._search_arrays()[0]
        for c in corridors:
            i = arrays.corridor(c)
            if i is not None:
                self.scale[i] *= factor
                self.penalised = True

    def shortest(self) -> list[int] | None:
        """Dijkstra from "S" to "G" (``_shortest_kernel``) with corridor weights scaled as
        :meth:`penalise` asked (parallel transitions kept, the cheaper one wins).

        Returns:
            the state ids of the path (for :meth:`route_of`, asked only for a path not seen
            before), or None.
        """
        arrays, s_id, g_id, work = self._search_arrays()
        if s_id < 0 or g_id < 0:
            return None
        base = arrays.base
        scaled = (base.weight_s, arrays.weight_s)  # unpenalised: x * 1.0 is x
        if self.penalised:
            scaled = tuple(
                w * self.scale[c]
                for w, c in zip(scaled, (base.corridor_id, arrays.corridor_id), strict=True)
            )
        found = _shortest_kernel(
            base.indptr, base.dst, scaled[0], arrays.indptr, arrays.dst, scaled[1], s_id, g_id,
            *work,
        )  # fmt: skip
        if not found:
            return None
        pred = work[1]
        path_ids = [g_id]
        while path_ids[-1] != s_id:
            path_ids.append(int(pred[path_ids[-1]]))
        path_ids.reverse()
        return path_ids

    def route_of(self, path_ids: list[int]) -> tuple[list, list[float]]:
        """The states of a path :meth:`shortest` found and the unscaled weight of each step: of
        the transition the search took (the cheapest scaled one between the two states, the
        first of equals)."""
        arrays = self.compiled[0]
        weights = []
        for step in zip(path_ids[:-1], path_ids[1:], strict=True):
            options = arrays.options(*step)
            if len(options) > 1:
                options = [min(options, key=lambda o: o[0] * self.scale[o[1]])]
            weights.append(options[0][0])
        return [arrays.state(i) for i in path_ids], weights


@njit(**KERNEL)
def _shortest_kernel(ptr_a, dst_a, w_a, ptr_b, dst_b, w_b, source, target, dist, pred, keys, ids):
    """Dijkstra from ``source`` until ``target`` is settled over two transition sets in
    sparse-matrix layout on the same states (a: the routing index's, over its states only; b:
    a query's overlay, over all; ``ptr`` Shape (S_a + 1,) / (S + 1,), ``dst`` and weights
    Shape (E,), weights scaled, >= 0), a state's a-transitions relaxed before its b ones.

    Writes every reached state's distance and predecessor (``dist`` Shape (S,), ``pred`` (S,),
    -1 unreached); ``keys``, ``ids`` (Shape (E_a + E_b + 1,)) are its binary heap's storage.
    The heap orders entries by (distance, state id), as a heap of Python tuples would: between
    routes of equal cost it keeps the first settled. Returns whether ``target`` is reached.
    """
    n_a = len(ptr_a) - 1
    for i in range(len(dist)):
        dist[i] = np.inf
        pred[i] = -1
    dist[source] = 0.0
    keys[0], ids[0], size = 0.0, source, 1
    while size > 0:
        d, a = keys[0], ids[0]
        size -= 1
        k, v = keys[size], ids[size]
        i, c = 0, 1
        while c < size:  # the last entry sifted down from the root
            if c + 1 < size and (
                keys[c + 1] < keys[c] or (keys[c + 1] == keys[c] and ids[c + 1] < ids[c])
            ):
                c += 1
            if not (keys[c] < k or (keys[c] == k and ids[c] < v)):
                break
            keys[i], ids[i] = keys[c], ids[c]
            i, c = c, 2 * c + 1
        keys[i], ids[i] = k, v
        if d > dist[a]:  # an entry left from before a shorter way was found
            continue
        if a == target:
            return True
        if a < n_a:
            for j in range(ptr_a[a], ptr_a[a + 1]):
                size = _relax(keys, ids, size, dist, pred, a, dst_a[j], d + w_a[j])
        for j in range(ptr_b[a], ptr_b[a + 1]):
            size = _relax(keys, ids, size, dist, pred, a, dst_b[j], d + w_b[j])
    return False


@njit(**INLINED)
def _relax(keys, ids, size, dist, pred, a, b, nd):
    """Reach state ``b`` from ``a`` at distance ``nd`` if that is shorter: its heap entry sifted
    up. Returns the heap's new size."""
    if not nd < dist[b]:
        return size
    dist[b], pred[b] = nd, a
    i = size
    while i > 0:
        p = (i - 1) // 2
        if keys[p] < nd or (keys[p] == nd and ids[p] < b):
            break
        keys[i], ids[i] = keys[p], ids[p]
        i = p
    keys[i], ids[i] = nd, b
    return size + 1


class _Steps:
    """The query's transitions as they are found; their turn costs are evaluated together at
    the end (one vectorised ``turn_cost_s`` instead of one call per transition)."""

    def __init__(self, index: RoutingIndex, vehicle: Vehicle) -> None:
        self.index, self.vehicle = index, vehicle
        self.a_max = index.graph.graph["accel_max_mps2"]
        self.v_line = max_translation_speed(vehicle)
        self.rows: list[tuple] = []  # (a, b, weight_s, xy, clearance, corridor)
        self.turns: list[tuple] = []  # (row, incoming, outgoing direction, clearance)

    def add(self, a, b, weight_s: float, xy, cl, corridor, turn=None) -> None:
        """A transition; ``turn`` = (incoming, outgoing direction, clearance) adds the cost of
        stopping to turn there (the omni vehicle may)."""
        if turn is not None:
            self.turns.append((len(self.rows), turn[0], turn[1], float(turn[2])))
        self.rows.append((a, b, float(weight_s), xy, cl, corridor))

    def segment(
        self, p: np.ndarray, r: np.ndarray, clearance: bool = False
    ) -> tuple[tuple | np.ndarray, np.ndarray | None, float]:
        """The straight segment p → r: its ends (sampled, with their clearance, when a route
        uses it: ``_Query.measure``) or, if ``clearance`` is asked, its samples; their
        clearance (None unless asked) and its time at top speed (s)."""
        if not clearance:
            return (p, r), None, float(np.hypot(*(r - p))) / self.v_line
        seg = _segment_samples([(p, r)])[0]
        clear = exact_boundary_distance(geometry_boundary_index(self.index.geometry), seg)
        return seg, clear, float(np.hypot(*(r - p))) / self.v_line

    def query(self) -> _Query:
        weights = [row[2] for row in self.rows]
        if self.turns:
            rows, incoming, outgoing, clear = (np.array(x) for x in zip(*self.turns, strict=True))
            theta = deflection_rad(incoming, outgoing)
            cost = turn_cost_s(theta, clear, self.v_line, self.vehicle, self.a_max)
            for i, c in zip(rows.tolist(), cost.tolist(), strict=True):
                weights[i] = c + weights[i]
        q = _Query(self.index)
        extra, pieces = q.extra, q.pieces
        for (a, b, _, xy, cl, corridor), w in zip(self.rows, weights, strict=True):
            _group(extra, a, (b, w, corridor))
            pieces[(a, b)] = (xy, cl, corridor)
        return q


def _leave(index: RoutingIndex, att: _Attach, to_v: bool) -> np.ndarray:
    """Direction leaving the attachment along its edge towards ``v`` (else ``u``), as the index
    stores it. Shape (2,)."""
    return index.leave[att.row, int(to_v)]


def _look(cl: float) -> float:
    """How far (m) along a piece its leaving direction is measured: its clearance, >= 0.3 m."""
    return max(cl, 0.3)


def _start_steps(steps: _Steps, p_start: np.ndarray, starts: list[_Attach]) -> None:
    """S → each start attachment, and from it along its edge to either end node."""
    index = steps.index
    for n, att in enumerate(starts):
        sid = ("start", n)
        r = index.points[att.row]
        seg, seg_c, t_seg = steps.segment(p_start, r)
        steps.add("S", sid, t_seg, seg, seg_c, None)
        last = len(index.edge_arrays[(att.u, att.v)][0]) - 1
        incoming = r - p_start
        for end, j in ((att.u, 0), (att.v, last)):
            other = att.v if end == att.u else att.u
            xy, cl, t = _piece(index, att.u, att.v, att.index, j)
            turn = (incoming, _leave(index, att, end == att.v), float(cl[0]))
            steps.add(sid, (other, end), t, xy, cl, (att.u, att.v), turn)


def _goal_steps(
    steps: _Steps, p_start: np.ndarray, p_goal: np.ndarray, starts: list, goals: list
) -> None:
    """Each goal attachment reached along its edge from either end node (from the nodes
    before it), or from a start attachment on the same edge; from it to G."""
    index = steps.index
    for n, att in enumerate(goals):
        r = index.points[att.row]
        seg, seg_c, t_seg = steps.segment(r, p_goal)
        last = len(index.edge_arrays[(att.u, att.v)][0]) - 1
        outgoing = p_goal - r
        for end, j in ((att.u, 0), (att.v, last)):
            gid = ("goal", n, end)
            other = att.v if end == att.u else att.u
            xy, cl, t = _piece(index, att.u, att.v, j, att.index)
            arrive = -_leave(index, att, end == att.v)
            steps.add(gid, "G", t_seg, seg, seg_c, None, (arrive, outgoing, float(cl[-1])))
            for state, turn_s in index.arrivals[(end, other)]:
                steps.add(state, gid, turn_s + t, xy, cl, (att.u, att.v))
            _same_edge_steps(steps, p_start, starts, att, end, gid)


def _same_edge_steps(
    steps: _Steps, p_start: np.ndarray, starts: list[_Attach], att: _Attach, end: int, gid
) -> None:
    """Start attachments on the goal attachment's edge, driven along it towards the goal (the
    direction that arrives at ``end``'s side)."""
    for m, s_att in enumerate(starts):
        if (s_att.u, s_att.v) != (att.u, att.v):
            continue
        ahead = s_att.index < att.index if end == att.u else s_att.index > att.index
        if not ahead:
            continue
        xy, cl, t = _piece(steps.index, att.u, att.v, s_att.index, att.index)
        leave = _direction(xy, True, _look(float(cl[0])))
        turn = (steps.index.points[s_att.row] - p_start, leave, float(cl[0]))
        steps.add(("start", m), gid, t, xy, cl, (att.u, att.v), turn)


def _isolated_steps(steps: _Steps, p_start: np.ndarray, p_goal: np.ndarray) -> None:
    """Through a skeleton node without edges that both start and goal see."""
    iso_nodes, iso_xy = steps.index.isolated
    if not iso_nodes:
        return
    both = _visible(steps.index, p_start, iso_xy) & _visible(steps.index, p_goal, iso_xy)
    for n, r in zip(np.asarray(iso_nodes)[both], iso_xy[both], strict=True):
        seg_a, c_a, t_a = steps.segment(p_start, r, clearance=True)  # the turn needs c_a[-1]
        seg_b, c_b, t_b = steps.segment(r, p_goal)
        steps.add("S", ("iso", int(n)), t_a, seg_a, c_a, None)
        steps.add(("iso", int(n)), "G", t_b, seg_b, c_b, None, (r - p_start, p_goal - r, c_a[-1]))


def _build_query(
    index: RoutingIndex,
    start: Pose,
    goal: Pose,
    starts: list[_Attach],
    goals: list[_Attach],
    vehicle: Vehicle,
    direct: bool,
) -> _Query:
    """The per-query overlay: start, goal, their attachments and the pieces joining them; the
    straight start-goal segment if ``direct`` (``_prepare_query``)."""
    steps = _Steps(index, vehicle)
    p_start = np.array([start.x_m, start.y_m])
    p_goal = np.array([goal.x_m, goal.y_m])
    _start_steps(steps, p_start, starts)
    _goal_steps(steps, p_start, p_goal, starts, goals)
    _isolated_steps(steps, p_start, p_goal)
    if direct:
        seg, seg_c, t_seg = steps.segment(p_start, p_goal)
        steps.add("S", "G", t_seg, seg, seg_c, DIRECT)
    return steps.query()


def _close(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """``np.allclose(a, b)`` for two points (its tolerances), without its per-call overhead."""
    (ax, ay), (bx, by) = a, b
    return abs(ax - bx) <= 1e-8 + 1e-5 * abs(bx) and abs(ay - by) <= 1e-8 + 1e-5 * abs(by)


def _route(q: _Query, path: list, weights: list[float]) -> Candidate:
    pts, cls = [], []
    corridors: dict[tuple[int, int], float] = {}
    nodes: list[int] = []
    driven = q.index.driven
    end: tuple | None = None  # last point so far
    q.measure(zip(path[:-1], path[1:], strict=True))
    for a, b in zip(path[:-1], path[1:], strict=True):
        whole = driven.get(b) if (a, b) not in q.pieces else None
        if whole is not None:  # a whole skeleton edge (its data stored in the index)
            xy, cl, e, length, first, last = whole
        else:
            xy, cl, e = q.piece(a, b)
            length = q.length(a, b) if e is not None and e != DIRECT else 0.0
            first = last = None
        if e is not None and e != DIRECT:
            corridors[e] = corridors.get(e, 0.0) + length
        head = first if first is not None or not len(xy) else tuple(xy[0].tolist())
        if end is not None and head is not None and _close(end, head):
            xy, cl = xy[1:], cl[1:]
        if len(xy):
            pts.append(xy)
            cls.append(cl)
            end = last if last is not None else tuple(xy[-1].tolist())
        if isinstance(b, tuple) and len(b) == 2 and not isinstance(b[0], str):
            nodes.append(int(b[1]))
    points = np.concatenate(pts)
    clearance = np.concatenate(cls)
    step = points[1:] - points[:-1]
    moves = (step[:, 0] != 0.0) | (step[:, 1] != 0.0)
    if not moves.all():
        keep = np.concatenate(([True], moves))
        points, clearance = points[keep], clearance[keep]
        # a dropped point equals the one before it: the kept points' steps are the moving ones
        step = step[moves]
    return Candidate(
        points=points,
        length_m=float(np.sum(np.hypot(step[:, 0], step[:, 1]))),
        min_clearance_m=float(clearance.min()),
        weight_s=float(sum(weights)),
        clearance_m=clearance,
        nodes=tuple(dict.fromkeys(nodes)),
        corridors=corridors,
    )


def _shared_fraction(a: Candidate, b: Candidate) -> float:
    """Length the two routes drive on the same skeleton edges over the shorter route's length."""
    shared = sum(min(la, b.corridors[e]) for e, la in a.corridors.items() if e in b.corridors)
    return shared / max(min(a.length_m, b.length_m), 1e-9)


def _shape(points: np.ndarray) -> shapely.Geometry:
    # GEOS refuses a one-point LineString; a degenerate route is its point.
    return shapely.LineString(points) if len(points) > 1 else shapely.Point(points[0])


def _separated(a: np.ndarray, b: np.ndarray, apart_m: float, trees: dict | None = None) -> bool:
    """Whether the (discrete, GEOS's) Hausdorff distance of routes a and b (Shapes (K, 2)) exceeds
    ``apart_m``: whether a vertex of one is farther than that from the other polyline.

    GEOS's ``hausdorff_distance`` measures every vertex against every segment (~5 ms for two
    150 m routes). Here the other polyline is sampled every :data:`SEPARATION_STEP_M`: a vertex's
    distance to the samples exceeds its distance to the polyline by at most half a step, so a
    sample distance above ``apart_m`` + half a step proves it and one at most ``apart_m``
    refutes it; GEOS measures only the vertices in between. ``trees``: the samples' k-d trees
    by ``id`` of the route they sample (a query compares each accepted route with many), kept
    while the routes are.
    """
    proof = apart_m + 0.5 * SEPARATION_STEP_M
    for p, q in ((a, b), (b, a)):
        tree = trees.get(id(q)) if trees is not None else None
        if tree is None:
            tree = cKDTree(resample_polyline(q, SEPARATION_STEP_M)[0] if len(q) > 1 else q)
            if trees is not None:
                trees[id(q)] = tree
        # beyond the proof distance only that matters (inf): the search stops there, 5x faster
        # on routes far apart
        d, _ = tree.query(p, distance_upper_bound=proof * (1.0 + 1e-9) + 1e-9)
        if np.any(d > proof):
            return True
        unsure = np.flatnonzero(d > apart_m)
        if len(unsure) and np.any(shapely.distance(_shape(q), shapely.points(p[unsure])) > apart_m):
            return True
    return False


def _prepare_query(graph, territory, start, goal, vehicle, n_attach, direct_keep_m) -> _Query:
    for role, pose in (("start", start), ("goal", goal)):
        if not isinstance(pose, Pose):
            raise QueryError(f"{role} must be a Pose(x_m, y_m, yaw_rad), got {pose!r}", "invalid")
    if not isinstance(n_attach, int) or n_attach < 1:
        raise ValueError(f"n_attach must be a positive integer, got {n_attach!r}")
    if math.hypot(goal.x_m - start.x_m, goal.y_m - start.y_m) < MIN_QUERY_DISTANCE_M:
        raise QueryError(
            f"goal: ({goal.x_m:g}, {goal.y_m:g}) is the start position (closer than "
            f"{1000 * MIN_QUERY_DISTANCE_M:g} mm to it); a path needs two distinct points",
            "start_equals_goal",
        )
    geom = _geometry(territory)
    shapely.prepare(geom)
    poses = np.array([[start.x_m, start.y_m], [goal.x_m, goal.y_m]])
    if not shapely.contains_xy(geom, poses[:, 0], poses[:, 1]).all():  # one of them explains
        _check_pose(territory, geom, start, "start")
        _check_pose(territory, geom, goal, "goal")
    index = _index_for(graph, territory, vehicle)
    part = index.parts_of(poses)
    if part[0] != part[1]:
        raise NoPath(
            "start and goal lie in different, unconnected parts of the useful territory: no "
            "collision-free path joins them for this vehicle and localisation precision"
        )
    clear_m = exact_boundary_distance(geometry_boundary_index(index.geometry), poses)
    # The straight start-goal segment is offered only if it keeps direct_keep_m (or its ends'
    # clearance, if less) from the boundary: it is the whole route, and the spline fitted along
    # it must keep the margin wherever the route does (fit_spline), so a segment grazing a
    # corner mid-way would leave a spline closer than the margin although the skeleton route
    # keeps it.
    (starts, goals), direct = _attachments(index, poses, clear_m, n_attach, direct_keep_m)
    return _build_query(index, start, goal, starts, goals, vehicle, direct)


def find_candidates(
    graph: nx.Graph | RoutingIndex,
    territory: object,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    k: int = 5,
    *,
    n_attach: int = 4,
    max_shared_fraction: float = 0.5,
    penalty: float = 1.0,
    margin_m: float = GRAZE_M,
) -> list[Candidate]:
    """Up to k diverse candidate routes by increasing weight.

    Args:
        graph: the map's :class:`RoutingIndex` (``routing_index``, built once per map: pass it
            to every query), or a skeleton from ``build_skeleton`` (weighted by ``weight_graph``
            for this vehicle, or it is weighted here), for which an index is built per call.
        territory: a ``Territory`` (its ``locate`` / ``nearest_valid`` explain bad poses) or its
            shapely geometry.
        k: how many candidates at most (>= 1).
        n_attach: how many skeleton edges each of start and goal may attach to.
        max_shared_fraction: a route sharing more than this fraction of the shorter route's
            length (on the same skeleton edges) with an accepted candidate is rejected.
        penalty: relative weight increase of the corridors of each found route.
        margin_m: the spline margin (m) the routes are fitted with: the straight start-goal
            segment is offered only if it keeps ``max(margin_m, GRAZE_M)`` (or its ends'
            clearance, if less) from the boundary.

    Raises:
        QueryError: start or goal not in the territory (``.reason``, ``.nearest_valid``).
        NoPath: start and goal are not connected.
    """
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise ValueError(f"margin_m must be a non-negative length, got {margin_m!r}")
    if not (math.isfinite(penalty) and penalty >= 0.0):
        # the compiled search assumes non-negative weights: a cycle of negative ones never ends
        raise ValueError(f"penalty must be a non-negative number, got {penalty!r}")
    direct_keep_m = max(float(margin_m), GRAZE_M)
    q = _prepare_query(graph, territory, start, goal, vehicle, n_attach, direct_keep_m)
    accepted: list[Candidate] = []
    seen: dict[tuple, Candidate] = {}  # holds every route compared (``trees``' keys live)
    trees: dict = {}
    for _ in range(4 * k):
        found = q.shortest()
        if found is None:
            if accepted:
                break
            return [_local_candidate(q, start, goal, vehicle)]
        key = tuple(found)  # state ids: one per state within this query
        if key in seen:  # found again under the penalties: only penalised again
            route = seen[key]
        else:
            route = seen[key] = _route(q, *q.route_of(found))
            # the Hausdorff test is for routes the corridor test cannot tell apart (no edge)
            if all(
                _shared_fraction(route, c) <= max_shared_fraction
                and (
                    bool(route.corridors and c.corridors)
                    or _separated(route.points, c.points, MIN_SEPARATION_M, trees)
                )
                for c in accepted
            ):
                accepted.append(route)
                if len(accepted) >= k:
                    break
        # the straight segment is penalised too
        q.penalise(route.corridors or (DIRECT,), 1.0 + penalty)
    return sorted(accepted, key=lambda c: c.weight_s)


def _local_candidate(q: _Query, start: Pose, goal: Pose, vehicle: Vehicle) -> Candidate:
    """The route when no skeleton route joins the attachments (a pocket the pruned skeleton
    does not reach, a hop along a wall): a path inside the territory part both lie in, timed at
    the top speed (start and goal are in one part, so it exists)."""
    geom = q.index.geometry
    points = shortest_path_inside(geom, np.array([start.x_m, start.y_m]), [goal.x_m, goal.y_m])
    if points is None:
        raise NoPath("start and goal are not connected inside their territory part")
    clearance = exact_boundary_distance(geometry_boundary_index(geom), points)
    length = float(np.sum(np.hypot(*np.diff(points, axis=0).T)))
    return Candidate(
        points=points,
        length_m=length,
        min_clearance_m=float(clearance.min()),
        weight_s=length / max_translation_speed(vehicle),
        clearance_m=clearance,
        nodes=(),
    )


def max_min_clearance(
    graph: nx.Graph | RoutingIndex,
    territory: object,
    start: Pose,
    goal: Pose,
    vehicle: Vehicle,
    *,
    n_attach: int = 4,
) -> Candidate:
    """The route over the skeleton (same attachments) of largest bottleneck clearance.

    The widest path of an undirected graph runs along its maximum spanning tree; routes along
    the medial axis realise the territory's max-min clearance, which tests compare against an
    independent grid search. ``weight_s`` is NaN (this route is not chosen by time).
    """
    q = _prepare_query(graph, territory, start, goal, vehicle, n_attach, GRAZE_M)
    und = nx.Graph()
    steps = [(a, b) for a, lst in q.index.adjacency.items() for b, _, _ in lst]
    steps += list(q.pieces)
    q.measure(q.pieces)
    for a, b in steps:
        pa, pb = _place(a), _place(b)
        if pa == pb:
            continue
        if (a, b) in q.pieces:
            cl = q.piece(a, b)[1]
            width = float(np.min(cl)) if len(cl) else math.inf
        else:
            width = q.index.graph.edges[b]["min_clearance_m"]
        if not und.has_edge(pa, pb) or und.edges[pa, pb]["width"] < width:
            und.add_edge(pa, pb, width=width, step=(a, b))
    if "S" not in und or "G" not in und or not nx.has_path(und, "S", "G"):
        raise NoPath("start and goal are not connected over the skeleton")
    tree = nx.maximum_spanning_tree(und, weight="width")
    places = nx.shortest_path(tree, "S", "G")
    pts, cls = [], []
    for pa, pb in zip(places[:-1], places[1:], strict=True):
        a, b = und.edges[pa, pb]["step"]
        xy, cl, _ = q.piece(a, b)
        if _place(a) != pa:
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


def _place(state):
    """The place a query state stands for: a skeleton node, an attachment point, S or G."""
    if isinstance(state, tuple) and len(state) == 2 and not isinstance(state[0], str):
        return ("node", state[1])
    if isinstance(state, tuple) and state[0] == "goal":
        return ("goal", state[1])
    return state
