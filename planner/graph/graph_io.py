"""JSON and GeoJSON forms of the skeleton graph, so per-map work is cached and reused.

The JSON form round-trips exactly (floats as JSON numbers, which Python writes with full
precision); the GeoJSON form is for viewers: a FeatureCollection of LineStrings (edges) and
Points (nodes), coordinates in metres in the map frame.
"""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np

FORMAT = "omniplan-skeleton"
VERSION = 1

_ARRAY_EDGE_ATTRS = ("polyline", "clearance_m", "time_cum_s")


class GraphFormatError(ValueError):
    """A skeleton JSON document that cannot be read back."""


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def graph_to_json(graph: nx.Graph) -> dict[str, Any]:
    """The skeleton (weighted or not) as a JSON-ready dict."""
    nodes = []
    for n, d in graph.nodes(data=True):
        item = {"id": int(n), **{k: _plain(v) for k, v in d.items() if k != "turn_time_s"}}
        if "turn_time_s" in d:
            item["turn_time_s"] = [
                [int(a), int(b), float(t)] for (a, b), t in d["turn_time_s"].items()
            ]
        nodes.append(item)
    edges = [
        {"u": int(u), "v": int(v), **{k: _plain(val) for k, val in d.items()}}
        for u, v, d in graph.edges(data=True)
    ]
    # keys starting with "_" are in-memory only (derived data a caller may keep there)
    meta = {k: _plain(v) for k, v in graph.graph.items() if not k.startswith("_")}
    return {"format": FORMAT, "version": VERSION, "graph": meta, "nodes": nodes, "edges": edges}


def graph_from_json(obj: dict[str, Any]) -> nx.Graph:
    """Inverse of :func:`graph_to_json`."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise GraphFormatError(f"not an {FORMAT} document (expected 'format': '{FORMAT}')")
    if obj.get("version") != VERSION:
        raise GraphFormatError(
            f"unsupported {FORMAT} version {obj.get('version')!r}; expected {VERSION}"
        )
    try:
        meta = dict(obj.get("graph", {}))
        if "bounds" in meta:
            meta["bounds"] = tuple(meta["bounds"])
        graph = nx.Graph(**meta)
        for item in obj["nodes"]:
            d = {k: v for k, v in item.items() if k not in ("id", "turn_time_s")}
            d["pos"] = tuple(float(c) for c in d["pos"])
            if "turn_time_s" in item:
                d["turn_time_s"] = {(int(a), int(b)): float(t) for a, b, t in item["turn_time_s"]}
            graph.add_node(int(item["id"]), **d)
        for item in obj["edges"]:
            d = {k: v for k, v in item.items() if k not in ("u", "v")}
            for key in _ARRAY_EDGE_ATTRS:
                if key in d:
                    d[key] = np.asarray(d[key], dtype=float)
            if "end_speed_mps" in d:
                d["end_speed_mps"] = tuple(d["end_speed_mps"])
            graph.add_edge(int(item["u"]), int(item["v"]), **d)
    except (KeyError, TypeError, ValueError) as exc:
        raise GraphFormatError(f"malformed {FORMAT} document: {exc}") from exc
    return graph


def graph_to_geojson(graph: nx.Graph) -> dict[str, Any]:
    """The skeleton as a GeoJSON FeatureCollection (metres, map frame).

    Edge features carry ``role: "skeleton_edge"``, ``u``, ``v``, ``length_m``,
    ``min_clearance_m``, ``clearance_m`` (per vertex) and ``time_s`` when weighted; node features
    ``role: "skeleton_node"``, ``id``, ``kind``, ``clearance_m``.
    """
    features = []
    for u, v, d in graph.edges(data=True):
        props = {
            "role": "skeleton_edge",
            "u": int(u),
            "v": int(v),
            "length_m": float(d["length_m"]),
            "min_clearance_m": float(d["min_clearance_m"]),
            "clearance_m": np.asarray(d["clearance_m"]).tolist(),
        }
        if "time_s" in d:
            props["time_s"] = float(d["time_s"])
        features.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": np.asarray(d["polyline"]).tolist(),
                },
                "properties": props,
            }
        )
    for n, d in graph.nodes(data=True):
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [float(c) for c in d["pos"]]},
                "properties": {
                    "role": "skeleton_node",
                    "id": int(n),
                    "kind": d["kind"],
                    "clearance_m": float(d["clearance_m"]),
                },
            }
        )
    return {"type": "FeatureCollection", "features": features}
