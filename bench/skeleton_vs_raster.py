"""Our skeleton + weights build against the raster approach of the popular skeleton planners.

Baseline (measured in the same run, on the same territory): scikit-image ``skeletonize`` of the
territory rasterised at ``--raster-m`` (the Nav2 map's own 3 cm pixels by default for it), a
Euclidean distance transform for clearance, a ``skan`` skeleton graph, and per-branch length,
minimum clearance and traversal time at the vehicle's top speed. Rasterising the territory is
NOT counted in the baseline's time (a raster planner starts from a raster), which favours it.

Graph quality, side by side, over the same queries (the map's example query plus random pairs of
territory points with a fixed seed), with one query procedure for both graphs (attach start and
goal to the nearest skeleton point, route over the densified skeleton):

- max-min clearance: the widest route's bottleneck, measured independently as the exact distance
  of its points to the territory boundary (so the raster's pixel error is not taken on trust);
- route length of the shortest route along each skeleton;
- spurs: end branches shorter than twice the clearance at their junction (the corner "hairs"
  a raw medial axis grows), and the graph's node / edge / end counts.

Needs the optional ``crosscheck`` extra (``pip install scikit-image skan``).
Usage: ``python bench/skeleton_vs_raster.py [--queries N] [--repeats R] [--raster-m M]``;
``--profile`` prints only where our build spends its CPU time (cProfile).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
import shapely
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from dynamics.limits import max_translation_speed  # noqa: E402
from planner.graph.skeleton import boundary_distance, build_skeleton  # noqa: E402
from planner.graph.weights import weight_graph  # noqa: E402
from planner.maps import load_example, load_map  # noqa: E402
from planner.space.ezone import territory  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared"
NAV2 = SHARED / "maps" / "ros" / "nav2_warehouse" / "warehouse.yaml"


@dataclass(frozen=True)
class PointGraph:
    """A skeleton as densified points: xy Shape (N, 2) m, clearance Shape (N,) m, adjacency
    (sparse (N, N), edge weight = segment length m)."""

    xy: np.ndarray
    clearance_m: np.ndarray
    adjacency: sparse.csr_matrix


def _ours(geom, vehicle: Vehicle) -> nx.Graph:
    return weight_graph(build_skeleton(geom), vehicle)


def _ours_points(graph: nx.Graph) -> PointGraph:
    xy_parts, cl_parts, rows, cols = [], [], [], []
    node_index: dict[int, int] = {}
    offset = 0

    def index_of_node(n: int) -> int:
        nonlocal offset
        if n not in node_index:
            node_index[n] = offset
            xy_parts.append(np.asarray(graph.nodes[n]["pos"], dtype=float)[None, :])
            cl_parts.append(np.array([graph.nodes[n]["clearance_m"]], dtype=float))
            offset += 1
        return node_index[n]

    for u, v, data in graph.edges(data=True):
        poly = np.asarray(data["polyline"], dtype=float)
        cl = np.asarray(data["clearance_m"], dtype=float)
        a, b = index_of_node(min(u, v)), index_of_node(max(u, v))
        inner = poly[1:-1]
        ids = np.arange(offset, offset + len(inner))
        xy_parts.append(inner)
        cl_parts.append(cl[1:-1])
        offset += len(inner)
        chain = np.r_[a, ids, b]
        rows.append(chain[:-1])
        cols.append(chain[1:])
    xy = np.concatenate(xy_parts)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    return PointGraph(xy, np.concatenate(cl_parts), _adjacency(xy, rows, cols))


def _adjacency(xy: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> sparse.csr_matrix:
    w = np.hypot(*(xy[rows] - xy[cols]).T)
    w = np.maximum(w, 1e-9)  # a zero weight would read as "no edge" in scipy's csgraph
    n = len(xy)
    adj = sparse.coo_matrix((np.r_[w, w], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n))
    return adj.tocsr()


def rasterise(geom, res_m: float) -> tuple[np.ndarray, tuple[float, float]]:
    """Territory mask (row 0 at the bottom) and the lower-left corner. Shape (H, W)."""
    minx, miny, maxx, maxy = geom.bounds
    w = int(math.ceil((maxx - minx) / res_m)) + 2
    h = int(math.ceil((maxy - miny) / res_m)) + 2
    x0, y0 = minx - res_m, miny - res_m
    xs = x0 + (np.arange(w) + 0.5) * res_m
    ys = y0 + (np.arange(h) + 0.5) * res_m
    xx, yy = np.meshgrid(xs, ys)
    shapely.prepare(geom)
    return shapely.contains_xy(geom, xx, yy), (x0, y0)


@dataclass(frozen=True)
class RasterGraph:
    graph: nx.Graph  # branch graph: edges with length_m, min_clearance_m, time_s
    points: PointGraph
    branch_type: np.ndarray  # skan: 0 end-end, 1 junction-end, 2 junction-junction, 3 cycle
    branch_length_m: np.ndarray
    branch_junction_clearance_m: np.ndarray


def raster_baseline(
    mask: np.ndarray, origin: tuple[float, float], res_m: float, vmax_mps: float
) -> RasterGraph:
    """skeletonize + EDT + skan graph with per-branch length, clearance, time (the timed part)."""
    from skan import Skeleton, summarize
    from skimage.morphology import skeletonize

    skel = skeletonize(mask)
    edt_m = ndimage.distance_transform_edt(mask) * res_m
    sk = Skeleton(skel, spacing=res_m)
    summary = summarize(sk, separator="_")
    g = nx.Graph()
    junction_cl = np.full(len(summary), np.inf)
    src = summary["node_id_src"].to_numpy()
    dst = summary["node_id_dst"].to_numpy()
    lengths = summary["branch_distance"].to_numpy()
    for i in range(sk.n_paths):
        rc = sk.path_coordinates(i).astype(int)
        cl = edt_m[rc[:, 0], rc[:, 1]]
        g.add_edge(
            int(src[i]),
            int(dst[i]),
            key=i,
            length_m=float(lengths[i]),
            min_clearance_m=float(cl.min()),
            time_s=float(lengths[i]) / vmax_mps,
        )
        junction_cl[i] = max(cl[0], cl[-1])
    coords = sk.coordinates.astype(float)
    xy = np.column_stack(
        [origin[0] + (coords[:, 1] + 0.5) * res_m, origin[1] + (coords[:, 0] + 0.5) * res_m]
    )
    pix = sk.coordinates.astype(int)
    coo = sk.graph.tocoo()
    keep = coo.row < coo.col
    pg = PointGraph(xy, edt_m[pix[:, 0], pix[:, 1]], _adjacency(xy, coo.row[keep], coo.col[keep]))
    return RasterGraph(g, pg, summary["branch_type"].to_numpy(), lengths, junction_cl)


def _spurs_ours(graph: nx.Graph) -> int:
    n = 0
    for u, v, data in graph.edges(data=True):
        du, dv = graph.degree(u), graph.degree(v)
        if min(du, dv) == 1 and max(du, dv) >= 3:
            junction = u if du >= 3 else v
            if data["length_m"] < 2.0 * graph.nodes[junction]["clearance_m"]:
                n += 1
    return n


def _spurs_raster(rg: RasterGraph) -> int:
    short = rg.branch_length_m < 2.0 * rg.branch_junction_clearance_m
    return int(np.count_nonzero((rg.branch_type == 1) & short))


def _route_figures(pg: PointGraph, geom, start: np.ndarray, goal: np.ndarray) -> dict | None:
    """Shortest route length and widest route (exact bottleneck clearance) for one query."""
    tree = cKDTree(pg.xy)
    (d0, i0), (d1, i1) = tree.query(start), tree.query(goal)
    dist, pred = csgraph.dijkstra(pg.adjacency, indices=int(i0), return_predecessors=True)
    if not math.isfinite(dist[i1]):
        return None
    shortest = float(dist[i1] + d0 + d1)
    # Widest path: along the maximum spanning tree of the edge widths min(cl_u, cl_v).
    adj = pg.adjacency.tocoo()
    width = np.minimum(pg.clearance_m[adj.row], pg.clearance_m[adj.col])
    cost = (width.max() + 1.0) - width  # > 0: minimum spanning tree of cost = maximum of width
    mst = csgraph.minimum_spanning_tree(
        sparse.csr_matrix((cost, (adj.row, adj.col)), shape=adj.shape)
    )
    _, pred_t = csgraph.breadth_first_order(mst, int(i0), directed=False, return_predecessors=True)
    path = [int(i1)]
    while path[-1] != i0 and pred_t[path[-1]] >= 0:
        path.append(int(pred_t[path[-1]]))
    if path[-1] != i0:
        return None
    pts = pg.xy[path[::-1]]
    # Independent truth: exact distance of the route's points to the territory boundary.
    exact = boundary_distance(geom, pts)
    inside = shapely.contains_xy(geom, pts[:, 0], pts[:, 1])
    exact = np.where(inside, exact, -exact)
    widest_len = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)) + d0 + d1)
    return {
        "shortest_m": shortest,
        "widest_min_clearance_m": float(exact.min()),
        "widest_length_m": widest_len,
    }


def _queries(geom, example: dict | None, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = geom.bounds
    pts = []
    while len(pts) < 2 * n:
        cand = rng.uniform((minx, miny), (maxx, maxy), size=(256, 2))
        ok = shapely.contains_xy(geom, cand[:, 0], cand[:, 1])
        pts.extend(cand[ok][: 2 * n - len(pts)])
    out = [(pts[2 * i], pts[2 * i + 1]) for i in range(n)]
    if example:
        s, g = example["start"], example["goal"]
        out.insert(0, (np.array([s["x"], s["y"]]), np.array([g["x"], g["y"]])))
    return out


def _best_time(fn, repeats: int):
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def profile_ours(label: str, m, top: int = 14) -> None:
    """Print where our build spends its CPU time (cProfile, own time per function).

    scipy's Voronoi is compiled code that cProfile does not see: its time is counted in
    ``build_skeleton``'s own time, so it is timed separately here.
    """
    import cProfile
    import io
    import pstats

    from scipy.spatial import Voronoi

    from planner.graph.skeleton import _boundary_samples

    vehicle = Vehicle()
    geom = territory(m, vehicle).geometry
    _ours(geom, vehicle)
    pts, _, _ = _boundary_samples(geom, build_skeleton(geom).graph["sample_spacing_m"])
    t_vor = math.inf
    for _ in range(3):
        t0 = time.process_time()
        Voronoi(pts)
        t_vor = min(t_vor, time.process_time() - t0)
    prof = cProfile.Profile()
    t0 = time.process_time()
    prof.runcall(_ours, geom, vehicle)
    t_all = time.process_time() - t0
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    print(
        f"\n== profile of our build, {label}: {t_all * 1e3:.1f} ms CPU under cProfile, "
        f"scipy Voronoi alone {t_vor * 1e3:.1f} ms (best of 3, {len(pts)} samples)"
    )
    lines = out.getvalue().splitlines()
    head = next(i for i, line in enumerate(lines) if "ncalls" in line)
    print("\n".join(line for line in lines[head:] if line.strip()))


def compare(label: str, m, raster_m: float, n_queries: int, repeats: int, seed: int = 7) -> None:
    vehicle = Vehicle()
    terr = territory(m, vehicle)
    geom = terr.geometry
    vmax = max_translation_speed(vehicle)
    mask, origin = rasterise(geom, raster_m)
    _ours(geom, vehicle)  # warm caches / compile outside the timing, for both
    raster_baseline(mask, origin, raster_m, vmax)
    t_ours, graph = _best_time(lambda: _ours(geom, vehicle), repeats)
    t_raster, rg = _best_time(lambda: raster_baseline(mask, origin, raster_m, vmax), repeats)
    print(
        f"\n== {label}: territory {terr.area_m2:.0f} m², raster {mask.shape[1]} × {mask.shape[0]}"
        f" at {raster_m} m"
    )
    print(
        f"build wall time   ours {t_ours:8.3f} s   skimage+skan {t_raster:8.3f} s   "
        f"ratio {t_ours / t_raster:6.3f} (goal <= 1.0)"
    )
    result(
        f"skeleton + weights build, {label}",
        t_ours,
        "s",
        baseline=f"skimage skeletonize + skan graph at {raster_m} m",
        baseline_value=t_raster,
        goal="<= 1.0",
        note=f"best of {repeats}; raster baseline excludes rasterisation",
    )
    pg_ours = _ours_points(graph)
    ends_ours = sum(1 for n in graph if graph.degree(n) == 1)
    ends_raster = sum(1 for n in rg.graph if rg.graph.degree(n) == 1)
    rows = [
        ("nodes", graph.number_of_nodes(), rg.graph.number_of_nodes()),
        ("edges", graph.number_of_edges(), rg.graph.number_of_edges()),
        ("end nodes", ends_ours, ends_raster),
        ("short spurs (< 2 x junction clearance)", _spurs_ours(graph), _spurs_raster(rg)),
        (
            "skeleton length (m)",
            round(sum(d["length_m"] for *_, d in graph.edges(data=True)), 1),
            round(float(rg.branch_length_m.sum()), 1),
        ),
    ]
    figs_o, figs_r = [], []
    for s, g in _queries(geom, terr_example(m), n_queries, seed):
        fo, fr = _route_figures(pg_ours, geom, s, g), _route_figures(rg.points, geom, s, g)
        if fo and fr:  # compare only queries both graphs answer
            figs_o.append(fo)
            figs_r.append(fr)
    for key, text in (
        ("widest_min_clearance_m", "max-min clearance, exact (m, mean)"),
        ("widest_length_m", "widest route length (m, mean)"),
        ("shortest_m", "shortest route length (m, mean)"),
    ):
        rows.append(
            (
                text,
                round(np.mean([f[key] for f in figs_o]), 3),
                round(np.mean([f[key] for f in figs_r]), 3),
            )
        )
    rows.append(("queries answered by both", len(figs_o), len(figs_r)))
    print(f"{'':42s} {'ours':>12s} {'skimage+skan':>14s}")
    for name, a, b in rows:
        print(f"{name:42s} {a:>12} {b:>14}")
    cl_o = np.mean([f["widest_min_clearance_m"] for f in figs_o])
    cl_r = np.mean([f["widest_min_clearance_m"] for f in figs_r])
    result(
        f"max-min route clearance, {label}",
        float(cl_o),
        "m",
        baseline="skimage+skan graph, same queries",
        baseline_value=float(cl_r),
        note=f"{len(figs_o)} queries; exact distance to the territory boundary",
    )
    result(
        f"short spurs, {label}",
        float(_spurs_ours(graph)),
        "count",
        baseline="skimage+skan graph",
        baseline_value=float(_spurs_raster(rg)),
        note="end branches shorter than twice their junction clearance",
    )
    result(
        f"shortest route length along the skeleton, {label}",
        float(np.mean([f["shortest_m"] for f in figs_o])),
        "m",
        baseline="skimage+skan graph, same queries",
        baseline_value=float(np.mean([f["shortest_m"] for f in figs_r])),
    )


def terr_example(m) -> dict | None:
    q = m.metadata.get("example_query") if m.metadata else None
    return dict(q) if q else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--raster-m", type=float, default=0.05, help="example map pixel (m)")
    parser.add_argument(
        "--profile", action="store_true", help="only print where our build spends its time"
    )
    args = parser.parse_args()
    if args.profile:
        profile_ours("example map", load_example())
        if NAV2.is_file():
            profile_ours("Nav2 warehouse", load_map(NAV2))
        return
    try:
        import skan  # noqa: F401
        import skimage  # noqa: F401
    except ImportError:
        print("skimage/skan absent: pip install scikit-image skan (the crosscheck extra)")
        result("skeleton vs raster", math.nan, "s", goal="<= 1.0", note="not run: extra absent")
        return
    compare("example map", load_example(), args.raster_m, args.queries, args.repeats)
    if NAV2.is_file():
        compare("Nav2 warehouse", load_map(NAV2), 0.03, args.queries, args.repeats)
    else:
        print("Nav2 warehouse: ../shared absent, skipped")


if __name__ == "__main__":
    main()
