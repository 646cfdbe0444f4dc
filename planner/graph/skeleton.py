"""Medial-axis skeleton of the useful territory as a plain networkx graph (DESIGN §4.3).

The medial axis is taken from the Voronoi diagram of the densified territory boundary: ridges
between boundary samples that are *not* neighbours along the same ring, with both ends inside the
territory, approximate the medial axis to within ~spacing²/(8·clearance). Routes along it keep the
largest possible distance to the E-zone (max-min clearance), which is why the planner uses it.

Graph layout (documented attributes, algorithms are plain functions over it):

- node attributes: ``pos`` (x_m, y_m), ``clearance_m`` (distance to the territory boundary),
  ``kind``: ``"junction"`` (degree >= 3), ``"end"`` (degree <= 1) or ``"via"`` (a degree-2 node
  kept only to split a loop or a parallel corridor, because ``networkx.Graph`` holds one edge per
  node pair);
- edge attributes: ``polyline`` (Shape (K, 2), m) running from node ``min(u, v)`` to node
  ``max(u, v)``, ``clearance_m`` (Shape (K,), m), ``length_m``, ``min_clearance_m``.

Use :func:`edge_polyline` to get an edge's polyline oriented from a chosen end.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable

import networkx as nx
import numpy as np
import shapely
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import Delaunay

from planner.space.clearance import (
    BoundaryIndex,
    boundary_index,
    boundary_segments,
    exact_boundary_distance,
)

Geometry = shapely.Polygon | shapely.MultiPolygon

#: Boundary samples are never more than this many (the spacing grows instead), so a huge map
#: costs bounded time; the skeleton's error grows with the spacing squared over the clearance.
MAX_BOUNDARY_SAMPLES = 120_000
#: Boundary samples are moved by up to this (m) for the triangulation only.
_SHAKE_M = 1e-8
#: Circumcentres closer than this (m) are one Voronoi vertex (cocircular boundary samples).
_SAME_CENTRE_M = 1e-9


#: A spur runs towards the boundary: its free end is closer to it than its junction. (With 0.5,
#: the staircase outlines of grid maps keep dozens of short bumps: Nav2 94 nodes instead of 20.)
#: A short dead-end arm is pruned too; points in it still see the rest of the skeleton.
SPUR_END_RATIO = 1.0


class SkeletonError(ValueError):
    """The territory cannot be skeletonised (empty, invalid, not a polygon)."""


def _validated(territory_geometry: object) -> Geometry:
    if not isinstance(territory_geometry, shapely.Polygon | shapely.MultiPolygon):
        raise SkeletonError(
            "territory geometry must be a shapely Polygon or MultiPolygon (metres, map frame), "
            f"got {type(territory_geometry).__name__}"
        )
    if territory_geometry.is_empty or territory_geometry.area <= 0.0:
        raise SkeletonError("territory is empty: no place where the vehicle's centre may be")
    if not territory_geometry.is_valid:
        raise SkeletonError(
            f"territory geometry is invalid ({shapely.is_valid_reason(territory_geometry)}); "
            "repair it, e.g. with shapely.make_valid"
        )
    if not np.all(np.isfinite(shapely.get_coordinates(territory_geometry))):
        raise SkeletonError("territory geometry has non-finite coordinates")
    return territory_geometry


def _boundary_samples(
    geom: Geometry, spacing_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Densified boundary points without the closing duplicates.

    Returns:
        points Shape (N, 2); ring id per point Shape (N,); index of the point along its ring
        Shape (N,) (so neighbours along a ring can be recognised, cyclically).
    """
    rings = shapely.get_rings(shapely.get_parts(geom))
    rings = shapely.segmentize(rings, spacing_m)
    coords, ring_id = shapely.get_coordinates(rings, return_index=True)
    # every ring repeats its first point last: drop it
    last = np.r_[ring_id[1:] != ring_id[:-1], True]
    coords, ring_id = coords[~last], ring_id[~last]
    starts = np.r_[0, np.flatnonzero(ring_id[1:] != ring_id[:-1]) + 1]
    ring_start = np.repeat(starts, np.diff(np.r_[starts, len(ring_id)]))
    return coords, ring_id, np.arange(len(ring_id)) - ring_start


def boundary_distance(
    geom: Geometry, points: np.ndarray, tree: shapely.STRtree | None = None
) -> np.ndarray:
    """Exact distance (m) from each point to the territory boundary. Shape (N,) for (N, 2).

    ``tree``: a :func:`boundary_tree` of ``geom``, to reuse across calls.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    tree = tree if tree is not None else boundary_tree(geom)
    _, dist = tree.query_nearest(shapely.points(pts), return_distance=True, all_matches=False)
    return np.asarray(dist, dtype=float)


def boundary_tree(geom: Geometry) -> shapely.STRtree:
    """Spatial index of the boundary's segments, for :func:`boundary_distance`."""
    return shapely.STRtree(boundary_segments(geom))


def _chains(n_vertices: int, edges: np.ndarray) -> list[list[int]]:
    """Split a graph of Voronoi vertices into maximal chains between non-degree-2 vertices.

    Args:
        edges: Shape (E, 2) vertex ids.

    Returns:
        vertex-id lists; each starts and ends at a key vertex (degree != 2), or is a closed cycle
        of degree-2 vertices starting and ending at the same vertex.
    """
    deg = np.bincount(edges.ravel(), minlength=n_vertices)
    order = np.argsort(np.r_[edges[:, 0], edges[:, 1]], kind="stable")
    nbr = np.r_[edges[:, 1], edges[:, 0]][order]
    eid = np.r_[np.arange(len(edges)), np.arange(len(edges))][order]
    ptr = np.r_[0, np.cumsum(deg)]
    nbr_l, eid_l, ptr_l, deg_l = nbr.tolist(), eid.tolist(), ptr.tolist(), deg.tolist()
    used = bytearray(len(edges))
    chains: list[list[int]] = []

    def walk(start: int, first: int) -> list[int]:
        chain = [start]
        j = first
        while True:
            used[eid_l[j]] = 1
            v = nbr_l[j]
            chain.append(v)
            if deg_l[v] != 2 or v == start:
                return chain
            a, b = ptr_l[v], ptr_l[v] + 1
            j = b if used[eid_l[a]] else a
            if used[eid_l[j]]:
                return chain

    for v in np.flatnonzero(deg != 2).tolist():
        for j in range(ptr_l[v], ptr_l[v + 1]):
            if not used[eid_l[j]]:
                chains.append(walk(v, j))
    for e in range(len(edges)):  # what is left are cycles of degree-2 vertices
        if not used[e]:
            v = int(edges[e, 0])
            j = ptr_l[v] if eid_l[ptr_l[v]] == e else ptr_l[v] + 1
            chains.append(walk(v, j))
    return chains


def _collapse_tiny(chains: list[list[int]], vx: np.ndarray, min_length_m: float) -> list[list[int]]:
    """Merge the key vertices joined by chains shorter than ``min_length_m`` into one.

    Cocircular boundary samples (the centre of a square room, a symmetric crossing) give a
    cluster of Voronoi vertices joined by vanishing ridges; they stand for one junction.
    """
    parent: dict[int, int] = {}

    def find(v: int) -> int:
        while parent.get(v, v) != v:
            v = parent[v]
        return v

    # a chain is at least as long as the chord between its ends: only short chords need a length
    first = np.array([c[0] for c in chains], dtype=np.int64)
    last = np.array([c[-1] for c in chains], dtype=np.int64)
    chord = np.hypot(*(vx[last] - vx[first]).T) if len(chains) else np.zeros(0)
    may_be_tiny = (chord <= min_length_m * (1.0 + 1e-9)).tolist()
    keep = []
    for c, short in zip(chains, may_be_tiny, strict=True):
        if short and c[0] != c[-1] and _polyline_length(vx[c]) < min_length_m:
            a, b = find(c[0]), find(c[-1])
            if a != b:
                parent[max(a, b)] = min(a, b)
        else:
            keep.append(c)
    if not parent:
        return chains
    out = []
    for c in keep:
        c = [find(c[0]), *c[1:-1], find(c[-1])]
        if c[0] == c[-1] and _polyline_length(vx[c]) < min_length_m:
            continue
        out.append(c)
    return out


def _polyline_length(xy: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0


def _prune_and_merge(
    chains: list[list[int]], vx: np.ndarray, clearance: np.ndarray, spur_length_ratio: float
) -> tuple[list[list[int]], set[int]]:
    """Remove spurs that only run into corners, then merge chains through degree-2 key vertices.

    A spur is an end chain (one end of degree 1) no longer than ``spur_length_ratio`` times the
    clearance at its junction whose free end is closer to the boundary than ``SPUR_END_RATIO``
    times the junction's clearance: the medial
    axis branch a convex corner produces (length d/sin(α/2) for a corner of angle α and
    junction clearance d, so ratio 2 removes corners of 60° and wider). When every chain at a
    junction is such a spur (a square room), the junction alone is kept.

    Returns:
        the chains and the set of isolated key vertices to keep as nodes.
    """
    alive = dict(enumerate(chains))
    isolated: set[int] = set()
    # every segment's length at once; a chain's length sums its slice as _polyline_length does
    sizes = np.array([len(c) for c in chains], dtype=np.int64)
    flat = np.concatenate(chains) if chains else np.zeros(0, dtype=np.int64)
    seg = np.hypot(*np.diff(vx[flat], axis=0).T) if len(flat) > 1 else np.zeros(0)
    offsets = (np.cumsum(sizes) - sizes).tolist()
    lengths: dict[int, float] = {}
    for _ in range(50):
        deg: dict[int, int] = {}
        for c in alive.values():
            deg[c[0]] = deg.get(c[0], 0) + 1
            deg[c[-1]] = deg.get(c[-1], 0) + 1
        spurs_at: dict[int, list[int]] = {}
        for cid, c in alive.items():
            if c[0] == c[-1]:
                continue
            for end, junction in ((c[0], c[-1]), (c[-1], c[0])):
                if deg[end] == 1 and deg[junction] >= 2:
                    if cid not in lengths:
                        o = offsets[cid]
                        lengths[cid] = float(np.sum(seg[o : o + len(c) - 1]))
                    if (
                        lengths[cid] <= spur_length_ratio * clearance[junction]
                        and clearance[end] < SPUR_END_RATIO * clearance[junction]
                    ):
                        spurs_at.setdefault(junction, []).append(cid)
                    break
        removed = False
        for junction, cids in spurs_at.items():
            live = [c for c in cids if c in alive]
            if not live:
                continue
            if len(live) >= deg[junction]:
                isolated.add(junction)
            for cid in live:
                del alive[cid]
                removed = True
        if not removed:
            break
    # the junction of a removed spur may be left with two chains: join them
    alive = _merge_through_degree_two(alive)
    kept_ends = {c[0] for c in alive.values()} | {c[-1] for c in alive.values()}
    return list(alive.values()), isolated - kept_ends


def _merge_through_degree_two(alive: dict[int, list[int]]) -> dict[int, list[int]]:
    """Join chains pairwise at every vertex where exactly two distinct chains meet.

    The merge order fixes the orientation of the joined chains, the start of a closed one and
    the order of the result, so it is that of a rescan after each join: the vertex met first
    when walking the chains in order (a chain's first vertex before its last) goes next, the
    chain met first comes first in the join, and the joined chain goes to the end. A heap keyed
    by each vertex's first appearance gives that order without rescanning.

    Args:
        alive: chains (vertex-id lists) by id, in order; not modified.

    Returns:
        the joined chains by new ids, in order.
    """
    out = dict(alive)
    seq = {cid: i for i, cid in enumerate(out)}
    next_id = max(out, default=-1) + 1
    at: dict[int, list[int]] = {}
    for cid, c in out.items():
        at.setdefault(c[0], []).append(cid)
        at.setdefault(c[-1], []).append(cid)

    def first_seen(v: int) -> tuple[int, int]:
        return min((seq[cid], 0 if out[cid][0] == v else 1) for cid in at[v])

    def joinable(v: int) -> bool:
        cids = at.get(v, ())
        return len(cids) == 2 and cids[0] != cids[1]

    heap = [(first_seen(v), v) for v in at if joinable(v)]
    heapq.heapify(heap)
    while heap:
        key, v = heapq.heappop(heap)
        if not joinable(v) or first_seen(v) != key:
            continue  # stale: v was joined, closed into a loop, or moved with a joined chain
        ca, cb = sorted(at.pop(v), key=seq.__getitem__)
        a, b = out.pop(ca), out.pop(cb)
        a = a if a[-1] == v else a[::-1]
        b = b if b[0] == v else b[::-1]
        joined = a + b[1:]
        cid = next_id
        next_id += 1
        out[cid] = joined
        seq[cid] = len(seq)
        for end, old in ((joined[0], ca), (joined[-1], cb)):
            cids = at[end]
            cids[cids.index(old)] = cid
        for end in {joined[0], joined[-1]}:
            if joinable(end):
                heapq.heappush(heap, (first_seen(end), end))
    return out


def build_skeleton(
    territory_geometry: Geometry,
    *,
    sample_spacing_m: float = 0.2,
    spur_length_ratio: float = 2.0,
) -> nx.Graph:
    """Medial-axis skeleton of the territory with clearance along it.

    Args:
        territory_geometry: where the vehicle's mass centre may be (m, map frame).
        sample_spacing_m: boundary densification step (m); grows automatically so that at most
            ``MAX_BOUNDARY_SAMPLES`` samples are used.
        spur_length_ratio: an end branch at most this many junction clearances long that runs
            towards the boundary is a corner spur and is pruned.

    Returns:
        an undirected ``networkx.Graph`` with the attributes described in the module docstring;
        ``graph.graph`` holds ``sample_spacing_m`` and ``bounds`` (minx, miny, maxx, maxy).

    Raises:
        SkeletonError: the geometry is not a valid, non-empty polygon.
    """
    geom = _validated(territory_geometry)
    if not (math.isfinite(sample_spacing_m) and sample_spacing_m > 0.0):
        raise SkeletonError(f"sample_spacing_m must be a positive length, got {sample_spacing_m!r}")
    perimeter = float(shapely.length(shapely.get_rings(shapely.get_parts(geom))).sum())
    spacing = max(sample_spacing_m, perimeter / MAX_BOUNDARY_SAMPLES)
    points, ring_id, ring_pos = _boundary_samples(geom, spacing)
    vertices, ridges = _medial_ridges(geom, points, ring_id, ring_pos, spacing)
    graph = nx.Graph(sample_spacing_m=spacing, bounds=tuple(float(b) for b in geom.bounds))
    if len(ridges) == 0:
        return _single_point_skeleton(graph, geom)
    vids, local = _used_ids(ridges, len(vertices))
    vx = vertices[vids]
    # the boundary samples lie on the segments, so they bound every clearance from above; the
    # compiled grid answers the tens of thousands of polyline points ~10x faster than the tree
    index = boundary_index(boundary_tree(geom), points, grid=True)
    chains, isolated, clearance = _pruned_chains(vx, local, index, spacing, spur_length_ratio)
    dense, dense_clear = _edge_polylines(chains, vx, geom, index, spacing)
    _assemble(graph, chains, dense, dense_clear, isolated, vx, clearance)
    return graph


def _voronoi_ridges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The finite ridges of the Voronoi diagram of ``points`` (Shape (N, 2), m), from qhull's
    Delaunay triangulation (cheaper than its Voronoi output, which builds Python lists).

    A ridge joins the circumcentres of the two triangles sharing a Delaunay edge; triangles of
    cocircular points share one centre, so centres closer than ``_SAME_CENTRE_M`` are merged
    into one vertex, as qhull's Voronoi merges them.

    Returns:
        vertices Shape (T, 2), m (some unused); ridges as vertex-id pairs Shape (E, 2); the two
        points each ridge separates, Shape (E, 2).
    """
    # qhull spends ~40 % of its time resolving cocircular samples (a rectangle's walls);
    # triangulating points moved by ±_SHAKE_M (a fixed seed: deterministic) avoids that, and
    # the centres below come from the unmoved points. Exact duplicates (parts touching at a
    # point) are triangulated once, as qhull's Voronoi keeps the first of them.
    order = np.lexsort((points[:, 1], points[:, 0]))
    dup = np.zeros(len(points), dtype=bool)
    dup[order[1:]] = np.all(points[order[1:]] == points[order[:-1]], axis=1)
    dup[order[1:]] &= order[1:] > order[:-1]
    kept = np.flatnonzero(~dup) if np.any(dup) else np.arange(len(points))
    shake = np.random.default_rng(0).uniform(-_SHAKE_M, _SHAKE_M, (len(kept), 2))
    tri = Delaunay(points[kept] + shake, qhull_options="Qbb Qc Qz Q12 Q3 Q5")
    simplex, neighbour = kept[tri.simplices], tri.neighbors
    a = points[simplex[:, 0]]
    b, c = points[simplex[:, 1]] - a, points[simplex[:, 2]] - a
    d = 2.0 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    bb, cc = (b * b).sum(axis=1), (c * c).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = a + np.column_stack(
            [(c[:, 1] * bb - b[:, 1] * cc) / d, (b[:, 0] * cc - c[:, 0] * bb) / d]
        )
    centre[~np.isfinite(centre).all(axis=1)] = np.nan  # flat triangles: never inside
    # every interior Delaunay edge once, from its lower-numbered triangle
    t, k = np.nonzero(neighbour > np.arange(len(simplex))[:, None])
    n = neighbour[t, k]
    ridge_points = np.column_stack([simplex[t, (k + 1) % 3], simplex[t, (k + 2) % 3]])
    tiny = np.hypot(*(centre[t] - centre[n]).T) <= _SAME_CENTRE_M
    if np.any(tiny):
        links = sparse.coo_matrix(
            (np.ones(int(tiny.sum())), (t[tiny], n[tiny])), shape=(len(simplex),) * 2
        )
        _, label = csgraph.connected_components(links, directed=False)
        _, first = np.unique(label, return_index=True)
        rep = first[label]  # the lowest-numbered triangle of each merged group
        t, n, ridge_points = rep[t[~tiny]], rep[n[~tiny]], ridge_points[~tiny]
    return centre, np.column_stack([t, n]), ridge_points


def _used_ids(ids: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(ids, return_inverse=True)`` for ids in 0..n-1, by a table instead of a hash
    (5x faster on the 10⁵ ridge ends of a large map). Shapes (K,) and ids.shape."""
    used = np.zeros(n, dtype=bool)
    used[ids] = True
    unique = np.flatnonzero(used)
    renumber = np.zeros(n, dtype=np.int64)
    renumber[unique] = np.arange(len(unique))
    return unique, renumber[ids]


def _medial_ridges(
    geom: Geometry,
    points: np.ndarray,
    ring_id: np.ndarray,
    ring_pos: np.ndarray,
    spacing_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The Voronoi ridges of the boundary samples that lie on the medial axis.

    Args:
        points, ring_id, ring_pos: :func:`_boundary_samples` of ``geom`` at ``spacing_m``.

    Returns:
        the Voronoi vertices, Shape (V, 2), m, and the kept ridges as vertex-id pairs, Shape (E, 2).
    """
    vertices, rv, rp = _voronoi_ridges(points)
    # neighbours along the same ring generate the ridges that cross the boundary
    ring_len = np.bincount(ring_id)[ring_id]
    same_ring = ring_id[rp[:, 0]] == ring_id[rp[:, 1]]
    gap = np.abs(ring_pos[rp[:, 0]] - ring_pos[rp[:, 1]])
    gap = np.minimum(gap, ring_len[rp[:, 0]] - gap)
    keep = ~(same_ring & (gap <= 1))
    rv, rp = rv[keep], rp[keep]
    # preparing caches a spatial index inside the geometry; it does not change it
    shapely.prepare(geom)
    used_vertices = _used_ids(rv, len(vertices))[0]
    inside = np.zeros(len(vertices), dtype=bool)
    inside[used_vertices] = shapely.contains_xy(
        geom, vertices[used_vertices, 0], vertices[used_vertices, 1]
    )
    ok = inside[rv[:, 0]] & inside[rv[:, 1]]
    rv, rp = rv[ok], rp[ok]
    # a ridge with both ends inside can still cut a corner of the boundary where two rings
    # almost touch; those are short and near the boundary, so only they are tested
    voronoi_clear = np.hypot(*(vertices[rv[:, 0]] - points[rp[:, 0]]).T)
    suspect = voronoi_clear < 2.0 * spacing_m
    if np.any(suspect):
        seg = shapely.linestrings(np.stack([vertices[rv[suspect, 0]], vertices[rv[suspect, 1]]], 1))
        bad = np.zeros(len(rv), dtype=bool)
        bad[np.flatnonzero(suspect)] = ~shapely.covers(geom, seg)
        rv = rv[~bad]
    return vertices, rv


def _pruned_chains(
    vx: np.ndarray,
    edges: np.ndarray,
    index: BoundaryIndex,
    spacing_m: float,
    spur_length_ratio: float,
) -> tuple[list[list[int]], set[int], np.ndarray]:
    """The medial ridges (vertex-id pairs ``edges``, Shape (E, 2), into ``vx``, Shape (V, 2))
    as chains between the future nodes, tiny ones collapsed and corner spurs pruned.

    Returns:
        the chains, the isolated vertices kept as nodes, and the clearance (m) of every chain
        end (NaN elsewhere; the rest get theirs on the densified polylines). Shape (V,).
    """
    chains = _collapse_tiny(_chains(len(vx), edges), vx, 0.5 * spacing_m)
    ends = np.unique(np.array([v for c in chains for v in (c[0], c[-1])], dtype=np.int64))
    clearance = np.full(len(vx), np.nan)
    clearance[ends] = exact_boundary_distance(index, vx[ends])
    chains, isolated = _prune_and_merge(chains, vx, clearance, spur_length_ratio)
    return chains, isolated, clearance


def _edge_polylines(
    chains: list[list[int]],
    vx: np.ndarray,
    geom: Geometry,
    index: BoundaryIndex,
    spacing_m: float,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each chain's polyline (Shape (K_i, 2), m) densified to ``spacing_m``, and the exact
    clearance (m) at its points (Shape (K_i,))."""
    # where the passage is narrower than the sampling, Voronoi vertices alternate across the
    # axis by ±spacing²/(16·clearance); the midpoints of consecutive ridges lie on it
    polylines = _unzigzag([vx[c] for c in chains], geom)
    # a single Voronoi ridge can be long (the bisector of two facing corners) and its clearance
    # is smallest inside it, not at its ends: densify so the bottleneck is sampled
    dense = _densify_all(polylines, spacing_m)
    flat = np.concatenate(dense) if dense else np.zeros((0, 2))
    clear = exact_boundary_distance(index, flat)
    return dense, np.split(clear, np.cumsum([len(d) for d in dense])[:-1])


def _single_point_skeleton(graph: nx.Graph, geom: Geometry) -> nx.Graph:
    """A territory too small for a Voronoi ridge: its pole of inaccessibility stands for it."""
    for part in shapely.get_parts(geom):
        centre = shapely.maximum_inscribed_circle(part, 0.01 * math.sqrt(part.area))
        c = np.asarray(shapely.get_coordinates(centre)[0])
        graph.add_node(
            graph.number_of_nodes(),
            pos=(float(c[0]), float(c[1])),
            clearance_m=float(boundary_distance(geom, c[None])[0]),
            kind="end",
        )
    return graph


def _unzigzag(polylines: list[np.ndarray], geom: Geometry) -> list[np.ndarray]:
    """Replace interior vertices by the midpoints of consecutive segments (ends kept).

    A polyline whose smoothed version would leave the territory (a corner cut near the
    boundary) keeps its original vertices.
    """
    out = []
    for xy in polylines:
        if len(xy) < 4:
            out.append(xy)
            continue
        out.append(np.vstack([xy[:1], 0.5 * (xy[1:-2] + xy[2:-1]), xy[-1:]]))
    if out:
        ok = shapely.covers(geom, np.array([shapely.LineString(p) for p in out]))
        out = [p if good else q for p, q, good in zip(out, polylines, ok, strict=True)]
    return out


def _densify(xy: np.ndarray, step_m: float) -> np.ndarray:
    """The polyline with points inserted so no segment is longer than ``step_m``. Shape (M, 2)."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    n = np.maximum(np.ceil(seg / step_m).astype(int), 1)
    if np.all(n == 1):
        return xy
    t = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(seg)), n)
    out = xy[i] + t[:, None] * (xy[i + 1] - xy[i])
    return np.vstack([out, xy[-1:]])


def _densify_all(polylines: list[np.ndarray], step_m: float) -> list[np.ndarray]:
    """:func:`_densify` of every polyline, in one vectorised pass. Shapes (K_i, 2) -> (M_i, 2)."""
    if not polylines:
        return []
    sizes = np.array([len(xy) for xy in polylines])
    xy = np.concatenate(polylines)
    # segment j joins xy[j] and xy[j + 1]; the pairs straddling two polylines are dropped
    last = np.cumsum(sizes) - 1
    real = np.ones(len(xy) - 1, dtype=bool)
    real[last[:-1]] = False
    start = np.flatnonzero(real)
    seg = np.hypot(*(xy[start + 1] - xy[start]).T)
    n = np.maximum(np.ceil(seg / step_m).astype(int), 1)
    # fraction j/k of the way along a segment cut in k pieces, j = 0..k-1
    first = np.cumsum(n) - n
    t = (np.arange(int(n.sum())) - np.repeat(first, n)) / np.repeat(n, n)
    i = np.repeat(start, n)
    pts = xy[i] + t[:, None] * (xy[i + 1] - xy[i])
    # each polyline: its pieces' points, then its own last vertex
    segs_per = sizes - 1
    cum = np.r_[0, np.cumsum(n)]
    seg_bounds = np.r_[0, np.cumsum(segs_per)]
    pts_per = cum[seg_bounds[1:]] - cum[seg_bounds[:-1]]
    out, p0 = [], 0
    for xy_i, k, m in zip(polylines, segs_per.tolist(), pts_per.tolist(), strict=True):
        if k == 0:
            out.append(xy_i)
            continue
        out.append(np.vstack([pts[p0 : p0 + m], xy_i[-1:]]))
        p0 += m
    return out


def _assemble(
    graph: nx.Graph,
    chains: list[list[int]],
    dense: list[np.ndarray],
    dense_clear: list[np.ndarray],
    isolated: Iterable[int],
    vx: np.ndarray,
    clearance: np.ndarray,
) -> None:
    """Add nodes and edges; chains' ends are Voronoi vertices, their polylines the dense ones."""
    node_of: dict[object, int] = {}

    def node(key: object, xy: np.ndarray, c: float, kind: str = "end") -> int:
        if key not in node_of:
            node_of[key] = len(node_of)
            graph.add_node(
                node_of[key], pos=(float(xy[0]), float(xy[1])), clearance_m=float(c), kind=kind
            )
        return node_of[key]

    def add_edge(u: int, w: int, xy: np.ndarray, c: np.ndarray, key: object) -> None:
        if len(xy) < 2:
            return
        if u == w or graph.has_edge(u, w):
            # one edge per node pair: split loops in three and parallel corridors in two
            pieces = 3 if u == w else 2
            if len(xy) < pieces + 1:
                return  # a degenerate loop of a couple of points carries no corridor
            cuts = [round(i * (len(xy) - 1) / pieces) for i in range(pieces + 1)]
            ids = [u] + [node((key, j), xy[j], c[j], "via") for j in cuts[1:-1]] + [w]
            for n, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
                add_edge(ids[n], ids[n + 1], xy[a : b + 1], c[a : b + 1], (key, n))
            return
        if u > w:
            u, w, xy, c = w, u, xy[::-1], c[::-1]
        graph.add_edge(
            u,
            w,
            polyline=xy,
            clearance_m=c,
            length_m=_polyline_length(xy),
            min_clearance_m=float(c.min()),
        )

    order = sorted(range(len(chains)), key=lambda i: len(dense[i]), reverse=True)
    for i in order:
        chain, xy, c = chains[i], dense[i], dense_clear[i]
        u = node(chain[0], vx[chain[0]], clearance[chain[0]])
        w = node(chain[-1], vx[chain[-1]], clearance[chain[-1]])
        add_edge(u, w, xy, c, ("chain", i))
    for v in isolated:
        node(v, vx[v], clearance[v])
    for n, deg in graph.degree():
        if graph.nodes[n]["kind"] != "via":
            graph.nodes[n]["kind"] = "junction" if deg >= 3 else ("via" if deg == 2 else "end")


def edge_polyline(graph: nx.Graph, u: int, v: int, attr: str = "polyline") -> np.ndarray:
    """An edge attribute array (``polyline`` or ``clearance_m``) oriented from ``u`` to ``v``."""
    arr = graph.edges[u, v][attr]
    return arr if u < v else arr[::-1]


# serialisation lives in its own module; re-exported here under the contract's names
from planner.graph.graph_io import graph_from_json, graph_to_geojson, graph_to_json  # noqa: E402

__all__ = [
    "SkeletonError",
    "boundary_distance",
    "boundary_tree",
    "build_skeleton",
    "edge_polyline",
    "graph_from_json",
    "graph_to_geojson",
    "graph_to_json",
]
