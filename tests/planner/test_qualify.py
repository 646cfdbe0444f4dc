"""planner.verify.qualify: closed-loop qualification of skeleton edges and turns, weights."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import shapely

from dynamics import Vehicle
from dynamics.limits import max_translation_speed
from planner.verify.qualify import (
    IMPASSABLE_S,
    apply_qualification,
    item_path,
    qualification_items,
    qualify_item,
)


def _graph() -> nx.Graph:
    """A T junction: node 0 at (0, 0), straight arms to 1 (10, 0) and 2 (−10, 0), one up to 3."""
    g = nx.Graph()
    pos = {0: (0.0, 0.0), 1: (10.0, 0.0), 2: (-10.0, 0.0), 3: (0.0, 10.0)}
    for n, p in pos.items():
        g.add_node(n, pos=p, clearance_m=3.0, kind="junction" if n == 0 else "end")
    for u, v in ((0, 1), (0, 2), (3, 0)):  # (3, 0): stored polyline runs 3 → 0
        a, b = np.array(pos[u]), np.array(pos[v])
        line = a + np.linspace(0, 1, 21)[:, None] * (b - a)
        g.add_edge(
            u,
            v,
            polyline=line,
            clearance_m=np.full(21, 3.0),
            length_m=10.0,
            min_clearance_m=3.0,
            time_s=5.0,
            time_cum_s=np.linspace(0, 5.0, 21),
        )
    g.nodes[0]["turn_time_s"] = {(1, 2): 0.0, (1, 3): 1.0, (2, 3): 1.0}
    for n in (1, 2, 3):
        g.nodes[n]["turn_time_s"] = {}
    return g


TERRITORY = shapely.union(shapely.box(-13, -3, 13, 3), shapely.box(-3, -3, 3, 13))


def test_items_cover_every_edge_and_turn_once() -> None:
    items = qualification_items(_graph())
    edges = [(i["u"], i["v"]) for i in items if i["kind"] == "edge"]
    turns = [(i["a"], i["node"], i["b"]) for i in items if i["kind"] == "turn"]
    assert len(edges) == 3
    # Only node 0 has two or more neighbours: C(3, 2) = 3 unordered turns.
    assert sorted(turns) == [(1, 0, 2), (1, 0, 3), (2, 0, 3)]


def test_item_paths_are_oriented_and_clipped() -> None:
    g = _graph()
    p = item_path(g, {"kind": "edge", "u": 0, "v": 3})
    assert np.allclose(p[0], (0, 0)) and np.allclose(p[-1], (0, 10))
    turn = item_path(g, {"kind": "turn", "a": 1, "node": 0, "b": 3})
    assert np.allclose(turn[0], (3, 0)) and np.allclose(turn[-1], (0, 3))
    assert np.hypot(*np.diff(turn, axis=0).T).sum() == pytest.approx(6.0)


@pytest.mark.slow
def test_straight_edge_is_safe_and_within_limits() -> None:
    v = Vehicle()
    r = qualify_item(_graph(), TERRITORY, v, {"kind": "edge", "u": 0, "v": 1})
    assert r["passed"], r["reason"]
    assert r["length_m"] == pytest.approx(10.0)
    # Pure translation is fastest when no wheel's drive direction lies along the motion: the
    # rim-speed limit then allows v_wheel / cos 30° = (2/√3) v_wheel, whatever the heading.
    top = max(max_translation_speed(v, d) for d in np.linspace(0, 2 * math.pi, 721))
    assert top == pytest.approx(2 / math.sqrt(3) * v.wheel_speed_max_mps)
    assert 0 < r["safe_speed_mps"] <= top + 1e-9
    assert r["lower_bound_s"] >= 10.0 / top
    # The verified time is never below the quasi-static bound.
    assert r["verified_s"] >= r["lower_bound_s"] - 1e-9
    assert r["extra_time_s"] == pytest.approx(r["verified_s"] - r["lower_bound_s"], abs=1e-9)
    assert r["min_vertical_force_n"] >= v.f_safe


def test_apply_qualification_adds_extra_time_and_blocks_failures() -> None:
    g = _graph()
    results = [
        {"kind": "edge", "u": 0, "v": 1, "passed": True, "extra_time_s": 0.5, "safe_speed_mps": 2},
        {"kind": "edge", "u": 2, "v": 0, "passed": False, "extra_time_s": None},
        {"kind": "turn", "a": 3, "node": 0, "b": 1, "passed": True, "extra_time_s": 0.25},
        {"kind": "turn", "a": 2, "node": 0, "b": 3, "passed": False, "extra_time_s": None},
    ]
    q = apply_qualification(g, results)
    assert q.edges[0, 1]["time_s"] == pytest.approx(5.5)
    assert q.edges[0, 1]["quasi_static_time_s"] == pytest.approx(5.0)
    assert q.edges[0, 1]["time_cum_s"][-1] == pytest.approx(5.5)
    assert q.edges[0, 2]["time_s"] == IMPASSABLE_S
    assert q.edges[0, 3]["time_s"] == 5.0  # not qualified: unchanged
    assert q.nodes[0]["turn_time_s"][(1, 3)] == pytest.approx(1.25)
    assert q.nodes[0]["turn_time_s"][(2, 3)] == IMPASSABLE_S
    assert q.nodes[0]["turn_time_s"][(1, 2)] == 0.0
    assert q.graph["qualified"] == 4
    # The input graph keeps its quasi-static weights.
    assert g.edges[0, 1]["time_s"] == 5.0 and g.nodes[0]["turn_time_s"][(1, 3)] == 1.0
    # Applying twice starts again from the quasi-static values (no double counting).
    qq = apply_qualification(q, results[:1])
    assert qq.edges[0, 1]["time_s"] == pytest.approx(5.5)
    assert math.isfinite(qq.edges[0, 2]["time_s"])
