"""Skeleton + weights build time per map, and candidates per query.

For the Nav2 warehouse (ROS map), the bundled example map and the Moving AI warehouse (3 m
cells) it prints: territory time (maps module, for context), skeleton build, weights, routing
index, and per query (random valid start/goal pairs, k = 5) the search time, candidates found and
spline-fit time. Baselines measured in the same run: scipy's Voronoi alone on the same boundary
samples (the skeleton's irreducible core) and a plain networkx Dijkstra over the skeleton without
turn costs (what a query would cost without the edge-expanded graph).

Run from the repo root: ``python bench/skeleton_build.py [--queries N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import networkx as nx
import numpy as np
import shapely
from scipy.spatial import Voronoi

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamics import Vehicle  # noqa: E402
from planner.graph.candidates import NoPath, Pose, find_candidates, routing_index  # noqa: E402
from planner.graph.skeleton import _boundary_samples, build_skeleton  # noqa: E402
from planner.graph.weights import weight_graph  # noqa: E402
from planner.maps import load_example, load_map  # noqa: E402
from planner.path.splines import SplineError, fit_spline  # noqa: E402
from planner.space.ezone import territory  # noqa: E402

SHARED = ROOT.parent / "shared" / "maps"


def _timed(fn, repeat: int = 3):
    """(median seconds, last result) over ``repeat`` calls."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _random_points(geom, n: int, rng: np.random.Generator) -> np.ndarray:
    xmin, ymin, xmax, ymax = geom.bounds
    out = []
    while len(out) < n:
        p = rng.uniform((xmin, ymin), (xmax, ymax), size=(4 * n, 2))
        out.extend(p[shapely.contains_xy(geom, p[:, 0], p[:, 1])].tolist())
    return np.asarray(out[:n])


def bench_map(name: str, loader, vehicle: Vehicle, n_queries: int) -> None:
    m = loader()
    t_terr, terr = _timed(lambda: territory(m, vehicle), repeat=1)
    geom = terr.geometry
    spacing = 0.2
    pts, _, _ = _boundary_samples(geom, spacing)
    t_vor, _ = _timed(lambda: Voronoi(pts))
    t_skel, graph = _timed(lambda: build_skeleton(geom, sample_spacing_m=spacing))
    weight_graph(graph, vehicle)  # warm the limits' compiled kernels
    t_w, wg = _timed(lambda: weight_graph(graph, vehicle))
    t_idx, index = _timed(lambda: routing_index(wg, terr, vehicle))
    rng = np.random.default_rng(0)
    starts, goals = _random_points(geom, n_queries, rng), _random_points(geom, n_queries, rng)
    q_times, counts, spline_times, no_path, base_times = [], [], [], 0, []
    for s, g in zip(starts, goals, strict=True):
        t0 = time.perf_counter()
        try:
            cands = find_candidates(index, terr, Pose(*s), Pose(*g), vehicle, k=5)
        except NoPath:
            no_path += 1
            continue
        q_times.append(time.perf_counter() - t0)
        counts.append(len(cands))
        t1 = time.perf_counter()
        for c in cands:
            with contextlib.suppress(SplineError):  # a failed fit still costs its time
                fit_spline(c.points, geom, 0.1, c.clearance_m)
        spline_times.append((time.perf_counter() - t1) / len(cands))
        if cands[0].nodes:
            a, b = cands[0].nodes[0], cands[0].nodes[-1]
            t2 = time.perf_counter()
            nx.dijkstra_path(wg, a, b, weight="time_s")
            base_times.append(time.perf_counter() - t2)
    x0, y0, x1, y1 = m.boundary.bounds
    print(
        f"\n== {name}: {x1 - x0:.1f} m × {y1 - y0:.1f} m, territory {terr.area_m2:.0f} m², "
        f"{terr.n_components} piece(s)"
    )
    print(f"territory (maps module)   {t_terr * 1e3:8.1f} ms")
    print(f"boundary samples          {len(pts):8d}   (spacing {spacing} m)")
    print(f"Voronoi alone (baseline)  {t_vor * 1e3:8.1f} ms")
    print(
        f"skeleton build            {t_skel * 1e3:8.1f} ms   ratio to Voronoi {t_skel / t_vor:.2f}"
    )
    print(f"  nodes / edges           {graph.number_of_nodes():5d} / {graph.number_of_edges()}")
    print(f"weights (edges + turns)   {t_w * 1e3:8.1f} ms")
    print(f"routing index             {t_idx * 1e3:8.1f} ms")
    print(f"skeleton + weights        {(t_skel + t_w + t_idx) * 1e3:8.1f} ms")
    if q_times:
        qm = statistics.median(q_times)
        print(
            f"query, k = 5 (median)     {qm * 1e3:8.2f} ms over {len(q_times)} queries"
            f" ({no_path} no path)"
        )
        print(
            f"candidates per query      {statistics.mean(counts):8.2f}  (min {min(counts)}, "
            f"max {max(counts)})"
        )
        print(f"spline fit per candidate  {statistics.median(spline_times) * 1e3:8.2f} ms")
        if base_times:
            bm = statistics.median(base_times)
            print(f"plain Dijkstra (baseline) {bm * 1e3:8.2f} ms   query/baseline {qm / bm:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=30)
    args = parser.parse_args()
    vehicle = Vehicle()
    maps = [("example warehouse (bundled)", load_example)]
    nav2 = SHARED / "ros/nav2_warehouse/warehouse.yaml"
    mai = SHARED / "movingai/warehouse-10-20-10-2-1.map"
    if nav2.exists():
        maps.insert(0, ("Nav2 warehouse (ROS)", lambda: load_map(nav2)))
    if mai.exists():
        maps.append(("Moving AI warehouse, 3 m cells", lambda: load_map(mai, cell_size_m=3.0)))
    for name, loader in maps:
        bench_map(name, loader, vehicle, args.queries)


if __name__ == "__main__":
    main()
