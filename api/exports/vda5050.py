"""VDA 5050 order export of a plan (protocol 2.0, 2.1 and 3.0 shapes).

The chosen path becomes a chain of nodes and edges. Edges are cut where the planned speed band
changes, so each edge can carry its own ``maxSpeed`` (``maximumSpeed`` in 3.0): the largest planned
speed on it, which the closed-loop verification has shown to be safe. Each edge carries its
geometry as a NURBS ``trajectory`` (clamped cubic B-spline fitted to the edge's path samples,
weights 1, knots in [0, 1]). The first and last node carry the start and goal heading ``theta``;
inner nodes carry the planned heading too, because the verified plan prescribes the heading
everywhere (an omnidirectional vehicle's yaw is not implied by its path).

When the plan carries its spline as a NURBS (``plan["spline"]``, the ``Nurbs.to_dict()`` form of
``planner.path.splines``), the edges' trajectories are that very curve cut at the nodes by knot
insertion, so they reproduce it exactly; otherwise each edge's samples are fitted.

Sequence ids follow the spec: nodes 0, 2, 4, …; edges 1, 3, 5, …; edges = nodes − 1.
The tests hold these and the other rules the official JSON schemas leave out
(``tests/api/export_rules.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np
from scipy.interpolate import BSpline, make_splprep
from scipy.optimize import minimize_scalar

from api.exports.samples import ExportError, PathSamples, path_samples, wrap_angle

SUPPORTED_VERSIONS = ("2.0.0", "2.1.0", "3.0.0")
_VERSION_ALIASES = {"2": "2.0.0", "2.0": "2.0.0", "2.1": "2.1.0", "3": "3.0.0", "3.0": "3.0.0"}


def normalise_version(version: str) -> str:
    """``"2.0" | "2.1" | "3.0"`` (or the full ``x.y.z``) → ``"2.0.0" | "2.1.0" | "3.0.0"``.

    Raises:
        ExportError: for any other version.
    """
    full = _VERSION_ALIASES.get(version, version)
    if full not in SUPPORTED_VERSIONS:
        raise ExportError(
            f"VDA 5050 version {version!r} is not supported; use one of 2.0, 2.1, 3.0"
        )
    return full


@dataclass(frozen=True)
class Vda5050Options:
    """How to shape the order.

    Attributes:
        version: protocol version, ``2.0.0``, ``2.1.0`` or ``3.0.0`` (short forms accepted).
        manufacturer, serial_number: the vehicle the order is addressed to.
        map_id: ``mapId`` of every node position.
        order_id: ``orderId``; ``None`` → ``"omniplan-<plan id>"`` or ``"omniplan"``.
        order_update_id, header_id: message counters (the caller owns them).
        speed_step_mps: width of a speed band (m/s); an edge ends where the planned speed moves
            into another band.
        min_edge_length_m: edges shorter than this (m) are merged into a neighbour, so that an
            acceleration ramp does not explode into many tiny edges.
        fit_tolerance_m: RMS tolerance (m) of each edge's NURBS to the path samples.
        degree: NURBS degree of the edges' trajectories (at most; short edges get a lower one),
            e.g. 3 or 5 as a vehicle's factsheet allows. ``None``: the plan's own spline cut
            at the nodes (exact) when it has one, else cubic fits. A given degree is honoured:
            a plan spline of another degree is refitted per edge.
        allowed_deviation_xy_m: node ``allowedDeviationXY`` (m); ``None`` omits it.
        allowed_deviation_theta_rad: node ``allowedDeviationTheta`` (rad); ``None`` omits it.
        theta_on_inner_nodes: give inner nodes the planned heading too (the verified plan fixes
            it everywhere); ``False`` leaves the vehicle free between start and goal.
        base_nodes: how many nodes (from the first) are released (the base); the rest and the
            edges between them form the horizon. ``None`` releases the whole order.
    """

    version: str = "2.1.0"
    manufacturer: str = "omniplan"
    serial_number: str = "omni-01"
    map_id: str = "map"
    order_id: str | None = None
    order_update_id: int = 0
    header_id: int = 0
    speed_step_mps: float = 0.25
    min_edge_length_m: float = 0.5
    fit_tolerance_m: float = 0.002
    degree: int | None = None
    allowed_deviation_xy_m: float | None = 0.1
    allowed_deviation_theta_rad: float | None = 0.1
    theta_on_inner_nodes: bool = True
    base_nodes: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "version", normalise_version(self.version))
        checks = {
            "base_nodes": self.base_nodes is None or self.base_nodes >= 1,
            "speed_step_mps": self.speed_step_mps > 0,
            "min_edge_length_m": self.min_edge_length_m >= 0,
            "fit_tolerance_m": self.fit_tolerance_m > 0,
            "degree": self.degree is None or 1 <= self.degree <= 5,
            "order_update_id": self.order_update_id >= 0,
            "header_id": self.header_id >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ExportError(f"VDA 5050 option {name}={getattr(self, name)!r} is out of range")


@dataclass(frozen=True)
class EdgeNurbs:
    """A clamped B-spline (all weights 1) of one edge.

    Attributes:
        degree: polynomial degree p.
        knots: knot vector in [0, 1], clamped. Shape (M + p + 1,).
        control_points_m: control points (m). Shape (M, 2).
        weights: NURBS weights (all 1: the fit is polynomial). Shape (M,).
    """

    degree: int
    knots: np.ndarray
    control_points_m: np.ndarray
    weights: np.ndarray


def split_by_speed_band(
    samples: PathSamples,
    speed_step_mps: float,
    min_edge_length_m: float,
    limits_mps: np.ndarray | None = None,
) -> list[tuple[int, int]]:
    """Cut the path into edges where the planned speed changes band (or the site's speed limit
    ``limits_mps`` per sample changes).

    Returns:
        Inclusive sample index ranges ``(i0, i1)``, consecutive ones sharing their end sample
        (``i1`` of one is ``i0`` of the next); together they cover every sample.
    """
    n = len(samples)
    # Band 0 (standing) is folded into band 1 so the start and stop do not form edges of their own.
    band = np.maximum(1, np.ceil(samples.v_mps / speed_step_mps - 1e-9)).astype(int)
    change = np.diff(band) != 0
    if limits_mps is not None:
        change |= limits_mps[1:] != limits_mps[:-1]  # inf − inf is NaN: compare, no diff
    cuts = [0, *(np.flatnonzero(change) + 1).tolist(), n - 1]
    cuts = sorted(set(cuts))
    ranges = [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    s = samples.s_m

    def length(r: tuple[int, int]) -> float:
        return float(s[r[1]] - s[r[0]])

    # Merge the shortest too-short edge into its shorter neighbour until none is left.
    while len(ranges) > 1:
        lengths = [length(r) for r in ranges]
        k = int(np.argmin(lengths))
        if lengths[k] >= min_edge_length_m:
            break
        if k == 0:
            j = 1
        elif k == len(ranges) - 1:
            j = k - 1
        else:
            j = k - 1 if lengths[k - 1] <= lengths[k + 1] else k + 1
        lo, hi = min(k, j), max(k, j)
        ranges[lo : hi + 1] = [(ranges[lo][0], ranges[hi][1])]
    return ranges


def fit_edge_nurbs(points_m: np.ndarray, tolerance_m: float, degree: int = 3) -> EdgeNurbs:
    """A clamped B-spline through ``points_m`` (chord-length parameter scaled to [0, 1]).

    The end control points are the exact end samples, so consecutive edges meet at their node.

    Args:
        points_m: path samples of one edge (m). Shape (K, 2), K ≥ 2.
        tolerance_m: RMS distance the fit may keep from the samples (m).
        degree: highest degree to use; lowered to K − 1 for short edges.
    """
    pts = np.asarray(points_m, dtype=float)
    keep = np.concatenate(([True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9))
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise ExportError("an edge of the path has zero length")
    chord = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    u = chord / chord[-1]
    k = min(degree, pts.shape[0] - 1)
    if k == 1 or pts.shape[0] == k + 1:
        # Too few samples to smooth: the interpolating Bézier/polyline through them.
        spline, _ = make_splprep([pts[:, 0], pts[:, 1]], u=u, k=k, s=0)
    else:
        # Heavy end weights pin the curve's ends to the nodes before the exact snap below.
        w = np.ones(pts.shape[0])
        w[[0, -1]] = 100.0
        spline, _ = make_splprep(
            [pts[:, 0], pts[:, 1]], u=u, w=w, k=k, s=pts.shape[0] * tolerance_m**2
        )
    control = np.array(spline.c, dtype=float).reshape(-1, 2)
    control[0], control[-1] = pts[0], pts[-1]
    knots = np.clip(np.asarray(spline.t, dtype=float), 0.0, 1.0)
    knots[: k + 1], knots[-(k + 1) :] = 0.0, 1.0
    return EdgeNurbs(
        degree=int(spline.k),
        knots=knots,
        control_points_m=control,
        weights=np.ones(control.shape[0]),
    )


def plan_nurbs(plan: Mapping) -> EdgeNurbs | None:
    """The plan's own spline as a NURBS (``plan["spline"]`` or ``plan["nurbs"]``), if it has one.

    Accepts the VDA-shaped ``{"degree", "knotVector", "controlPoints": [{x, y, weight}]}`` of
    ``Nurbs.to_dict()`` and the field form ``{"degree", "knots", "control_points", "weights"}``.

    Raises:
        ExportError: a spline is present but malformed (knot count, order, non-finite values).
    """
    raw = plan.get("spline") or plan.get("nurbs")
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise ExportError("the plan's 'spline' must be an object")
    try:
        degree = int(raw.get("degree", 1))
        knots = np.asarray(raw.get("knotVector", raw.get("knots")), dtype=float)
        if "controlPoints" in raw:
            cps = raw["controlPoints"]
            control = np.asarray([[c["x"], c["y"]] for c in cps], dtype=float)
            weights = np.asarray([c.get("weight", 1.0) for c in cps], dtype=float)
        else:
            control = np.asarray(raw["control_points"], dtype=float).reshape(-1, 2)
            weights = np.asarray(raw.get("weights", np.ones(len(control))), dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportError(f"the plan's spline is malformed: {exc}") from exc
    m = control.shape[0]
    if (
        degree < 1
        or knots.ndim != 1
        or knots.shape[0] != m + degree + 1
        or weights.shape != (m,)
        or not np.all(np.isfinite(knots))
        or not np.all(np.isfinite(control))
        or np.any(np.diff(knots) < 0.0)
        or np.any(weights <= 0.0)
    ):
        raise ExportError(
            "the plan's spline is malformed: need knots = control points + degree + 1, "
            "non-decreasing, finite values and positive weights"
        )
    return EdgeNurbs(degree=degree, knots=knots, control_points_m=control, weights=weights)


def _homogeneous(nurbs: EdgeNurbs) -> BSpline:
    """The NURBS as a polynomial B-spline in homogeneous coordinates (w x, w y, w)."""
    w = nurbs.weights[:, None]
    return BSpline(nurbs.knots, np.hstack([nurbs.control_points_m * w, w]), nurbs.degree)


def _locate(curve: BSpline, points_m: np.ndarray, tolerance_m: float) -> np.ndarray | None:
    """Parameters of ``points_m`` (in path order) on the rational curve, or None if off it.

    Shape (K,). The search is monotone: each point is looked for after the previous one.
    """
    u0, u1 = float(curve.t[curve.k]), float(curve.t[-curve.k - 1])
    grid = np.linspace(u0, u1, max(2000, 20 * len(curve.t)))
    h = curve(grid)
    xy = h[:, :2] / h[:, 2:3]

    def dist(u: float, p: np.ndarray) -> float:
        q = curve(u)
        return float(np.hypot(q[0] / q[2] - p[0], q[1] / q[2] - p[1]))

    out = np.empty(points_m.shape[0])
    lo = 0
    step = grid[1] - grid[0]
    for k, p in enumerate(points_m):
        d = np.hypot(xy[lo:, 0] - p[0], xy[lo:, 1] - p[1])
        i = lo + int(np.argmin(d))
        a, b = max(u0, grid[i] - step), min(u1, grid[i] + step)
        best = minimize_scalar(
            dist, bounds=(a, b), args=(p,), method="bounded", options={"xatol": 1e-12}
        )
        u = float(best.x) if best.fun < dist(grid[i], p) else float(grid[i])
        if min(best.fun, dist(grid[i], p)) > tolerance_m:
            return None
        out[k] = u
        lo = i
    out[0], out[-1] = u0, u1
    return out if np.all(np.diff(out) > 0.0) else None


def _insert_knot(t: np.ndarray, c: np.ndarray, degree: int, u: float) -> tuple:
    """Insert ``u`` once into the B-spline (t, c) by Boehm's algorithm; the curve is unchanged.

    ``t`` has shape (N + p + 1,), ``c`` shape (N, D); returns shapes (N + p + 2,) and (N + 1, D).
    ``u`` must lie inside the domain [t[p], t[-p-1]).
    """
    p = degree
    k = int(np.searchsorted(t, u, side="right")) - 1  # span: t[k] <= u < t[k+1]
    s = int(np.count_nonzero(t == u))
    i = np.arange(k - p + 1, k - s + 1)
    # t[i] <= u < t[k+1] <= t[i+p] on this range, so the denominators are positive.
    alpha = ((u - t[i]) / (t[i + p] - t[i]))[:, None]
    blended = alpha * c[i] + (1.0 - alpha) * c[i - 1]
    c_new = np.vstack([c[: k - p + 1], blended, c[k - s :]])
    return np.insert(t, k + 1, u), c_new


def split_nurbs(nurbs: EdgeNurbs, cuts_u: np.ndarray) -> list[EdgeNurbs]:
    """Cut a clamped NURBS at the interior parameters ``cuts_u`` (increasing) by knot insertion.

    Each cut is raised to multiplicity ``degree`` (Boehm's algorithm in homogeneous
    coordinates), where the curve passes through a control point; each piece is the same curve
    over its parameter interval, re-clamped and with its knots rescaled to [0, 1], and keeps
    ``len(knots) == control points + degree + 1``. Consecutive pieces share their end control
    point. Exact up to rounding, also for repeated knots and repeated control points.

    Raises:
        ExportError: a cut outside the open domain of the curve, cuts not increasing, or an
            interior knot of multiplicity above ``degree`` (the curve would jump there).
    """
    p = nurbs.degree
    t = np.asarray(nurbs.knots, dtype=float)
    w = np.asarray(nurbs.weights, dtype=float)[:, None]
    c = np.hstack([np.asarray(nurbs.control_points_m, dtype=float) * w, w])
    u0, u1 = float(t[p]), float(t[-p - 1])
    cuts = np.asarray(cuts_u, dtype=float).ravel()
    values, counts = np.unique(t[p + 1 : -p - 1], return_counts=True)
    if np.any(counts > p):
        # Multiplicity p + 1 inside the domain makes the curve jump: no trajectory has that.
        jump = values[counts > p].tolist()
        raise ExportError(
            f"the NURBS is discontinuous at u = {jump} (an interior knot repeated more than "
            f"degree = {p} times); a trajectory must be a continuous curve"
        )
    if cuts.size and (cuts[0] <= u0 or cuts[-1] >= u1 or np.any(np.diff(cuts) <= 0.0)):
        raise ExportError(
            f"NURBS cuts must increase strictly inside ({u0}, {u1}); got {cuts.tolist()}"
        )
    for u in cuts:
        # A cut within rounding of an existing knot is that knot: no sliver span.
        near = t[np.abs(t - u) <= 1e-14 * max(1.0, abs(u))]
        u = float(near[0]) if near.size else float(u)
        for _ in range(p - int(np.count_nonzero(t == u))):
            t, c = _insert_knot(t, c, p, u)
    bounds = [u0, *(float(t[np.argmin(np.abs(t - u))]) for u in cuts), u1]
    pieces = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        # The curve on [a, b) uses control points from (last index of a) - p to
        # (first index of b) - 1; with multiplicity >= p at both ends they are its end points.
        first = int(np.searchsorted(t, a, side="right")) - 1 - p
        last = int(np.searchsorted(t, b, side="left")) - 1
        inner = t[(t > a) & (t < b)]
        knots = np.concatenate(([a] * (p + 1), inner, [b] * (p + 1)))
        knots = np.clip((knots - a) / (b - a), 0.0, 1.0)
        knots[: p + 1], knots[-(p + 1) :] = 0.0, 1.0
        h = c[first : last + 1]
        pieces.append(
            EdgeNurbs(
                degree=p,
                knots=knots,
                control_points_m=h[:, :2] / h[:, 2:3],
                weights=h[:, 2].copy(),
            )
        )
    return pieces


def edge_trajectories(
    plan: Mapping, samples: PathSamples, ranges: list[tuple[int, int]], opts: Vda5050Options
) -> list[EdgeNurbs]:
    """One NURBS per edge: pieces of the plan's own spline when it has one that passes through
    the path's nodes (within ``10 × fit_tolerance_m``), else a fit to each edge's samples."""
    nurbs = plan_nurbs(plan)
    if nurbs is not None and opts.degree in (None, nurbs.degree):
        node_idx = [ranges[0][0], *(r[1] for r in ranges)]
        curve = _homogeneous(nurbs)
        u = _locate(curve, samples.xy_m[node_idx], 10.0 * opts.fit_tolerance_m)
        if u is not None:
            pieces = split_nurbs(nurbs, u[1:-1])
            # The nodes are the path's samples: pin each piece's ends to them exactly.
            for piece, (i0, i1) in zip(pieces, ranges, strict=True):
                piece.control_points_m[0] = samples.xy_m[i0]
                piece.control_points_m[-1] = samples.xy_m[i1]
            return pieces
    return [
        fit_edge_nurbs(samples.xy_m[i0 : i1 + 1], opts.fit_tolerance_m, opts.degree or 3)
        for i0, i1 in ranges
    ]


def _round_up(x: float, digits: int = 3) -> float:
    scale = 10.0**digits
    return math.ceil(x * scale - 1e-9) / scale


def format_timestamp(when: datetime) -> str:
    """ISO 8601 in UTC as the spec writes it: ``YYYY-MM-DDTHH:mm:ss.ffZ``."""
    if when.tzinfo is None:
        raise ExportError("the order timestamp must be timezone-aware")
    utc = when.astimezone(UTC)
    return utc.strftime("%Y-%m-%dT%H:%M:%S.") + f"{utc.microsecond // 10_000:02d}Z"


def plan_to_order(
    plan: Mapping,
    *,
    timestamp: datetime,
    options: Vda5050Options | None = None,
    speed_limits_mps: np.ndarray | None = None,
) -> dict:
    """The VDA 5050 order (JSON dict) that drives ``plan``'s chosen path.

    Args:
        plan: a stored plan (``PlanResult.to_dict()``, optionally with ``"id"``).
        timestamp: the message time (timezone-aware); passed in so the export stays pure.
        options: order shape; default :class:`Vda5050Options` (version 2.1.0).
        speed_limits_mps: the site's speed limit at each of the plan's path samples (inf where
            none), Shape (N,): edges are cut where it changes and an edge's ``maxSpeed`` is
            never above the least limit on it.

    Raises:
        ExportError: the plan is not ``ok`` or its path cannot be parsed.
    """
    opts = options or Vda5050Options()
    samples = path_samples(plan)
    limits = None
    if speed_limits_mps is not None:
        limits = np.asarray(speed_limits_mps, float).reshape(-1)
        if limits.shape[0] != len(samples):
            raise ExportError("speed_limits_mps needs one limit per path sample")
    ranges = split_by_speed_band(samples, opts.speed_step_mps, opts.min_edge_length_m, limits)
    v3 = opts.version.startswith("3.")
    node_indices = [ranges[0][0], *(r[1] for r in ranges)]
    nodes = [
        _node(k, samples, idx, opts, v3, last=k == len(node_indices) - 1)
        for k, idx in enumerate(node_indices)
    ]
    trajectories = edge_trajectories(plan, samples, ranges, opts)
    edges = [
        _edge(k, samples, r, nurbs, nodes, opts, v3, limits)
        for k, (r, nurbs) in enumerate(zip(ranges, trajectories, strict=True))
    ]
    plan_id = plan.get("id")
    order_id = opts.order_id or (f"omniplan-{plan_id}" if plan_id is not None else "omniplan")
    return {
        "headerId": opts.header_id,
        "timestamp": format_timestamp(timestamp),
        "version": opts.version,
        "manufacturer": opts.manufacturer,
        "serialNumber": opts.serial_number,
        "orderId": str(order_id),
        "orderUpdateId": opts.order_update_id,
        "nodes": nodes,
        "edges": edges,
    }


def _node(
    k: int, samples: PathSamples, idx: int, opts: Vda5050Options, v3: bool, last: bool
) -> dict:
    x, y = samples.xy_m[idx]
    position: dict = {"x": float(x), "y": float(y)}
    if k == 0 or last or opts.theta_on_inner_nodes:
        position["theta"] = wrap_angle(samples.yaw_rad[idx])
    position["mapId"] = opts.map_id
    if opts.allowed_deviation_xy_m is not None:
        d = float(opts.allowed_deviation_xy_m)
        if v3:
            position["allowedDeviationXY"] = {"a": d, "b": d, "theta": 0.0}
        else:
            # 2.0 spells it "allowedDeviationXy"; 2.1 fixed the case.
            key = "allowedDeviationXy" if opts.version == "2.0.0" else "allowedDeviationXY"
            position[key] = d
    if opts.allowed_deviation_theta_rad is not None:
        position["allowedDeviationTheta"] = float(opts.allowed_deviation_theta_rad)
    node = {
        "nodeId": f"n{k}",
        "sequenceId": 2 * k,
        "released": opts.base_nodes is None or k < opts.base_nodes,
        "nodePosition": position,
        "actions": [],
    }
    description = "goal" if last else ("start" if k == 0 else None)
    if description is not None:
        node["nodeDescriptor" if v3 else "nodeDescription"] = description
    return node


def _edge(
    k: int,
    samples: PathSamples,
    index_range: tuple[int, int],
    nurbs: EdgeNurbs,
    nodes: list[dict],
    opts: Vda5050Options,
    v3: bool,
    limits: np.ndarray | None = None,
) -> dict:
    i0, i1 = index_range
    sl = slice(i0, i1 + 1)
    max_speed = _round_up(float(np.max(samples.v_mps[sl])))
    if limits is not None and np.isfinite(np.min(limits[sl])):
        # Rounded down: the zone's limit is a rule, not a figure to round up past.
        max_speed = min(max_speed, math.floor(float(np.min(limits[sl])) * 1000.0) / 1000.0)
    max_rotation = float(np.max(np.abs(samples.omega_radps[sl])))
    yaw = samples.yaw_rad[sl]
    edge: dict = {
        "edgeId": f"e{k}",
        "sequenceId": 2 * k + 1,
        # An edge is in the base when the node it leads to is.
        "released": opts.base_nodes is None or k + 1 < opts.base_nodes,
        "actions": [],
        "length": float(samples.s_m[i1] - samples.s_m[i0]),
        "trajectory": {
            "degree": nurbs.degree,
            "knotVector": nurbs.knots.tolist(),
            "controlPoints": [
                {"x": float(px), "y": float(py), "weight": float(w)}
                for (px, py), w in zip(nurbs.control_points_m, nurbs.weights, strict=True)
            ],
        },
    }
    if float(np.ptp(yaw)) < 1e-3:
        # A constant heading is a global orientation the vehicle keeps on the whole edge.
        edge["orientation"] = wrap_angle(float(np.mean(yaw)))
        edge["orientationType"] = "GLOBAL"
    if v3:
        edge["maximumSpeed"] = max_speed
        edge["reachOrientationBeforeEntering"] = False
    else:
        edge["startNodeId"] = nodes[k]["nodeId"]
        edge["endNodeId"] = nodes[k + 1]["nodeId"]
        edge["maxSpeed"] = max_speed
        edge["rotationAllowed"] = max_rotation > 1e-6
    if max_rotation > 1e-6:
        edge["maxRotationSpeed"] = _round_up(max_rotation)
    return edge
