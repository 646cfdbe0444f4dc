"""Compiled screen for many marker sight lines: GEOS decides only the near-contact ones.

A sight line from a point p to a marker q is clear when it lies inside the map boundary and does
not meet an obstacle (shrunk by the graze tolerance). The σ grid asks this for every (grid node,
marker in range) pair, millions on a large map, and one GEOS predicate per pair was most of the
territory's time. Here each pair is tested in numba against the boundary and obstacle edges near
its marker (those within its range box, ``ezone._SightBlockers.near``; for a compact group of
points, those meeting the box of the group and the marker, ``edges_in_boxes``: fewer, and still
every edge the line's own box meets), with margins that make every verdict certain:

- a proper crossing of any edge (all four orientations of the two segments nonzero beyond their
  rounding bound) means the line leaves the boundary or enters an obstacle: not clear;
- if no edge comes within ``EPS_M`` of the line, the whole line is on p's side of every edge:
  clear exactly when p itself is inside the boundary and outside every obstacle;
- an end lying exactly on an axis-parallel boundary edge (away from its ends; a marker on a
  wall, a grid node on the map's edge) while the other end is strictly off that edge's line
  touches the boundary there only, which changes nothing for a closed region;
- anything else (a line grazing a corner, collinear with a face, ...) is left to GEOS.

So the verdicts are GEOS's own, only reached without asking GEOS for most pairs.
"""

from __future__ import annotations

import numpy as np
import shapely
from numba import njit

from dynamics.jit import INLINED, INNER, KERNEL
from planner.kernels import larger, smaller

#: Distances (m) at or below this count as a contact and go to GEOS. Below the graze tolerance
#: (1e-7 m) so a marker on an obstacle face is not a contact with the shrunk face; far above
#: the rounding of coordinates of a few km.
EPS_M = 1e-8
#: Relative rounding bound of an orientation determinant (a generous multiple of 2^-52).
_ORIENT_REL = 1e-12
#: A marker closer than this (m) to a boundary edge's end is at a corner: GEOS decides.
_CORNER_M = 1e-6

CLEAR, BLOCKED, UNSURE = 1, 0, 2


@njit(**INLINED)
def _orient(ax, ay, bx, by, cx, cy):
    """(b - a) × (c - a) and its rounding bound."""
    ux, uy, vx, vy = bx - ax, by - ay, cx - ax, cy - ay
    return ux * vy - uy * vx, _ORIENT_REL * (abs(ux * vy) + abs(uy * vx)) + 1e-300


@njit(**INLINED)
def _point_segment(px, py, ax, ay, bx, by):
    """Distance from p to segment ab and the projection parameter of p on ab."""
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    t = 0.0 if len2 == 0.0 else ((px - ax) * dx + (py - ay) * dy) / len2
    tc = smaller(larger(t, 0.0), 1.0)
    ex, ey = px - (ax + tc * dx), py - (ay + tc * dy)
    return np.sqrt(ex * ex + ey * ey), t


@njit(**INLINED)
def _on_axis_edge(x, y, ax, ay, bx, by, t):
    """x, y exactly on an axis-parallel edge (exact arithmetic), away from its ends."""
    on_line = (ax == bx and x == ax) or (ay == by and y == ay)
    dx, dy = bx - ax, by - ay
    # dx * dx, not dx**2: the same bits without numba's integer power (a function of its own)
    length = np.sqrt(dx * dx + dy * dy)
    return on_line and smaller(t, 1.0 - t) * length > _CORNER_M


@njit(**INNER)
def _verdict(px, py, qx, qy, ax, ay, bx, by, boundary):
    """CLEAR (no contact), BLOCKED (certain proper crossing) or UNSURE for one line and edge."""
    if larger(ax, bx) < smaller(px, qx) - EPS_M or smaller(ax, bx) > larger(px, qx) + EPS_M:
        return CLEAR
    if larger(ay, by) < smaller(py, qy) - EPS_M or smaller(ay, by) > larger(py, qy) + EPS_M:
        return CLEAR
    o1, e1 = _orient(px, py, qx, qy, ax, ay)
    o2, e2 = _orient(px, py, qx, qy, bx, by)
    o3, e3 = _orient(ax, ay, bx, by, px, py)
    o4, e4 = _orient(ax, ay, bx, by, qx, qy)
    certain = abs(o1) > e1 and abs(o2) > e2 and abs(o3) > e3 and abs(o4) > e4
    if certain and (o1 > 0) != (o2 > 0) and (o3 > 0) != (o4 > 0):
        return BLOCKED
    d_p, t_p = _point_segment(px, py, ax, ay, bx, by)
    d_q, t_q = _point_segment(qx, qy, ax, ay, bx, by)
    d_a, _ = _point_segment(ax, ay, px, py, qx, qy)
    d_b, _ = _point_segment(bx, by, px, py, qx, qy)
    # segments that meet have an end within rounding of the other unless they cross properly,
    # which all-certain orientations would have shown: so this is their distance, or below it
    if smaller(smaller(smaller(d_p, d_q), d_a), d_b) > EPS_M:
        return CLEAR
    if boundary and smaller(d_a, d_b) > EPS_M:
        # one end exactly on a wall (a marker on it, a grid node on the map's edge), the other
        # strictly off the wall's line: the line touches the wall at that end only
        if d_p > EPS_M and abs(o3) > e3 and _on_axis_edge(qx, qy, ax, ay, bx, by, t_q):
            return CLEAR
        if d_q > EPS_M and abs(o4) > e4 and _on_axis_edge(px, py, ax, ay, bx, by, t_p):
            return CLEAR
    return UNSURE


@njit(**KERNEL)
def screen_kernel(p, q, marker, ptr, edges, ends, boundary):
    """Verdict per pair. p, q: Shape (P, 2); marker: Shape (P,) int; ptr, edges: CSR lists of
    edge ids near each marker; ends: Shape (E, 4) (ax, ay, bx, by); boundary: Shape (E,) bool.
    Returns Shape (P,) int of CLEAR / BLOCKED / UNSURE."""
    out = np.empty(len(p), np.int64)  # int64, not int8: see planner.kernels (allocations)
    for k in range(len(p)):
        px, py, qx, qy = p[k, 0], p[k, 1], q[k, 0], q[k, 1]
        verdict = CLEAR
        m = marker[k]
        for j in range(ptr[m], ptr[m + 1]):
            e = edges[j]
            v = _verdict(
                px, py, qx, qy, ends[e, 0], ends[e, 1], ends[e, 2], ends[e, 3], boundary[e]
            )
            if v == BLOCKED:
                verdict = BLOCKED
                break
            if v == UNSURE:
                verdict = UNSURE
        out[k] = verdict
    return out


def ring_edges(boundary: shapely.Polygon, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges of the boundary's and obstacles' rings: ends (E, 4) (ax, ay, bx, by) in m, and
    whether each is the boundary's, Shape (E,) bool."""
    rings = [shapely.get_rings(boundary)]
    if len(obstacles):
        rings.append(shapely.get_rings(shapely.get_parts(obstacles)))
    ends, flags = [], []
    for n, group in enumerate(rings):
        coords, ring_id = shapely.get_coordinates(group, return_index=True)
        same = ring_id[1:] == ring_id[:-1]
        ends.append(np.column_stack([coords[:-1][same], coords[1:][same]]))
        flags.append(np.full(int(same.sum()), n == 0))
    return np.concatenate(ends), np.concatenate(flags)


def edges_in_boxes(tree: shapely.STRtree, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of the edges of ``tree`` (built over ``ring_edges``' ends, in their order)
    whose box meets each of ``boxes`` (Shape (B, 4): xmin, ymin, xmax, ymax, m).

    Returns:
        ptr (B + 1,) and edge ids, by box.
    """
    bi, ei = tree.query(shapely.box(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]))
    order = np.lexsort((ei, bi))
    bi, ei = bi[order], ei[order]
    ptr = np.searchsorted(bi, np.arange(len(boxes) + 1)).astype(np.int64)
    return ptr, ei.astype(np.int64)


def edge_tree(ends: np.ndarray) -> shapely.STRtree:
    """An STRtree over edges (Shape (E, 4)); query results index ``ends``."""
    return shapely.STRtree(shapely.linestrings(ends.reshape(-1, 2, 2)))
