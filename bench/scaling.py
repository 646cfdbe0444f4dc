"""How build and plan time grow with map area and with path length; fitted power-law exponents.

Maps: the bundled example warehouse (60 m × 40 m) tiled 1×1, 2×2 and 4×4 (area ×1, ×4, ×16;
obstacles and markers copied into every tile, the tiles' walls removed so the aisles connect).
Build = ``prepare_map`` (territory with the σ field, skeleton, weights), split into territory and
skeleton + weights. Plan = ``plan_prepared`` from the example start in the first tile to the
example goal in the last tile, so the path grows with the map as well. Path length series: on the
largest map, the same start to the example goal in tiles (0, 0), (1, 1), ... The exponent b of
time ∝ size^b is a least-squares fit in log-log; the ×1 time is the baseline of each ratio.

Plan times are the best of ``--repeats`` runs (2; 1 with ``--quick``); builds run once.

Usage: ``python bench/scaling.py [--quick] [--tiles 1,2,4] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _report import result  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from planner.graph.skeleton import build_skeleton  # noqa: E402
from planner.graph.weights import weight_graph  # noqa: E402
from planner.maps import Map, Marker, load_example  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402
from planner.space.ezone import territory  # noqa: E402
from planner.types import Pose  # noqa: E402


def tiled(m: Map, n: int) -> Map:
    """``m`` repeated on an n × n grid of its bounding box (one joint boundary)."""
    minx, miny, maxx, maxy = m.boundary.bounds
    w, h = maxx - minx, maxy - miny
    offsets = [(i * w, j * h) for j in range(n) for i in range(n)]
    boundary = shapely.union_all(
        [shapely.affinity.translate(m.boundary, dx, dy) for dx, dy in offsets]
    )
    obstacles = [shapely.affinity.translate(o, dx, dy) for dx, dy in offsets for o in m.obstacles]
    markers = [
        Marker(mk.x_m + dx, mk.y_m + dy, f"{mk.id}@{k}", mk.range_sigma_m, mk.bearing_sigma_rad)
        for k, (dx, dy) in enumerate(offsets)
        for mk in m.markers
    ]
    return Map(
        boundary=shapely.normalize(boundary),
        obstacles=tuple(obstacles),
        markers=tuple(markers),
        sensor=m.sensor,
        name=f"{m.name} x{n * n}",
        localisation=m.localisation,
    )


def exponent(x: list[float], y: list[float]) -> float:
    """b of y ∝ x^b, least squares in log-log."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def timed(fn, repeats: int = 1):
    """Best wall time (s) of ``repeats`` calls and the last result (the machine is shared)."""
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a shorter path-length series")
    parser.add_argument("--tiles", default="1,2,4", help="tiles per side")
    parser.add_argument("--repeats", type=int, default=None, help="best of (2; quick 1)")
    args = parser.parse_args()
    reps = args.repeats or (1 if args.quick else 2)
    base = load_example()
    q = dict(base.metadata["example_query"])
    s, g = q["start"], q["goal"]
    minx, miny, maxx, maxy = base.boundary.bounds
    w, h = maxx - minx, maxy - miny
    vehicle = Vehicle()
    options = PlanOptions()
    sizes = [int(t) for t in args.tiles.split(",")]
    rows = []
    prepared_last = None
    for n in sizes:
        m = tiled(base, n)
        settings = m.localisation
        t_terr, terr = timed(lambda m=m, st=settings: territory(m, vehicle, st))
        t_skel, _ = timed(lambda g=terr.geometry: weight_graph(build_skeleton(g), vehicle))
        t_prep, prepared = timed(lambda m=m: prepare_map(m, vehicle))
        start = Pose(s["x"], s["y"], s["yaw"])
        goal = Pose(g["x"] + (n - 1) * w, g["y"] + (n - 1) * h, g["yaw"])
        if n == sizes[0]:
            plan_prepared(prepared, start, goal, options)  # compile / load kernels untimed
        t_plan, res = timed(
            lambda p=prepared, ss=start, gg=goal: plan_prepared(p, ss, gg, options), reps
        )
        area = float(m.boundary.area)
        rows.append((n, area, t_terr, t_skel, t_prep, t_plan, res.status, res.length_m))
        print(
            f"x{n * n:<3d} {area:8.0f} m²: territory {t_terr:7.2f} s, skeleton+weights "
            f"{t_skel:7.2f} s, prepare_map {t_prep:7.2f} s; plan {t_plan:6.2f} s "
            f"({res.status}, {res.length_m:.1f} m)",
            flush=True,
        )
        prepared_last = (prepared, n)
    areas = [r[1] for r in rows]
    for col, what in ((4, "build (prepare_map)"), (2, "territory"), (3, "skeleton + weights")):
        times = [r[col] for r in rows]
        b = exponent(areas, times)
        print(f"{what:22s} time ∝ area^{b:.2f}")
        result(
            f"scaling: {what} time exponent vs map area (x{int(areas[-1] / areas[0])})",
            b,
            "exponent",
            note=f"x1 {times[0]:.2f} s -> x{int(areas[-1] / areas[0])} {times[-1]:.2f} s",
        )
        result(
            f"scaling: {what} time at x{int(areas[-1] / areas[0])} area",
            times[-1],
            "s",
            baseline="x1 (example map), same run",
            baseline_value=times[0],
        )
    ok = [r for r in rows if r[6] == "ok"]
    if len(ok) >= 2:
        b = exponent([r[1] for r in ok], [r[5] for r in ok])
        result(
            "scaling: plan time exponent vs map area (corner-to-corner query)",
            b,
            "exponent",
            note=", ".join(f"x{r[0] ** 2}: {r[5]:.2f} s for {r[7]:.0f} m" for r in ok),
        )
    # Path length series on the largest map.
    prepared, n = prepared_last
    steps = range(n) if not args.quick else sorted({0, n // 2, n - 1})
    lengths, times = [], []
    start = Pose(s["x"], s["y"], s["yaw"])
    for k in steps:
        goal = Pose(g["x"] + k * w, g["y"] + k * h, g["yaw"])
        t, res = timed(lambda gg=goal: plan_prepared(prepared, start, gg, options), reps)
        print(f"path to tile ({k}, {k}): {res.status}, {res.length_m:.1f} m, plan {t:.2f} s")
        if res.status == "ok" and math.isfinite(res.length_m):
            lengths.append(res.length_m)
            times.append(t)
    if len(lengths) >= 2:
        b = exponent(lengths, times)
        print(f"plan time ∝ path length^{b:.2f}")
        result(
            "scaling: plan time exponent vs path length",
            b,
            "exponent",
            note=", ".join(f"{L:.0f} m: {t:.2f} s" for L, t in zip(lengths, times, strict=True)),
        )
        result(
            f"scaling: plan time for the {lengths[-1]:.0f} m path",
            times[-1],
            "s",
            baseline=f"the {lengths[0]:.0f} m path on the same map",
            baseline_value=times[0],
        )


if __name__ == "__main__":
    main()
