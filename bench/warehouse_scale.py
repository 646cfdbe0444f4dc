"""Issue 14's map and route rows: per-map build, route queries, big-map territory, success.

- per-map build of the Nav2 warehouse (``prepare_map``) against NVIDIA SWAGGER's published
  1.1 s (SWAGGER is not installed here: the one figure not measured in this run, said so);
- route queries, k = 1 and k = 5 (candidates + one spline per candidate, margin 0.1 m), median
  CPU time (the row's value; the wall median in its note) over random valid pairs, on the
  Nav2 warehouse (seed vehicle and one of side 0.6 m) and on narrow aisles (Moving AI
  warehouse-10-20-10-2-1 at 1.2 m cells, side 0.6 m); the baseline is the candidate search
  alone in the same run (what a spline-free router costs);
- territory and ``prepare_map`` of the bundled example tiled n × n (scaling.py's maps), with
  the territory time's exponent against area (best of ``--repeats`` per size, wall and CPU;
  also fitted from x4 on, and beside it the exponents of the work itself: the territory's
  area and the σ grid's node-marker pairs in range, which grow faster than the area because
  the tiles' shared walls vanish); baseline the 1 × 1 map in the same run;
- success on feasible pairs (start and goal in one territory part) on narrow aisles: random
  pairs and short hops (0.05-1 m); baseline the number of pairs.

``--profile`` prints cProfile's view (cumulative, top 25) of each measured part.

Usage: ``python bench/warehouse_scale.py [--quick] [--profile] [--tiles 1,2,4,8]``.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import os
import pstats
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _report import result  # noqa: E402
from scaling import exponent, tiled  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from planner.graph.candidates import NoPath, Pose, find_candidates  # noqa: E402
from planner.maps import load_example, load_map  # noqa: E402
from planner.path.splines import SplineError, fit_spline  # noqa: E402
from planner.pipeline import prepare_map  # noqa: E402
from planner.space.ezone import territory  # noqa: E402

SHARED = REPO.parent / "shared" / "maps"
NAV2 = SHARED / "ros/nav2_warehouse/warehouse.yaml"
NARROW = SHARED / "movingai/warehouse-10-20-10-2-1.map"
#: NVIDIA SWAGGER's per-map build of the Nav2 warehouse as the issue quotes it (1.1-1.5 s).
SWAGGER_BUILD_S = 1.1
MARGIN_M = 0.1


class _Profiler:
    """cProfile around the measured calls when ``--profile`` is given; prints on demand."""

    def __init__(self, on: bool):
        self.on = on
        self.prof = cProfile.Profile() if on else None

    @contextlib.contextmanager
    def run(self):
        if self.prof is not None:
            self.prof.enable()
        try:
            yield
        finally:
            if self.prof is not None:
                self.prof.disable()

    def show(self, title: str) -> None:
        if self.prof is None:
            return
        print(f"--- profile: {title}")
        pstats.Stats(self.prof).sort_stats("cumulative").print_stats(25)
        self.prof = cProfile.Profile()


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def _pairs(geom, n: int, rng: np.random.Generator) -> np.ndarray:
    """n random (start, goal) pairs inside ``geom``. Shape (n, 2, 2)."""
    xmin, ymin, xmax, ymax = geom.bounds
    out: list = []
    while len(out) < 2 * n:
        p = rng.uniform((xmin, ymin), (xmax, ymax), size=(8 * n, 2))
        out.extend(p[shapely.contains_xy(geom, p[:, 0], p[:, 1])].tolist())
    return np.asarray(out[: 2 * n]).reshape(n, 2, 2)


def bench_build(prof: _Profiler) -> None:
    if not NAV2.exists():
        print("Nav2 warehouse: ../shared absent, build row skipped")
        return
    m = load_map(NAV2)
    times = []
    for _ in range(3):
        with prof.run():
            t0 = time.perf_counter()
            prepare_map(m, Vehicle())
            times.append(time.perf_counter() - t0)
    prof.show("prepare_map, Nav2 warehouse")
    best = min(times)
    print(f"prepare_map Nav2 warehouse: best of 3 {best:.3f} s (SWAGGER: {SWAGGER_BUILD_S} s)")
    result(
        "per-map build, Nav2 warehouse (prepare_map, best of 3)",
        best,
        "s",
        baseline="NVIDIA SWAGGER, published figure (not run here)",
        baseline_value=SWAGGER_BUILD_S,
        goal="<= 0.2",
    )


def _query_times(prepared, vehicle, pairs, k: int, prof: _Profiler) -> tuple[list, list, int]:
    """Per pair: (candidates + splines) time and candidates-alone time, wall and CPU (the CPU
    figures are what the shared machine's load inflates least); count of no path."""
    geom = prepared.territory.geometry
    full, search, no_path = [], [], 0
    for s, g in pairs:
        with prof.run():
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                cands = find_candidates(
                    prepared.routes(), prepared.territory, Pose(*s), Pose(*g), vehicle, k=k
                )
            except NoPath:
                no_path += 1
                continue
            t1, c1 = time.perf_counter(), time.process_time()
            for c in cands:
                with contextlib.suppress(SplineError):  # a failed fit still costs its time
                    fit_spline(c.points, geom, MARGIN_M, c.clearance_m)
            t2, c2 = time.perf_counter(), time.process_time()
        search.append((t1 - t0, c1 - c0))
        full.append((t2 - t0, c2 - c0))
    return full, search, no_path


def bench_queries(n_pairs: int, prof: _Profiler) -> None:
    setups = []
    if NAV2.exists():
        setups += [
            ("Nav2 warehouse, seed vehicle", lambda: load_map(NAV2), Vehicle()),
            ("Nav2 warehouse, side 0.6 m", lambda: load_map(NAV2), Vehicle(side_m=0.6)),
        ]
    if NARROW.exists():
        setups.append(
            (
                "narrow aisles (Moving AI 1.2 m cells), side 0.6 m",
                lambda: load_map(NARROW, cell_size_m=1.2),
                Vehicle(side_m=0.6),
            )
        )
    for name, loader, vehicle in setups:
        prepared = prepare_map(loader(), vehicle)
        pairs = _pairs(prepared.territory.geometry, n_pairs, np.random.default_rng(0))
        _query_times(prepared, vehicle, pairs[:2], 5, _Profiler(False))  # warm caches, kernels
        for k, goal_ms in ((1, 1.0), (5, 10.0)):
            full, search, no_path = _query_times(prepared, vehicle, pairs, k, prof)
            prof.show(f"route query k = {k}, {name}")
            if not full:
                continue
            med, base = (statistics.median(t for t, _ in x) for x in (full, search))
            med_cpu, base_cpu = (statistics.median(c for _, c in x) for x in (full, search))
            print(
                f"{name}: k = {k} median {med * 1e3:.2f} ms (candidates alone {base * 1e3:.2f} "
                f"ms), CPU {med_cpu * 1e3:.2f} ms ({base_cpu * 1e3:.2f} ms) over {len(full)} "
                f"pairs, {no_path} no path; load {_load()}"
            )
            # the CPU median carries the goal: on the shared 2-core machine the wall time is
            # mostly waiting for the others (wall medians 2-3x the CPU ones at load 5-7)
            result(
                f"route query k = {k} incl. splines, CPU median, {name}",
                med_cpu * 1e3,
                "ms",
                baseline="candidate search alone, same pairs (CPU median)",
                baseline_value=base_cpu * 1e3,
                ratio=med_cpu * 1e3,
                goal=f"<= {goal_ms:g}",
                note=f"{len(full)} pairs; wall median {med * 1e3:.2f} ms (candidates alone "
                f"{base * 1e3:.2f} ms); goal on the value (ms)",
            )


def _range_pairs(terr, m) -> int:
    """σ-grid nodes × markers within sensor range: the σ field's work (its sight lines)."""
    from scipy.spatial import cKDTree

    g = terr.sigma_grid
    if g is None or not m.markers:
        return 0
    xx, yy = np.meshgrid(g.x_m, g.y_m)
    nodes = ~np.isnan(g.sigma_m)
    tree = cKDTree(np.column_stack([xx[nodes], yy[nodes]]))
    return int(tree.count_neighbors(cKDTree(m.marker_xy), m.sensor.max_range_m))


def bench_big_maps(tiles: list[int], prof: _Profiler, repeats: int) -> None:
    base = load_example()
    vehicle = Vehicle()
    territory(base, vehicle, base.localisation)  # compiled kernels loaded untimed
    rows = []
    for n in tiles:
        walls, cpus = [], []
        for _ in range(repeats):
            m = tiled(base, n)  # a fresh map: its free space is computed in the timing
            with prof.run():
                t0, c0 = time.perf_counter(), time.process_time()
                terr = territory(m, vehicle, m.localisation)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
        t_terr, c_terr = min(walls), min(cpus)
        prof.show(f"territory, example x{n * n}")
        with prof.run():
            t0, c0 = time.perf_counter(), time.process_time()
            prepare_map(tiled(base, n), vehicle)  # a fresh map: nothing of it cached
            t_prep, c_prep = time.perf_counter() - t0, time.process_time() - c0
        prof.show(f"prepare_map, example x{n * n}")
        area = float(m.boundary.area)
        pairs = _range_pairs(terr, m)
        rows.append((n * n, area, t_terr, t_prep, c_terr, c_prep, terr.area_m2, pairs))
        # CPU time too: on the shared 2-core machine the wall time is mostly waiting
        print(
            f"x{n * n:<3d} {area:8.0f} m²: territory {t_terr:7.2f} s ({terr.area_m2:.0f} m², "
            f"CPU {c_terr:.2f} s, best of {repeats}; {pairs} node-marker pairs in range), "
            f"prepare_map {t_prep:7.2f} s (CPU {c_prep:.2f} s); load {_load()}",
            flush=True,
        )
    if len(rows) < 2:
        return
    areas = [r[1] for r in rows]
    b, b_cpu = (exponent(areas, [r[k] for r in rows]) for k in (2, 4))
    b_out, b_pairs = (exponent(areas, [r[k] for r in rows]) for k in (6, 7))
    tail = ""
    if len(rows) >= 3:
        b4, b4_cpu = (exponent(areas[1:], [r[k] for r in rows[1:]]) for k in (2, 4))
        tail = f"; x{rows[1][0]} .. x{rows[-1][0]}: {b4:.3f} (CPU {b4_cpu:.3f})"
    print(
        f"territory time ∝ area^{b:.3f} (CPU time ∝ area^{b_cpu:.3f}){tail}; the work grows "
        f"faster than the area: territory ∝ area^{b_out:.3f}, σ sight lines ∝ area^{b_pairs:.3f}"
    )
    work = (
        f"the tiles' shared walls vanish, so the work itself grows faster than the area: "
        f"territory area ∝ area^{b_out:.3f}, σ node-marker pairs in range ∝ area^{b_pairs:.3f}"
    )
    result(
        f"territory time exponent vs area (x1 .. x{rows[-1][0]})",
        b,
        "exponent",
        goal="<= 1.05",
        note=", ".join(f"x{r[0]} {r[2]:.2f} s" for r in rows)
        + f" (best of {repeats}); CPU time exponent {b_cpu:.3f}{tail}; {work}",
    )
    # The wall time of a shared machine swings with the others' load (identical runs fitted
    # 0.95-1.09 at load 3-5); the CPU time is the algorithm's own, so it carries the goal too.
    result(
        f"territory CPU-time exponent vs area (x1 .. x{rows[-1][0]})",
        b_cpu,
        "exponent",
        goal="<= 1.05",
        note=", ".join(f"x{r[0]} {r[4]:.3f} s" for r in rows)
        + f" CPU (best of {repeats}); CPU time per node-marker pair ∝ area^{b_cpu - b_pairs:.3f}"
        f"; {work}",
    )
    for r in rows:
        if r[0] in (16, 64):
            result(
                f"prepare_map at x{r[0]} the example's area ({r[1]:.0f} m²)",
                r[3],
                "s",
                baseline="x1 (example map), same run",
                baseline_value=rows[0][3],
                ratio=r[3],
                goal="<= 3" if r[0] == 16 else "",
                note=f"territory {r[2]:.2f} s; CPU {r[5]:.2f} s; goal on the value (s)",
            )


def bench_success(n_pairs: int, prof: _Profiler) -> None:
    if not NARROW.exists():
        print("narrow aisles: ../shared absent, success row skipped")
        return
    vehicle = Vehicle(side_m=0.6)
    prepared = prepare_map(load_map(NARROW, cell_size_m=1.2), vehicle)
    geom = prepared.territory.geometry
    rng = np.random.default_rng(1)
    pairs = list(_pairs(geom, n_pairs, rng))
    for a in _pairs(geom, n_pairs, rng)[:, 0]:
        d = rng.normal(size=2)
        b = a + rng.uniform(0.05, 1.0) * d / np.hypot(*d)
        if shapely.contains_xy(geom, *b):
            pairs.append(np.stack([a, b]))
    feasible = ok = 0
    parts = shapely.get_parts(geom)
    with prof.run():
        for s, g in pairs:
            part_s = np.flatnonzero(shapely.intersects_xy(parts, *s))
            part_g = np.flatnonzero(shapely.intersects_xy(parts, *g))
            if not (len(part_s) and len(part_g) and part_s[0] == part_g[0]):
                continue
            feasible += 1
            with contextlib.suppress(NoPath):
                cands = find_candidates(
                    prepared.routes(), prepared.territory, Pose(*s), Pose(*g), vehicle, k=1
                )
                ok += bool(cands) and shapely.LineString(cands[0].points).covered_by(geom)
    prof.show("success on feasible pairs, narrow aisles")
    print(f"narrow aisles: {ok}/{feasible} feasible pairs get a route inside the territory")
    result(
        "success on feasible start/goal pairs, narrow aisles, side 0.6 m (random + short hops)",
        ok,
        "pairs",
        baseline="feasible pairs (start and goal in one territory part)",
        baseline_value=feasible,
        goal=">= 1.0",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer pairs, tiles 1, 2, 4")
    ap.add_argument("--profile", action="store_true", help="cProfile view of each part")
    ap.add_argument("--tiles", default=None, help="tiles per side (default 1,2,4,8; quick 1,2,4)")
    ap.add_argument("--only", default="build,queries,big,success", help="parts to run")
    ap.add_argument("--repeats", type=int, default=3, help="territory timings per size (best)")
    args = ap.parse_args()
    prof = _Profiler(args.profile)
    parts = set(args.only.split(","))
    print(f"load average at start {_load()}")
    if "build" in parts:
        bench_build(prof)
    if "queries" in parts:
        bench_queries(10 if args.quick else 30, prof)
    if "big" in parts:
        tiles = args.tiles or ("1,2,4" if args.quick else "1,2,4,8")
        bench_big_maps([int(t) for t in tiles.split(",")], prof, args.repeats)
    if "success" in parts:
        bench_success(25 if args.quick else 50, prof)
    print(f"load average at end {_load()}")


if __name__ == "__main__":
    main()
