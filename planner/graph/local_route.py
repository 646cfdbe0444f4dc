"""The shortest path between two points of one territory part, for when the skeleton has none.

The skeleton's routes join start and goal through attachments (segments to visible skeleton
points that keep a little clearance); in a pocket the pruned skeleton does not reach, or for a
short hop along a wall, there may be none although both points lie in one connected part of the
territory. A connected part of a closed polygon always holds the Euclidean shortest path, and it
bends only at the polygon's vertices: the visibility graph of the two points and the vertices
(edges = segments covered by the territory, a closed set) contains it. It is searched over the
vertices near the two points first, widening until a path is found, so a short hop costs little
on a large map.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

#: Vertices considered per round at most (nearest to the hop's midpoint): pairs grow squared.
MAX_VERTICES = 400
#: Nearest vertices each vertex is tried against in the widest search.
NEIGHBOURS = 48


def _search(part, nodes: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray | None:
    """Shortest path nodes[0] → nodes[1] over the pairs (i, j) whose segment ``part`` covers."""
    ok = shapely.covers(part, shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1)))
    i, j = i[ok], j[ok]
    n = len(nodes)
    graph = coo_matrix((np.hypot(*(nodes[i] - nodes[j]).T), (i, j)), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    path = [1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    return nodes[path[::-1]]


def shortest_path_inside(geom, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """A polyline from ``start`` to ``goal`` covered by ``geom`` (a closed set): the straight
    segment if covered, else the shortest path over the nearest vertices that holds one.

    Args:
        geom: shapely (Multi)Polygon, prepared or not.
        start, goal: points, Shape (2,), m, both covered by ``geom``.

    Returns:
        the polyline start → goal, Shape (K, 2), m (K = 2 when the straight segment is covered);
        None when they are not connected inside ``geom`` (different parts).
    """
    a, b = np.asarray(start, float), np.asarray(goal, float)
    if shapely.covers(geom, shapely.LineString([a, b])):
        return np.stack([a, b])
    hit = [p for p in shapely.get_parts(geom) if shapely.covers(p, shapely.Point(*a))]
    if not hit or not shapely.covers(hit[0], shapely.Point(*b)):
        return None
    part = hit[0]
    shapely.prepare(part)
    vertices = np.unique(shapely.get_coordinates(shapely.get_rings(part)), axis=0)
    middle = 0.5 * (a + b)
    order = np.argsort(np.hypot(*(vertices - middle).T), kind="stable")
    count = min(len(vertices), 32)
    while True:
        # the nearest vertices may not hold the path (it can detour far): widen until it is found
        nodes = np.vstack([a, b, vertices[order[:count]]])
        path = _search(part, nodes, *np.triu_indices(len(nodes), k=1))
        if path is not None or count >= len(vertices) or count >= MAX_VERTICES:
            break
        count = min(4 * count, len(vertices), MAX_VERTICES)
    return path if path is not None else _sparse_visibility_path(part, a, b)


def _sparse_visibility_path(part, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """For a detour past :data:`MAX_VERTICES` vertices: every vertex, joined to its rings'
    neighbours (so the boundary itself is always a way) and to its nearest few dozen vertices."""
    rings = shapely.get_rings(part)
    coords, ring_id = shapely.get_coordinates(rings, return_index=True)
    nodes = np.vstack([a, b, coords])
    ring_i = np.flatnonzero(ring_id[1:] == ring_id[:-1]) + 2
    k = min(len(nodes), NEIGHBOURS)
    _, nbr = cKDTree(nodes).query(nodes, k=k)
    i = np.r_[np.repeat(np.arange(len(nodes)), k), ring_i]
    j = np.r_[np.asarray(nbr).ravel(), ring_i + 1]
    keep = i != j
    return _search(part, nodes, i[keep], j[keep])
