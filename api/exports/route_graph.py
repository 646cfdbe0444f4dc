"""The skeleton graph as a layout other systems load: VDA 5050 LIF 1.0.0 and a Nav2 route graph.

Pure functions over a weighted (and possibly qualified) skeleton graph (``planner.graph.weights``
attributes: ``pos``, ``polyline`` from the ``min(u, v)`` end, ``length_m``, ``time_s``,
``time_cum_s``, and after qualification ``safe_speed_mps``).

Speed limit of an edge: the verified ``safe_speed_mps`` when the graph has been qualified by
closed-loop simulation, otherwise the largest curvature-limited speed along the edge (the
``time_cum_s`` profile of ``planner.graph.weights``: tip-over, traction and the rim-speed
cap), never above the vehicle's top speed.

Both formats' edges are directed, so every aisle (the skeleton is undirected) becomes two edges,
one each way. Coordinates are metres in the map frame, rounded to :data:`PRECISION_DIGITS`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import networkx as nx
import numpy as np

from api.exports.samples import ExportError
from api.exports.vda5050 import fit_edge_nurbs, format_timestamp

LIF_VERSION = "1.0.0"
#: Decimal places of exported coordinates (m): 1 mm.
PRECISION_DIGITS = 3
#: Nav2 edge ids start here, after the node ids (ids are unique across nodes and edges).
NAV2_EDGE_ID_BASE = 10_000


@dataclass(frozen=True)
class Station:
    """A named pose of the map (m, m, rad), exported as a LIF station."""

    name: str
    x_m: float
    y_m: float
    yaw_rad: float | None = None


def map_stations(metadata: Mapping[str, Any]) -> list[Station]:
    """The map's named poses: ``metadata["stations"]`` (``{name: {x, y, yaw?}}`` or a list of
    ``{name, x, y, yaw?}``) and the start and goal of ``metadata["example_query"]``."""
    out: list[Station] = []
    raw = metadata.get("stations") or {}
    items = raw.items() if isinstance(raw, Mapping) else ((p.get("name"), p) for p in raw)
    for name, pose in items:
        out.append(_station(str(name), pose))
    query = metadata.get("example_query") or {}
    for role in ("start", "goal"):
        if isinstance(query.get(role), Mapping):
            out.append(_station(f"example_{role}", query[role]))
    return out


def _station(name: str, pose: Any) -> Station:
    try:
        x, y = float(pose["x"]), float(pose["y"])
        yaw = pose.get("yaw")
        yaw = None if yaw is None else float(yaw)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ExportError(f"station {name!r}: a pose needs numbers x, y (and yaw)") from exc
    if not all(math.isfinite(v) for v in (x, y, 0.0 if yaw is None else yaw)):
        raise ExportError(f"station {name!r}: pose values must be finite")
    return Station(name, x, y, yaw)


def _r(value: float) -> float:
    return round(float(value), PRECISION_DIGITS)


def edge_speed_limit_mps(data: Mapping[str, Any], vehicle_max_mps: float) -> float:
    """The edge's speed limit (m/s): verified safe speed, else the curvature-limited maximum."""
    safe = data.get("safe_speed_mps")
    if safe is not None:
        return min(float(safe), vehicle_max_mps)
    t = np.asarray(data.get("time_cum_s", ()), dtype=float)
    xy = np.asarray(data["polyline"], dtype=float)
    if t.shape[0] == xy.shape[0] and t.shape[0] >= 2:
        ds = np.hypot(*np.diff(xy, axis=0).T)
        dt = np.diff(t)
        ok = dt > 0
        if np.any(ok):
            return min(float(np.max(ds[ok] / dt[ok])), vehicle_max_mps)
    return vehicle_max_mps


def _directed_edges(graph: nx.Graph) -> list[tuple[int, int, np.ndarray, Mapping[str, Any]]]:
    """Each undirected edge twice, ``(start, end, polyline from start to end (m), data)``."""
    out = []
    for u, v, d in sorted(graph.edges(data=True), key=lambda e: (min(e[:2]), max(e[:2]))):
        a, b = min(u, v), max(u, v)
        xy = np.asarray(d["polyline"], dtype=float).copy()
        # the polyline's ends are the node positions (snapped: the medial axis is sampled)
        xy[0], xy[-1] = graph.nodes[a]["pos"], graph.nodes[b]["pos"]
        out.append((a, b, xy, d))
        if a != b:
            out.append((b, a, xy[::-1].copy(), d))
    return out


def _require_graph(graph: nx.Graph | None) -> nx.Graph:
    if graph is None or graph.number_of_nodes() == 0 or graph.number_of_edges() == 0:
        raise ExportError("the map has no skeleton graph to export (no corridor wide enough)")
    return graph


def _nearest_node(graph: nx.Graph, x: float, y: float) -> int:
    ids = list(graph.nodes)
    pos = np.array([graph.nodes[n]["pos"] for n in ids], dtype=float)
    return int(ids[int(np.argmin(np.hypot(pos[:, 0] - x, pos[:, 1] - y)))])


def graph_to_lif(
    graph: nx.Graph | None,
    *,
    layout_id: str,
    vehicle_type_id: str,
    vehicle_max_mps: float,
    timestamp: datetime,
    stations: Sequence[Station] = (),
    degree: int = 3,
    fit_tolerance_m: float = 0.01,
) -> dict[str, Any]:
    """A LIF 1.0.0 document with one layout: the skeleton's nodes, both-way edges and stations.

    Each edge's ``vehicleTypeEdgeProperties`` carries ``maxSpeed`` (m/s, see the module doc),
    ``rotationAllowed: true`` (the vehicle is omnidirectional) and a NURBS ``trajectory``
    (clamped B-spline of ``degree``, weights 1.0, knots in [0, 1]) from its start node to its end
    node. A station's interaction node is the skeleton node nearest to its pose.

    Raises:
        ExportError: an empty graph, or a station pose that is not finite numbers.
    """
    graph = _require_graph(graph)
    nodes = _lif_nodes(graph, layout_id, vehicle_type_id)
    edges = _lif_edges(graph, vehicle_type_id, vehicle_max_mps, degree, fit_tolerance_m)
    lif_stations = [_lif_station(graph, s) for s in stations]
    return {
        "metaInformation": {
            "projectIdentification": layout_id,
            "creator": "omniplan",
            "exportTimestamp": format_timestamp(timestamp),
            "lifVersion": LIF_VERSION,
        },
        "layouts": [
            {
                "layoutId": layout_id,
                "layoutName": layout_id,
                "layoutVersion": "1",
                "layoutDescription": "omniplan skeleton graph (metres, map frame)",
                "nodes": nodes,
                "edges": edges,
                "stations": lif_stations,
            }
        ],
    }


def _lif_nodes(graph: nx.Graph, layout_id: str, vehicle_type_id: str) -> list[dict[str, Any]]:
    """The LIF nodes of the skeleton's nodes (positions in metres, map frame)."""
    return [
        {
            "nodeId": f"n{n}",
            "nodeName": f"{d.get('kind', 'node')} {n}",
            "mapId": layout_id,
            "nodePosition": {"x": _r(d["pos"][0]), "y": _r(d["pos"][1])},
            "vehicleTypeNodeProperties": [{"vehicleTypeId": vehicle_type_id, "actions": []}],
        }
        for n, d in sorted(graph.nodes(data=True))
    ]


def _lif_edges(
    graph: nx.Graph,
    vehicle_type_id: str,
    vehicle_max_mps: float,
    degree: int,
    fit_tolerance_m: float,
) -> list[dict[str, Any]]:
    """The LIF edges, one per direction of each skeleton edge, each with its NURBS trajectory."""
    edges = []
    for a, b, xy, d in _directed_edges(graph):
        nurbs = fit_edge_nurbs(xy, fit_tolerance_m, degree)
        trajectory = {
            "degree": int(nurbs.degree),
            "knotVector": [float(k) for k in nurbs.knots],
            "controlPoints": [
                {"x": _r(p[0]), "y": _r(p[1]), "weight": 1.0} for p in nurbs.control_points_m
            ],
        }
        edges.append(
            {
                "edgeId": f"e{a}-{b}",
                "startNodeId": f"n{a}",
                "endNodeId": f"n{b}",
                "edgeDescription": (
                    f"length {float(d['length_m']):.3f} m, time {float(d.get('time_s', 0)):.3f} s"
                ),
                "vehicleTypeEdgeProperties": [
                    {
                        "vehicleTypeId": vehicle_type_id,
                        "rotationAllowed": True,
                        "maxSpeed": _r(edge_speed_limit_mps(d, vehicle_max_mps)),
                        "trajectory": trajectory,
                    }
                ],
            }
        )
    return edges


def _lif_station(graph: nx.Graph, s: Station) -> dict[str, Any]:
    """A LIF station at the skeleton node nearest to its pose (``theta`` in (-π, π] if given)."""
    position: dict[str, float] = {"x": _r(s.x_m), "y": _r(s.y_m)}
    if s.yaw_rad is not None:
        position["theta"] = _r(math.remainder(s.yaw_rad, 2 * math.pi))
    return {
        "stationId": s.name,
        "stationName": s.name,
        "interactionNodeIds": [f"n{_nearest_node(graph, s.x_m, s.y_m)}"],
        "stationPosition": position,
    }


def graph_to_nav2_route(
    graph: nx.Graph | None, *, name: str, vehicle_max_mps: float, frame: str = "map"
) -> dict[str, Any]:
    """A Nav2 Route Server graph (``nav2_route``'s GeoJSON parser): Point nodes, LineString edges.

    Node ids are the skeleton's node numbers; edge ids start at :data:`NAV2_EDGE_ID_BASE` (above
    every node id), so ids are unique unsigned integers across nodes and edges. Each edge is
    directed (``startid`` → ``endid``), two per aisle; ``cost`` is the driving time (s) of the
    weighted graph, and ``metadata`` holds ``speed_limit`` (percent of the vehicle's top speed,
    the route server's convention), ``abs_speed_limit_mps``, ``length_m`` and the time.

    Raises:
        ExportError: an empty graph.
    """
    graph = _require_graph(graph)
    base = max(NAV2_EDGE_ID_BASE, 10 ** len(str(max(graph.nodes) + 1)))
    features: list[dict[str, Any]] = []
    for n, d in sorted(graph.nodes(data=True)):
        features.append(
            {
                "type": "Feature",
                "properties": {
                    "id": int(n),
                    "frame": frame,
                    "metadata": {"kind": d.get("kind"), "clearance_m": _r(d["clearance_m"])},
                },
                "geometry": {"type": "Point", "coordinates": [_r(d["pos"][0]), _r(d["pos"][1])]},
            }
        )
    for i, (a, b, xy, d) in enumerate(_directed_edges(graph)):
        limit = edge_speed_limit_mps(d, vehicle_max_mps)
        time_s = float(d.get("time_s", float(d["length_m"]) / max(limit, 1e-6)))
        features.append(
            {
                "type": "Feature",
                "properties": {
                    "id": base + i,
                    "startid": int(a),
                    "endid": int(b),
                    "cost": _r(time_s),
                    "overridable": True,
                    "metadata": {
                        "speed_limit": _r(100.0 * limit / vehicle_max_mps),
                        "abs_speed_limit_mps": _r(limit),
                        "length_m": _r(d["length_m"]),
                        "time_s": _r(time_s),
                    },
                },
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[_r(xy[0][0]), _r(xy[0][1])], [_r(xy[-1][0]), _r(xy[-1][1])]],
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "name": name,
        # not a geographic CRS: metres in the map frame (RFC 7946 §6.1 foreign members)
        "coordinate_frame": frame,
        "units": "m",
        "features": features,
    }


#: The route-graph formats :func:`export_route_graph` writes.
ROUTE_GRAPH_FORMATS = ("lif", "nav2-route", "geojson")
VEHICLE_TYPE_ID = "omniplan-omni3"


def export_route_graph(
    prepared: Any,
    fmt: str,
    *,
    metadata: Mapping[str, Any],
    timestamp: datetime,
    vehicle: Any = None,
) -> dict[str, Any]:
    """A prepared map's (``planner.pipeline.PreparedMap``) skeleton in ``fmt`` (one of
    :data:`ROUTE_GRAPH_FORMATS`; ``geojson`` is the viewer's form of ``planner.graph.graph_io``,
    with each edge's ``max_speed_mps``).

    ``vehicle`` (a ``dynamics.profile.VehicleProfile``, prepared for its footprint): its top
    speed (``dynamics.limits.top_speed_mps``) caps every edge's speed limit and its name is the
    LIF vehicle type; default the prepared vehicle's top speed and :data:`VEHICLE_TYPE_ID`.

    Raises:
        ExportError: an unknown format, an empty graph or a malformed station pose.
    """
    from dynamics.limits import top_speed_mps
    from planner.graph.graph_io import graph_to_geojson

    top_mps = float(top_speed_mps(prepared.vehicle if vehicle is None else vehicle.vehicle))
    if fmt == "lif":
        return graph_to_lif(
            prepared.graph,
            layout_id=prepared.map_name,
            vehicle_type_id=VEHICLE_TYPE_ID if vehicle is None else vehicle.name,
            vehicle_max_mps=top_mps,
            timestamp=timestamp,
            stations=map_stations(metadata),
        )
    if fmt == "nav2-route":
        return graph_to_nav2_route(prepared.graph, name=prepared.map_name, vehicle_max_mps=top_mps)
    if fmt == "geojson":
        graph = _require_graph(prepared.graph)
        doc = graph_to_geojson(graph)
        for f in doc["features"]:
            props = f["properties"]
            if props["role"] == "skeleton_edge":
                limit = edge_speed_limit_mps(graph.edges[props["u"], props["v"]], top_mps)
                props["max_speed_mps"] = _r(limit)
        return doc
    raise ExportError(
        f"unknown route graph format {fmt!r}; use one of {', '.join(ROUTE_GRAPH_FORMATS)}"
    )
