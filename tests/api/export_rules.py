"""Rules of the route-graph and order formats that their JSON schemas do not check, as the
exports' tests hold them: what a Nav2 Route Server's GeoJSON loader would refuse, and the VDA 5050
order rules beyond the official schemas (sequence ids, node/edge links, NURBS well-formedness).

Kept beside the tests, apart from the exporters, so that the truth the tests check against is not
written by the code under test.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def nav2_route_violations(doc: Mapping[str, Any]) -> list[str]:
    """What ``nav2_route``'s GeoJSON loader would refuse or misread (empty when loadable)."""
    problems: list[str] = []
    nodes, edges, seen = set(), [], set()
    for k, f in enumerate(doc.get("features") or []):
        kind = (f.get("geometry") or {}).get("type")
        props = f.get("properties") or {}
        fid = props.get("id")
        if not isinstance(fid, int) or isinstance(fid, bool) or fid < 0:
            problems.append(f"feature {k}: id must be an unsigned integer")
            continue
        if fid in seen:
            problems.append(f"feature {k}: id {fid} is not unique")
        seen.add(fid)
        if kind == "Point":
            nodes.add(fid)
        elif kind in ("LineString", "MultiLineString"):
            edges.append((k, props))
        else:
            problems.append(f"feature {k}: geometry {kind!r} is neither a node nor an edge")
    if not nodes or not edges:
        problems.append("the graph needs at least one node and one edge")
    for k, props in edges:
        for key in ("startid", "endid"):
            if props.get(key) not in nodes:
                problems.append(f"edge feature {k}: {key} {props.get(key)!r} is not a node id")
    return problems


def order_rule_violations(order: Mapping, position_tolerance_m: float = 1e-6) -> list[str]:
    """The VDA 5050 rules an order breaks that the official JSON schemas do not check.

    Checked: edges = nodes − 1; node sequence ids 0, 2, 4, … and edge ids 1, 3, 5, …; in 2.x each
    edge's start/end node ids are its neighbours'; base (released) before horizon; each NURBS has
    knots = control points + degree + 1, all in [0, 1], non-decreasing, positive weights, and
    starts and ends at its edge's nodes (within ``position_tolerance_m``).

    Returns:
        Human-readable violations; empty when the order keeps every rule.
    """
    out: list[str] = []
    nodes = list(order.get("nodes", []))
    edges = list(order.get("edges", []))
    v3 = str(order.get("version", "")).startswith("3.")
    if nodes and len(edges) != len(nodes) - 1:
        out.append(f"{len(edges)} edges for {len(nodes)} nodes; need nodes − 1")
    for k, node in enumerate(nodes):
        if node.get("sequenceId") != 2 * k:
            out.append(f"node {k} has sequenceId {node.get('sequenceId')}, expected {2 * k}")
    for k, edge in enumerate(edges):
        if edge.get("sequenceId") != 2 * k + 1:
            out.append(f"edge {k} has sequenceId {edge.get('sequenceId')}, expected {2 * k + 1}")
        if not v3 and k + 1 < len(nodes):
            if edge.get("startNodeId") != nodes[k].get("nodeId"):
                out.append(f"edge {k} startNodeId does not match node {k}")
            if edge.get("endNodeId") != nodes[k + 1].get("nodeId"):
                out.append(f"edge {k} endNodeId does not match node {k + 1}")
        if "trajectory" in edge and k + 1 < len(nodes):
            out.extend(
                f"edge {k}: {msg}"
                for msg in _trajectory_violations(
                    edge["trajectory"], nodes[k], nodes[k + 1], position_tolerance_m
                )
            )
    released = [bool(x.get("released")) for x in _interleave(nodes, edges)]
    if any(not a and b for a, b in zip(released[:-1], released[1:], strict=False)):
        out.append("a released element follows an unreleased one (base must precede horizon)")
    return out


def _interleave(nodes: list, edges: list) -> list:
    out = []
    for k, node in enumerate(nodes):
        out.append(node)
        if k < len(edges):
            out.append(edges[k])
    return out


def _trajectory_violations(
    trajectory: Mapping, start: Mapping, end: Mapping, tolerance_m: float
) -> list[str]:
    out: list[str] = []
    degree = trajectory.get("degree", 1)
    knots = np.asarray(trajectory.get("knotVector", []), dtype=float)
    cps = trajectory.get("controlPoints", [])
    if not isinstance(degree, int) or degree < 1:
        return [f"degree {degree!r} must be an integer ≥ 1"]
    if knots.shape[0] != len(cps) + degree + 1:
        out.append(
            f"{knots.shape[0]} knots for {len(cps)} control points of degree {degree}; "
            f"need {len(cps) + degree + 1}"
        )
    if knots.size and (knots.min() < 0.0 or knots.max() > 1.0):
        out.append("knots must lie in [0, 1]")
    if np.any(np.diff(knots) < 0.0):
        out.append("knots must be non-decreasing")
    if any(float(cp.get("weight", 1.0)) <= 0.0 for cp in cps):
        out.append("control point weights must be > 0")
    clamped = (
        knots.shape[0] >= 2 * (degree + 1)
        and np.all(knots[: degree + 1] == knots[0])
        and np.all(knots[-(degree + 1) :] == knots[-1])
    )
    if cps and clamped:
        # A clamped curve passes through its end control points: they must be the nodes.
        for cp, node, name in ((cps[0], start, "start"), (cps[-1], end, "end")):
            pos = node.get("nodePosition")
            if pos is not None and math.hypot(cp["x"] - pos["x"], cp["y"] - pos["y"]) > tolerance_m:
                out.append(f"trajectory {name} is not at its {name} node")
    elif cps:
        out.append("knot vector is not clamped; the curve need not meet its nodes")
    return out
