"""Territory time for the Nav2 warehouse (1006 × 1674 px) and the bundled example map.

Prints wall times and ratios against baselines measured in the same run:

- grid → polygons (run-length rectangles + one union) against the union of one box per free cell,
  on a 300 × 300 crop of the Nav2 map (the per-cell baseline is too slow for the whole map);
- territory (exact polygon erosion, σ field) against a raster inflation of the same map with
  scipy's Euclidean distance transform (what a costmap does; no exact geometry, no σ field);
- σ(p) per point with vectorised sight-line tests against a per-pair Python loop.

Run from the repository root: ``python bench/territory_time.py`` (needs ../shared for Nav2).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynamics import Vehicle  # noqa: E402
from planner.maps import load_example, load_map, mask_to_polygons, polygons_to_mask  # noqa: E402
from planner.maps.ros import load_ros_grid  # noqa: E402
from planner.space.ezone import localisation_error, territory  # noqa: E402

NAV2 = Path(__file__).resolve().parents[2] / "shared/maps/ros/nav2_warehouse/warehouse.yaml"
R = Vehicle().circumradius_m


def best_of(fn, repeat: int = 3) -> tuple[float, object]:
    """Fastest of ``repeat`` runs (s) and the last result."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def raster_inflation(free: np.ndarray, res_m: float, radius_m: float) -> np.ndarray:
    """Baseline: cells whose centre is at least radius_m from every non-free cell. Shape (H, W)."""
    return ndimage.distance_transform_edt(free, sampling=res_m) >= radius_m + 0.5 * res_m


def bench_nav2() -> None:
    if not NAV2.exists():
        print("nav2 warehouse: ../shared absent, skipped")
        return
    t_load, m = best_of(lambda: load_map(NAV2), 3)
    grid, _ = load_ros_grid(NAV2)
    crop = grid.free[:300, :300]
    t_rle, _ = best_of(lambda: mask_to_polygons(crop, 0.03), 3)

    def per_cell() -> shapely.Geometry:
        r, c = np.nonzero(crop)
        return shapely.union_all(shapely.box(c, -r - 1.0, c + 1.0, -r.astype(float)))

    t_cells, _ = best_of(per_cell, 1)
    print(
        f"nav2 grid->polygons 300x300 crop: {t_rle * 1e3:.1f} ms vs per-cell boxes "
        f"{t_cells * 1e3:.1f} ms (ratio {t_cells / t_rle:.1f}x faster)"
    )
    t_exact, exact = best_of(lambda: territory(m, simplify_tolerance_m=0.0), 1)
    t_terr, terr = best_of(lambda: territory(m), 3)
    print(
        f"nav2 territory exact erosion of the staircase outline {t_exact:.3f} s "
        f"(area {exact.area_m2:.1f} m²) vs outline simplified by one cell {t_terr:.3f} s "
        f"(area {terr.area_m2:.1f} m², ratio {t_exact / t_terr:.1f}x faster)"
    )
    t_edt, inflated = best_of(lambda: raster_inflation(grid.free, grid.resolution_m, R + 0.1), 3)
    ours = polygons_to_mask(terr.geometry, grid.shape, grid.resolution_m, grid.origin_xy_m)
    print(
        f"nav2 warehouse 1006x1674: load {t_load:.3f} s, territory {t_terr:.3f} s "
        f"(area {terr.area_m2:.1f} m², {terr.n_components} pieces); raster EDT baseline "
        f"{t_edt:.3f} s (ratio {t_terr / t_edt:.1f}x); cells agreeing with the raster "
        f"{(ours == inflated).mean() * 100:.2f} %"
    )


def bench_example() -> None:
    t_load, m = best_of(load_example, 3)
    t_terr, terr = best_of(lambda: territory(m), 3)
    res = 0.05
    xmin, ymin, xmax, ymax = m.boundary.bounds
    shape = (round((ymax - ymin) / res), round((xmax - xmin) / res))
    free = polygons_to_mask(m.free_space, shape, res, (xmin, ymin))
    t_edt, _ = best_of(lambda: raster_inflation(free, res, R + 0.25), 3)
    print(
        f"example warehouse 60x40 m ({len(m.markers)} markers, σ grid "
        f"{terr.settings.grid_resolution_m} m): load {t_load * 1e3:.1f} ms, territory "
        f"{t_terr:.3f} s (area {terr.area_m2:.1f} m², narrowest passage "
        f"{terr.narrowest_passage_m:.2f} m); raster EDT at {res} m without σ {t_edt:.3f} s "
        f"(ratio {t_terr / t_edt:.1f}x)"
    )


def bench_sigma() -> None:
    """σ(p) throughput: vectorised sight lines vs a per-pair Python loop (same run, subset)."""
    m = load_example()
    rng = np.random.default_rng(0)
    pts = rng.uniform((0.0, 0.0), (60.0, 40.0), size=(20_000, 2))
    t_vec, _ = best_of(lambda: localisation_error(m, pts), 2)
    few = pts[:300]
    obstacles = shapely.union_all(m.obstacles)
    shapely.prepare(obstacles)

    def loop() -> int:
        seen = 0
        for p in few:
            for k in m.markers:
                d = math.hypot(k.x_m - p[0], k.y_m - p[1])
                if 1e-9 < d <= m.sensor.max_range_m:
                    seg = shapely.LineString([p, (k.x_m, k.y_m)])
                    inner = shapely.intersection(seg, obstacles)
                    seen += m.boundary.covers(seg) and inner.length < 1e-7
        return seen

    t_loop, _ = best_of(loop, 1)
    per_vec = t_vec / len(pts)
    per_loop = t_loop / len(few)
    print(
        f"σ(p) on the example map: {per_vec * 1e6:.1f} µs/point vectorised ({len(pts)} points), "
        f"{per_loop * 1e6:.0f} µs/point per-pair loop (ratio {per_loop / per_vec:.0f}x)"
    )


if __name__ == "__main__":
    bench_nav2()
    bench_example()
    bench_sigma()
