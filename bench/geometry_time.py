"""Path geometry for time: verified traversal time of three plans per query, in one run.

On the bundled example map (seed vehicle) and the Nav2 warehouse (seed vehicle and a small one,
side 0.6 m), for a dozen seeded random queries per map:

* **skeleton**: today's plans, ``geometry="clearance"`` (the medial-axis route's spline);
* **naive shortcut** (the baseline, built here): each candidate's route replaced by the taut
  string inside its corridor (the union of the route's maximal discs) shrunk 0.12 m from the
  territory edge: a visibility graph over the corridor's reflex vertices, shortest path by
  Dijkstra; then the same pipeline (spline with the 0.1 m margin, profiles, verification);
* **optimised**: ``geometry="time"`` (``planner.path.optimise``).

Goals (issue 18): the optimised verified time at or below the naive shortcut's profile lower bound
(the best candidate's T_lb) on the median, ≤ 1.00×; and ≤ 0.90× of the skeleton plans' verified
time on the Nav2 warehouse. Also reported: plan latency with and without the optimisation (CPU
time, same queries), and which band search gains most per unit of compute (taut string alone
against the stiffness search, coarse profile time gained per CPU second).

    python bench/geometry_time.py [--queries 12] [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402

import planner.graph.stage as graph_stage  # noqa: E402
import planner.speed.stage as speed_stage  # noqa: E402
from dynamics.vehicle import Vehicle  # noqa: E402
from planner.graph.candidates import find_candidates  # noqa: E402
from planner.maps import load_example, load_map  # noqa: E402
from planner.path.optimise import keep_region, optimise_route  # noqa: E402
from planner.path.path_cache import CachedPath  # noqa: E402
from planner.path.splines import fit_spline  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402
from planner.types import NoPath, Pose  # noqa: E402

NAV2 = Path(__file__).resolve().parents[2] / "shared/maps/ros/nav2_warehouse/warehouse.yaml"
#: The naive shortcut keeps this far inside the territory edge (m).
SHORTCUT_INSET_M = 0.12
#: Query poses keep this much clearance (m) and lie this far apart (m).
POSE_CLEARANCE_M = 0.3
MIN_QUERY_DISTANCE_M = 8.0


def _queries(prepared, n: int, seed: int) -> list[tuple[Pose, Pose]]:
    geom = prepared.territory.geometry
    boundary = shapely.boundary(geom)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = geom.bounds
    out: list[tuple[Pose, Pose]] = []
    tries = 0
    while len(out) < n and tries < 200 * n:
        tries += 1
        p = rng.uniform((x0, y0, x0, y0), (x1, y1, x1, y1)).reshape(2, 2)
        if not np.all(shapely.contains_xy(geom, p[:, 0], p[:, 1])):
            continue
        if np.min(shapely.distance(boundary, shapely.points(p))) < POSE_CLEARANCE_M:
            continue
        if np.hypot(*(p[0] - p[1])) < MIN_QUERY_DISTANCE_M:
            continue
        yaw = rng.uniform(-math.pi, math.pi, 2)
        start, goal = Pose(p[0, 0], p[0, 1], yaw[0]), Pose(p[1, 0], p[1, 1], yaw[1])
        try:
            routes = prepared.routes()
            find_candidates(routes, prepared.territory, start, goal, prepared.vehicle, k=1)
        except NoPath:
            continue  # different components of the territory
        out.append((start, goal))
    return out


def _reflex_vertices(poly: shapely.Polygon) -> np.ndarray:
    """Vertices where the corridor's boundary turns into its interior (obstacle corners)."""
    poly = shapely.geometry.polygon.orient(poly, 1.0)  # interior on the left of every ring
    found = []
    for ring in (poly.exterior, *poly.interiors):
        c = np.asarray(ring.coords)[:-1]
        if len(c) < 3:
            continue
        a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c
        found.append(c[a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0.0])
    return np.concatenate(found) if found else np.zeros((0, 2))


def taut_string(route_xy: np.ndarray, route_clear: np.ndarray, shrunk) -> np.ndarray | None:
    """Shortest path from the route's start to its goal inside the union of its maximal discs
    shrunk to ``shrunk`` (visibility graph + Dijkstra), Shape (M, 2); None if not connected."""
    # discs every ~0.25 m (route vertices are ~0.1 m apart)
    step = max(1, int(0.25 / max(np.median(np.hypot(*np.diff(route_xy, axis=0).T)), 1e-3)))
    idx = np.r_[np.arange(0, len(route_xy), step), len(route_xy) - 1]
    discs = shapely.buffer(shapely.points(route_xy[idx]), route_clear[idx], quad_segs=4)
    corridor = shapely.intersection(shapely.union_all(discs), shrunk).simplify(0.02)
    ends = shapely.points(route_xy[[0, -1]])
    parts = [g for g in getattr(corridor, "geoms", [corridor]) if g.covers(ends[0])]
    if not parts or not parts[0].covers(ends[1]):
        return None
    poly = parts[0]
    shapely.prepare(poly)
    nodes = np.vstack([route_xy[[0, -1]], _reflex_vertices(poly)])
    i, j = np.triu_indices(len(nodes), 1)
    seg = shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1))
    ok = shapely.covers(poly, seg)
    w = np.hypot(*(nodes[i[ok]] - nodes[j[ok]]).T)
    graph = csr_matrix((w, (i[ok], j[ok])), shape=(len(nodes), len(nodes)))
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not math.isfinite(dist[1]):
        return None
    path = [1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    return nodes[path[::-1]]


@contextlib.contextmanager
def _naive_candidates(prepared):
    """While active, the plan's candidate routes are their taut strings (the naive baseline)."""
    geom = prepared.territory.geometry
    shrunk = geom.buffer(-SHORTCUT_INSET_M, quad_segs=8)
    boundary = shapely.boundary(geom)
    shapely.prepare(boundary)
    # the graph stage's own reference: the pipeline reaches candidates only through it
    original = graph_stage.find_candidates

    def shortcut(*args, **kwargs):
        out = []
        for cand in original(*args, **kwargs):
            taut = taut_string(np.asarray(cand.points), np.asarray(cand.clearance_m), shrunk)
            if taut is None:
                out.append(cand)
                continue
            line = shapely.LineString(taut)
            n = max(int(math.ceil(line.length / 0.1)), 1) + 1
            pts = shapely.get_coordinates(
                shapely.line_interpolate_point(line, np.linspace(0.0, line.length, n))
            )
            clear = np.asarray(shapely.distance(boundary, shapely.points(pts)), float)
            out.append(replace(cand, points=pts, clearance_m=clear, length_m=float(line.length)))
        return out

    graph_stage.find_candidates = shortcut
    try:
        yield
    finally:
        graph_stage.find_candidates = original


def _best_lower_bound(res) -> float:
    rows = [c.to_dict() for c in res.candidates]
    bounds = [c["lower_bound_s"] for c in rows if c["lower_bound_s"] is not None]
    return min(bounds) if bounds else math.inf


def _compute_efficiency(prepared, queries, vehicle) -> dict[str, tuple[float, float]]:
    """Median coarse-time gain (fraction) and CPU time (s) per first candidate, per band search."""
    geom = prepared.territory.geometry
    keep = keep_region(geom, PlanOptions().spline_margin_m)
    searches = {"taut string (beta 0)": (0.0,), "band search (stiffnesses 2, 32 m²)": None}
    gains: dict[str, list[float]] = {k: [] for k in searches}
    cpu: dict[str, list[float]] = {k: [] for k in searches}
    for start, goal in queries:
        cand = find_candidates(prepared.routes(), prepared.territory, start, goal, vehicle, k=1)[0]
        spline = fit_spline(cand.points, geom, keep.margin_m, cand.clearance_m)
        heading, t0 = speed_stage.choose_heading(CachedPath(spline), start, goal, vehicle)
        score = speed_stage.coarse_score(heading, start, goal, vehicle, 0.3)
        for name, betas in searches.items():
            kw = {} if betas is None else {"stiffnesses_m2": betas}
            c0 = time.process_time()
            found = optimise_route(cand.points, cand.clearance_m, keep, score, **kw)
            cpu[name].append(time.process_time() - c0)
            gains[name].append(0.0 if found is None else max(0.0, 1.0 - found.score_s / t0))
    return {k: (statistics.median(gains[k]), statistics.median(cpu[k])) for k in searches}


def _run_config(label: str, m, vehicle: Vehicle, n: int, k: int, nav2: bool) -> None:
    prepared = prepare_map(m, vehicle)
    queries = _queries(prepared, n, seed=18)
    base = PlanOptions(vehicle=vehicle, k=k)
    rows = []
    # CPU time of this process (less sensitive to the machine's load than wall time)
    cpu = {"time": 0.0, "clearance": 0.0}
    plan_prepared(prepared, *queries[0], replace(base, k=1))  # warm-up: compiled kernels loaded
    for start, goal in queries:
        t0 = time.process_time()
        skel = plan_prepared(prepared, start, goal, replace(base, geometry="clearance"))
        cpu["clearance"] += time.process_time() - t0
        t0 = time.process_time()
        opt = plan_prepared(prepared, start, goal, replace(base, geometry="time"))
        cpu["time"] += time.process_time() - t0
        with _naive_candidates(prepared):
            naive = plan_prepared(prepared, start, goal, replace(base, geometry="clearance"))
        if not (skel.status == opt.status == naive.status == "ok"):
            print(
                f"  {label}: skipped {start} -> {goal}: {skel.status}/{opt.status}/{naive.status}"
            )
            continue
        rows.append(
            (skel.duration_s, naive.duration_s, _best_lower_bound(naive), opt.duration_s, opt)
        )
        print(
            f"  {label}: skeleton {skel.duration_s:6.2f} s  naive {naive.duration_s:6.2f} s "
            f"(T_lb {_best_lower_bound(naive):6.2f})  optimised {opt.duration_s:6.2f} s "
            f"[{opt.geometry}, saved {opt.geometry_saved_s or 0.0:.2f} s of T_lb]"
        )
    if not rows:
        print(f"{label}: no query planned")
        return
    r_naive = statistics.median(o / lb for _, _, lb, o, _ in rows)
    r_skel = statistics.median(o / s for s, _, _, o, _ in rows)
    r_naive_skel = statistics.median(nv / s for s, nv, _, _, _ in rows)
    note = f"{len(rows)} queries, k={k}, median"
    result(
        f"optimised verified / naive shortcut T_lb, {label}",
        r_naive,
        "ratio",
        baseline="taut string 0.12 m inside the territory, its best profile lower bound",
        ratio=r_naive,
        goal="<= 1.0",
        note=note,
    )
    result(
        f"optimised verified / skeleton verified, {label}",
        r_skel,
        "ratio",
        baseline="today's skeleton plans (geometry=clearance)",
        ratio=r_skel,
        goal="<= 0.9" if nav2 else "",
        note=note,
    )
    result(
        f"naive shortcut verified / skeleton verified, {label}",
        r_naive_skel,
        "ratio",
        baseline="today's skeleton plans",
        ratio=r_naive_skel,
        note=note,
    )
    result(
        f"plan latency with / without the geometry optimisation, {label}",
        cpu["time"],
        "s",
        baseline="geometry=clearance, same queries",
        baseline_value=cpu["clearance"],
        note=f"CPU time summed over {len(queries)} queries; load {os.getloadavg()[0]:.2f}",
    )
    for name, (gain, cpu) in _compute_efficiency(prepared, queries[:6], prepared.vehicle).items():
        result(
            f"coarse time gained per CPU second, {name}, {label}",
            gain / cpu if cpu > 0 else math.nan,
            "1/s",
            note=f"median gain {100 * gain:.1f} % of the skeleton spline's coarse time at "
            f"{1e3 * cpu:.0f} ms CPU (first candidate, {min(6, len(queries))} queries)",
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=12)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="4 queries per map")
    args = ap.parse_args()
    n = 4 if args.quick else args.queries
    print(f"load average {os.getloadavg()[0]:.2f}; {n} queries per map, k = {args.k}")
    configs = [("example map, seed vehicle", load_example, Vehicle(), False)]
    if NAV2.exists():
        nav2 = load_map(NAV2)
        configs += [
            ("Nav2 warehouse, seed vehicle", lambda: nav2, Vehicle(), True),
            ("Nav2 warehouse, small vehicle", lambda: nav2, Vehicle(side_m=0.6), True),
        ]
    else:
        print("Nav2 warehouse: ../shared absent, skipped")
    for label, load, vehicle, is_nav2 in configs:
        _run_config(label, load(), vehicle, n, args.k, is_nav2)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
