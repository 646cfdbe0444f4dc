"""VDA 5050 order export: the official JSON schemas, the spec rules they leave out, and geometry.

The NURBS of every edge is evaluated here with an independent rational de Boor recursion and with
scipy's BSpline, and compared with the plan's path samples and the closed-form path.
"""

from __future__ import annotations

import copy
import json
import math
import re
from datetime import UTC, datetime

import jsonschema
import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline
from scipy.spatial import cKDTree

from api.exports.samples import ExportError
from api.exports.vda5050 import (
    EdgeNurbs,
    Vda5050Options,
    plan_to_order,
    split_nurbs,
)
from tests.api.export_rules import order_rule_violations
from tests.api.synthetic_plan import (
    LENGTH_M,
    STRAIGHT_1_M,
    V_ARC_MPS,
    exact_position,
    synthetic_plan,
)

WHEN = datetime(2026, 1, 2, 3, 4, 5, 670_000, tzinfo=UTC)
VERSIONS = {"2.0": "v2.0.0", "2.1": "v2.1.0", "3.0": "v3.0.0"}


def de_boor_rational(knots, control, weights, degree, u):
    """Point of a NURBS at parameter u by de Boor's recursion in homogeneous coordinates."""
    knots = np.asarray(knots, float)
    pw = np.c_[np.asarray(control, float) * np.asarray(weights, float)[:, None], weights]
    n = len(control) - 1
    # Span index: the last k with knots[k] <= u < knots[k+1], clamped at the end of the domain.
    k = n if u >= knots[n + 1] else int(np.searchsorted(knots, u, side="right") - 1)
    d = [pw[j + k - degree].copy() for j in range(degree + 1)]
    for r in range(1, degree + 1):
        for j in range(degree, r - 1, -1):
            i = j + k - degree
            den = knots[i + degree - r + 1] - knots[i]
            alpha = 0.0 if den == 0 else (u - knots[i]) / den
            d[j] = (1 - alpha) * d[j - 1] + alpha * d[j]
    return d[degree][:2] / d[degree][2]


def edge_curve(edge, n=400, use_scipy=False):
    traj = edge["trajectory"]
    cps = np.array([[c["x"], c["y"]] for c in traj["controlPoints"]])
    w = np.array([c.get("weight", 1.0) for c in traj["controlPoints"]])
    us = np.linspace(0.0, 1.0, n)
    if use_scipy:
        # All weights 1 → the NURBS is a plain B-spline scipy can evaluate.
        assert np.allclose(w, 1.0)
        return BSpline(np.array(traj["knotVector"]), cps, traj["degree"])(us)
    return np.array([de_boor_rational(traj["knotVector"], cps, w, traj["degree"], u) for u in us])


def distance_to_polyline(points, polyline):
    """Distance (m) of each point to the polyline through ``polyline`` (Shape (K, 2)).

    A polyline, not its vertices: nearest-vertex distances would add up to half the spacing.
    """
    line = shapely.LineString(polyline)
    return shapely.distance(shapely.points(np.asarray(points)), line)


def validator(shared_dir, version):
    schema = json.loads((shared_dir / "vda5050" / VERSIONS[version] / "order.schema").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema, format_checker=cls.FORMAT_CHECKER)


@pytest.fixture(scope="module")
def plan():
    return synthetic_plan()


@pytest.mark.parametrize("version", list(VERSIONS))
def test_order_validates_against_official_schema(shared_dir, plan, version):
    order = plan_to_order(plan, timestamp=WHEN, options=Vda5050Options(version=version))
    errors = list(validator(shared_dir, version).iter_errors(order))
    assert errors == [], [e.message for e in errors]
    assert order["version"] == VERSIONS[version][1:]
    # The schemas do not check the date-time format without an extra package: check it here.
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d\dZ", order["timestamp"])
    assert order["timestamp"] == "2026-01-02T03:04:05.67Z"


def test_official_example_validates(shared_dir):
    # Guards the validator set-up itself: the shared example must pass, a broken copy must fail.
    example = json.loads(
        (shared_dir / "vda5050" / "examples" / "minimal_order_v2.1.json").read_text()
    )
    v = validator(shared_dir, "2.1")
    assert list(v.iter_errors(example)) == []
    broken = copy.deepcopy(example)
    del broken["edges"][0]["startNodeId"]
    assert list(v.iter_errors(broken))


@pytest.mark.parametrize("version", list(VERSIONS))
def test_spec_rules_beyond_schema(plan, version):
    order = plan_to_order(plan, timestamp=WHEN, options=Vda5050Options(version=version))
    nodes, edges = order["nodes"], order["edges"]
    assert len(nodes) >= 3
    assert len(edges) == len(nodes) - 1
    assert [n["sequenceId"] for n in nodes] == list(range(0, 2 * len(nodes), 2))
    assert [e["sequenceId"] for e in edges] == list(range(1, 2 * len(edges), 2))
    assert all(x["released"] for x in nodes + edges)
    for k, e in enumerate(edges):
        if not version.startswith("3"):
            assert e["startNodeId"] == nodes[k]["nodeId"]
            assert e["endNodeId"] == nodes[k + 1]["nodeId"]
        else:
            assert "startNodeId" not in e and "maximumSpeed" in e
        traj = e["trajectory"]
        knots = np.array(traj["knotVector"])
        assert len(knots) == len(traj["controlPoints"]) + traj["degree"] + 1
        assert knots.min() >= 0.0 and knots.max() <= 1.0
        assert np.all(np.diff(knots) >= 0.0)
        assert knots[0] == 0.0 and knots[-1] == 1.0
        assert all(cp["weight"] > 0 for cp in traj["controlPoints"])
    assert order_rule_violations(order) == []


def test_nodes_carry_start_and_goal_heading(plan):
    order = plan_to_order(plan, timestamp=WHEN)
    first, last = order["nodes"][0]["nodePosition"], order["nodes"][-1]["nodePosition"]
    assert (first["x"], first["y"], first["theta"]) == pytest.approx((0.0, 0.0, 0.0))
    gx, gy = exact_position(np.array([LENGTH_M]))[0]
    assert (last["x"], last["y"]) == pytest.approx((gx, gy), abs=1e-9)
    assert last["theta"] == pytest.approx(0.5 * math.pi)
    assert all(-math.pi <= n["nodePosition"]["theta"] <= math.pi for n in order["nodes"])
    assert all(n["nodePosition"]["mapId"] == "map" for n in order["nodes"])


@pytest.mark.parametrize("use_scipy", [False, True])
def test_edge_nurbs_reproduce_path_geometry(plan, use_scipy):
    order = plan_to_order(plan, timestamp=WHEN)
    path_xy = np.array([[p["x"], p["y"]] for p in plan["path"]])
    curves = [edge_curve(e, use_scipy=use_scipy) for e in order["edges"]]
    for e, curve, k in zip(order["edges"], curves, range(len(curves)), strict=True):
        start = order["nodes"][k]["nodePosition"]
        end = order["nodes"][k + 1]["nodePosition"]
        assert curve[0] == pytest.approx([start["x"], start["y"]], abs=1e-9)
        assert curve[-1] == pytest.approx([end["x"], end["y"]], abs=1e-9)
        # Curve length (dense polyline) matches the edge's declared length.
        assert np.hypot(*np.diff(curve, axis=0).T).sum() == pytest.approx(e["length"], rel=2e-3)
    dense = np.vstack(curves)
    # Every path sample lies on the exported curves, and every curve point on the path.
    d_samples, _ = cKDTree(dense).query(path_xy)
    assert d_samples.max() < 0.01
    exact = exact_position(np.linspace(0.0, LENGTH_M, 20_000))
    d_curve, _ = cKDTree(exact).query(dense)
    assert d_curve.max() < 0.01


def test_evaluators_agree():
    # The de Boor oracle agrees with scipy on a textbook clamped cubic, weights 1.
    knots = [0, 0, 0, 0, 0.3, 0.7, 1, 1, 1, 1]
    cps = np.array([[0, 0], [1, 2], [3, 3], [4, 0], [6, 1], [7, 3]], float)
    ref = BSpline(np.array(knots, float), cps, 3)
    for u in np.linspace(0, 1, 23):
        assert de_boor_rational(knots, cps, np.ones(6), 3, u) == pytest.approx(ref(u), abs=1e-12)
    # And a weighted quadratic is an exact circle arc (the classic NURBS quarter circle).
    w = [1.0, math.sqrt(0.5), 1.0]
    for u in np.linspace(0, 1, 11):
        x, y = de_boor_rational([0, 0, 0, 1, 1, 1], [[1, 0], [1, 1], [0, 1]], w, 2, u)
        assert math.hypot(x, y) == pytest.approx(1.0, abs=1e-12)


def test_max_speed_per_edge_bounds_the_profile(plan):
    order = plan_to_order(plan, timestamp=WHEN)
    v = np.array([p["v"] for p in plan["path"]])
    path_xy = np.array([[p["x"], p["y"]] for p in plan["path"]])
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(path_xy, axis=0).T))))
    bounds = np.cumsum([0.0] + [e["length"] for e in order["edges"]])
    assert bounds[-1] == pytest.approx(LENGTH_M, abs=1e-3)
    arc_mid = STRAIGHT_1_M + 0.25 * math.pi * 2.0
    for k, e in enumerate(order["edges"]):
        on = (s >= bounds[k] - 1e-9) & (s <= bounds[k + 1] + 1e-9)
        assert e["maxSpeed"] >= v[on].max() - 1e-12
        assert e["maxSpeed"] == pytest.approx(v[on].max(), abs=1e-3)
        if bounds[k] <= arc_mid <= bounds[k + 1]:
            # The curve's speed limit shows up as a slower edge than the straights.
            assert e["maxSpeed"] < V_ARC_MPS + 0.25
    speeds = [e["maxSpeed"] for e in order["edges"]]
    assert max(speeds) == pytest.approx(2.0, abs=1e-3)
    assert len(set(speeds)) > 2


def test_base_and_horizon_and_inner_theta(plan, shared_dir):
    opts = Vda5050Options(base_nodes=3, theta_on_inner_nodes=False)
    order = plan_to_order(plan, timestamp=WHEN, options=opts)
    assert list(validator(shared_dir, "2.1").iter_errors(order)) == []
    assert order_rule_violations(order) == []
    assert [n["released"] for n in order["nodes"][:4]] == [True, True, True, False]
    # The edge into the last base node is released; the one leaving it is horizon.
    assert [e["released"] for e in order["edges"][:3]] == [True, True, False]
    thetas = ["theta" in n["nodePosition"] for n in order["nodes"]]
    assert thetas[0] and thetas[-1] and not any(thetas[1:-1])
    with pytest.raises(ExportError, match="base_nodes"):
        Vda5050Options(base_nodes=0)


def test_rule_checker_catches_broken_orders(plan):
    good = plan_to_order(plan, timestamp=WHEN)
    mutations = {
        "edge count": lambda o: o["edges"].pop(),
        "sequence": lambda o: o["nodes"][1].update(sequenceId=3),
        "start node": lambda o: o["edges"][1].update(startNodeId="n9"),
        "knot count": lambda o: o["edges"][0]["trajectory"]["knotVector"].pop(2),
        "knot order": lambda o: o["edges"][0]["trajectory"]["knotVector"].__setitem__(4, 0.99),
        "knot range": lambda o: o["edges"][0]["trajectory"]["knotVector"].__setitem__(-1, 1.5),
        "weight": lambda o: o["edges"][0]["trajectory"]["controlPoints"][1].update(weight=0.0),
        "endpoint": lambda o: o["edges"][0]["trajectory"]["controlPoints"][0].update(x=9.0),
        "horizon": lambda o: o["nodes"][0].update(released=False),
    }
    for name, mutate in mutations.items():
        bad = copy.deepcopy(good)
        mutate(bad)
        assert order_rule_violations(bad), name


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda p: p.update(status="no_path"), "status"),
        (lambda p: p.update(path=p["path"][:1]), "at least two"),
        (lambda p: p["path"][3].update(x=float("nan")), "non-finite"),
        (lambda p: p["path"][3].pop("yaw"), "lacks yaw"),
        (lambda p: p["path"][3].update(t=-1.0), "non-decreasing"),
    ],
)
def test_bad_plans_raise_export_error(plan, change, match):
    bad = copy.deepcopy(plan)
    change(bad)
    with pytest.raises(ExportError, match=match):
        plan_to_order(bad, timestamp=WHEN)


def test_bad_options_raise_export_error():
    with pytest.raises(ExportError, match="version"):
        Vda5050Options(version="4.0")
    with pytest.raises(ExportError, match="speed_step_mps"):
        Vda5050Options(speed_step_mps=0.0)
    with pytest.raises(ExportError, match="timezone"):
        plan_to_order(synthetic_plan(), timestamp=datetime(2026, 1, 1))  # noqa: DTZ001


@st.composite
def random_paths(draw):
    n = draw(st.integers(min_value=2, max_value=60))
    heading = draw(st.floats(-math.pi, math.pi))
    turn = draw(st.lists(st.floats(-0.3, 0.3), min_size=n - 1, max_size=n - 1))
    steps = draw(st.lists(st.floats(0.01, 0.2), min_size=n - 1, max_size=n - 1))
    speeds = draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n))
    yaw0 = draw(st.floats(-10.0, 10.0))
    xy = [(draw(st.floats(-50, 50)), draw(st.floats(-50, 50)))]
    for d, ds in zip(turn, steps, strict=True):
        heading += d
        xy.append((xy[-1][0] + ds * math.cos(heading), xy[-1][1] + ds * math.sin(heading)))
    t = np.concatenate(([0.0], np.cumsum(steps) / 0.5))
    path = [
        {"t": float(t[i]), "x": x, "y": y, "yaw": yaw0 + 0.05 * i, "v": speeds[i]}
        for i, (x, y) in enumerate(xy)
    ]
    return {"status": "ok", "path": path}


@settings(max_examples=40, deadline=None)
@given(random_paths(), st.sampled_from(list(VERSIONS)))
def test_random_paths_keep_every_rule(plan, version):
    order = plan_to_order(plan, timestamp=WHEN, options=Vda5050Options(version=version))
    assert order_rule_violations(order) == []
    first, last = plan["path"][0], plan["path"][-1]
    assert order["nodes"][0]["nodePosition"]["x"] == first["x"]
    assert order["nodes"][-1]["nodePosition"]["y"] == last["y"]
    total = sum(e["length"] for e in order["edges"])
    xy = np.array([[p["x"], p["y"]] for p in plan["path"]])
    assert total == pytest.approx(np.hypot(*np.diff(xy, axis=0).T).sum(), rel=1e-9)


def test_plan_spline_is_cut_exactly_at_the_nodes():
    from tests.api.synthetic_plan import exact_nurbs

    plan = synthetic_plan()
    plan["spline"] = exact_nurbs()
    order = plan_to_order(plan, timestamp=WHEN)
    assert order_rule_violations(order) == []
    exact = exact_position(np.linspace(0.0, LENGTH_M, 200_000))
    tree = cKDTree(exact)
    weights = []
    for k, e in enumerate(order["edges"]):
        traj = e["trajectory"]
        assert traj["degree"] == 2
        weights += [cp["weight"] for cp in traj["controlPoints"]]
        curve = edge_curve(e, n=300)
        # On the closed-form path to the resolution of the dense reference (~0.06 mm).
        assert tree.query(curve)[0].max() < 1e-4
        start = order["nodes"][k]["nodePosition"]
        assert curve[0] == pytest.approx([start["x"], start["y"]], abs=1e-9)
    # The arc's rational weight cos 45° survives the cutting.
    assert any(abs(w - math.sqrt(0.5)) < 0.2 and w != 1.0 for w in weights)


def test_plan_spline_off_the_path_falls_back_to_fitting():
    from tests.api.synthetic_plan import exact_nurbs

    plan = synthetic_plan()
    shifted = exact_nurbs()
    for cp in shifted["controlPoints"]:
        cp["y"] += 1.0
    plan["spline"] = shifted
    order = plan_to_order(plan, timestamp=WHEN)
    assert all(
        cp["weight"] == 1.0 for e in order["edges"] for cp in e["trajectory"]["controlPoints"]
    )
    path_xy = np.array([[p["x"], p["y"]] for p in plan["path"]])
    dense = np.vstack([edge_curve(e) for e in order["edges"]])
    assert cKDTree(dense).query(path_xy)[0].max() < 0.01


def test_malformed_plan_spline_is_an_export_error():
    from tests.api.synthetic_plan import exact_nurbs

    plan = synthetic_plan()
    plan["spline"] = exact_nurbs()
    plan["spline"]["knotVector"].pop()
    with pytest.raises(ExportError, match="knots = control points"):
        plan_to_order(plan, timestamp=WHEN)


@pytest.fixture(scope="module")
def real_plan():
    """A plan of the real pipeline on the bundled example warehouse (corner to corner)."""
    plan_mod = pytest.importorskip("planner.pipeline")
    from planner.maps import load_example

    result = plan_mod.plan(load_example(), (3.02, 2.46, 0.0), (56.98, 37.49, 0.0)).to_dict()
    assert result["status"] == "ok", result.get("reason")
    return json.loads(json.dumps(result))  # exactly what the store keeps


@pytest.mark.parametrize("version", list(VERSIONS))
def test_real_plan_order_is_valid(shared_dir, real_plan, version):
    order = plan_to_order(real_plan, timestamp=WHEN, options=Vda5050Options(version=version))
    errors = list(validator(shared_dir, version).iter_errors(order))
    assert errors == [], [e.message for e in errors][:5]
    assert order_rule_violations(order) == []
    start, goal = order["nodes"][0]["nodePosition"], order["nodes"][-1]["nodePosition"]
    assert (start["x"], start["y"]) == pytest.approx((3.02, 2.46), abs=1e-3)
    assert (goal["x"], goal["y"]) == pytest.approx((56.98, 37.49), abs=1e-3)


def test_real_plan_edges_lie_on_the_plans_spline(real_plan):
    order = plan_to_order(real_plan, timestamp=WHEN)
    spline = real_plan["nurbs"]
    assert all(e["trajectory"]["degree"] == spline["degree"] for e in order["edges"])
    cps = np.array([[c["x"], c["y"]] for c in spline["controlPoints"]])
    w = np.array([c["weight"] for c in spline["controlPoints"]])
    # The whole curve by scipy in homogeneous coordinates (agreement with de Boor is tested above).
    hom = BSpline(np.array(spline["knotVector"]), np.c_[cps * w[:, None], w], spline["degree"])
    h = hom(np.linspace(0, 1, 20_000))
    whole = h[:, :2] / h[:, 2:3]
    pieces = np.vstack([edge_curve(e, n=200) for e in order["edges"]])
    # The pieces are the plan's own curve ...
    assert distance_to_polyline(pieces, whole).max() < 1e-4
    # ... which passes through the plan's samples (rounded to 0.1 mm in the plan dict).
    path_xy = np.array([[p["x"], p["y"]] for p in real_plan["path"]])
    assert distance_to_polyline(path_xy, pieces).max() < 2e-3
    assert max(e["maxSpeed"] for e in order["edges"]) == pytest.approx(
        max(p["v"] for p in real_plan["path"]), abs=1e-3
    )


@st.composite
def clamped_nurbs(draw):
    degree = draw(st.integers(1, 5))
    m = draw(st.integers(degree + 1, degree + 8))
    inner = sorted(
        draw(st.lists(st.floats(0.01, 0.99), min_size=m - degree - 1, max_size=m - degree - 1))
    )
    knots = np.array([0.0] * (degree + 1) + inner + [1.0] * (degree + 1))
    cps = np.array(
        draw(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=m, max_size=m))
    )
    weights = np.array(draw(st.lists(st.floats(0.2, 5.0), min_size=m, max_size=m)))
    cuts = set(draw(st.lists(st.floats(0.02, 0.98), min_size=1, max_size=4)))
    if inner and draw(st.booleans()):
        cuts.add(draw(st.sampled_from(inner)))  # a cut on an existing knot
    cuts = sorted(cuts)
    return EdgeNurbs(degree, knots, cps, weights), np.array(cuts)


@settings(max_examples=60, deadline=None)
@given(clamped_nurbs())
def test_split_nurbs_reproduces_the_curve(case):
    nurbs, cuts = case
    gap = np.abs(nurbs.knots[:, None] - cuts[None, :])
    if np.any((gap > 0) & (gap < 1e-9)) or np.any(np.diff(cuts) < 1e-6):
        return  # a cut a hair's breadth from a knot or another cut is ill-conditioned
    _, mult = np.unique(nurbs.knots[nurbs.degree + 1 : -nurbs.degree - 1], return_counts=True)
    if np.any(mult > nurbs.degree):
        # An interior knot repeated degree + 1 times makes the curve jump there: not a trajectory.
        with pytest.raises(ExportError, match="discontinuous"):
            split_nurbs(nurbs, cuts)
        return
    pieces = split_nurbs(nurbs, cuts)
    bounds = np.concatenate(([0.0], cuts, [1.0]))
    assert len(pieces) == len(cuts) + 1
    for piece, a, b in zip(pieces, bounds[:-1], bounds[1:], strict=True):
        assert len(piece.knots) == len(piece.control_points_m) + piece.degree + 1
        assert piece.knots[0] == 0.0 and piece.knots[-1] == 1.0
        assert np.all(np.diff(piece.knots) >= 0) and np.all(piece.weights > 0)
        for x in np.linspace(0.0, 1.0, 7):
            got = de_boor_rational(
                piece.knots, piece.control_points_m, piece.weights, piece.degree, x
            )
            want = de_boor_rational(
                nurbs.knots, nurbs.control_points_m, nurbs.weights, nurbs.degree, a + (b - a) * x
            )
            assert got == pytest.approx(want, abs=1e-7 * (1 + np.abs(want).max()))
