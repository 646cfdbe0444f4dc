"""Export timings on a long synthetic plan: VDA 5050 (spline cut vs sample fit), nav Path, GeoJSON.

Prints each figure and its ratio to a baseline measured in the same run (parsing the plan's path
samples, the work every export does first). Run: ``python bench/bench_exports.py``.
"""

from __future__ import annotations

import sys
import time
from datetime import UTC, datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from api.exports import path_samples  # noqa: E402
from api.exports.geojson import plan_to_geojson  # noqa: E402
from api.exports.nav_path import plan_to_nav_path  # noqa: E402
from api.exports.vda5050 import plan_to_order  # noqa: E402
from tests.api.synthetic_plan import exact_nurbs, synthetic_plan  # noqa: E402


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    plan = synthetic_plan(ds_m=0.01)  # ~1100 samples
    with_spline = {**plan, "spline": exact_nurbs()}
    when = datetime.now(UTC)
    base = best_of(lambda: path_samples(plan))
    rows = {
        "vda5050 (fit per edge)": best_of(lambda: plan_to_order(plan, timestamp=when)),
        "vda5050 (cut plan spline)": best_of(lambda: plan_to_order(with_spline, timestamp=when)),
        "nav_msgs/Path": best_of(lambda: plan_to_nav_path(plan)),
        "geojson": best_of(lambda: plan_to_geojson(plan)),
    }
    print(f"samples: {len(plan['path'])}; baseline path_samples: {1e3 * base:.2f} ms")
    for name, t in rows.items():
        print(f"{name:28s} {1e3 * t:8.2f} ms   ×{t / base:6.1f} baseline")


if __name__ == "__main__":
    main()
