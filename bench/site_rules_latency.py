"""Plan latency with site rules and a payload against the plain plan, same map, same run.

The bundled example warehouse is prepared once per variant (the keep-out changes the territory,
so the variants with it have their own preparation, not timed); then the example query is
planned ``--repeat`` times per variant, interleaved so load drifts hit every variant alike:

- plain: the seed vehicle, no zones (the baseline);
- zones: a 0.5 m/s speed zone over the middle of the hall and a keep-out block;
- payload: the seed vehicle carrying 60 kg 0.1 m off centre at 0.9 m;
- both.

Prints the median wall and CPU time of each and its ratio to plain (no goal: the cost of the
rules is reported, not judged), and the load average.

    python bench/site_rules_latency.py [--repeat 3] [--k 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import shapely  # noqa: E402
from _report import result  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from dynamics.payload import Payload  # noqa: E402
from planner.maps import load_example  # noqa: E402
from planner.maps.model import SpeedZone  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402


def _variants(m):
    x0, y0, x1, y1 = m.boundary.bounds
    w, h = x1 - x0, y1 - y0
    zone = SpeedZone(shapely.box(x0 + 0.3 * w, y0, x0 + 0.7 * w, y1), 0.5, "slow middle")
    keep = shapely.box(x0 + 0.45 * w, y0 + 0.02 * h, x0 + 0.5 * w, y0 + 0.08 * h)
    ruled = replace(m, speed_zones=(zone,), keepouts=(keep,))
    loaded = Vehicle(payload=Payload(60.0, (0.1, 0.0), 0.9))
    return {
        "plain": (m, Vehicle()),
        "zones": (ruled, Vehicle()),
        "payload": (m, loaded),
        "both": (ruled, loaded),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--k", type=int, default=3)
    args = ap.parse_args()
    m = load_example()
    q = m.metadata["example_query"]
    start, goal = q["start"], q["goal"]
    prepared = {}
    for name, (mm, vehicle) in _variants(m).items():
        prepared[name] = (prepare_map(mm, vehicle), PlanOptions(k=args.k, vehicle=vehicle))
        out = plan_prepared(prepared[name][0], start, goal, prepared[name][1])  # warm-up
        print(f"{name:<8} {out.status}: {out.duration_s or float('nan'):.2f} s path")
    wall: dict[str, list[float]] = {k: [] for k in prepared}
    cpu: dict[str, list[float]] = {k: [] for k in prepared}
    for _ in range(args.repeat):
        for name, (pm, opts) in prepared.items():
            t0, c0 = time.perf_counter(), time.process_time()
            plan_prepared(pm, start, goal, opts)
            cpu[name].append(time.process_time() - c0)
            wall[name].append(time.perf_counter() - t0)
    base_wall = statistics.median(wall["plain"])
    base_cpu = statistics.median(cpu["plain"])
    print(f"load average {os.getloadavg()[0]:.2f}")
    for name in prepared:
        w, c = statistics.median(wall[name]), statistics.median(cpu[name])
        print(f"  {name:<8} wall {w:7.3f} s ({w / base_wall:4.2f}×)  cpu {c:7.3f} s")
        if name != "plain":
            result(
                f"plan latency, example warehouse, {name} vs plain (CPU)",
                c,
                "s",
                baseline="plain plan, same query, same run",
                baseline_value=base_cpu,
                note=f"wall {w:.3f} s vs {base_wall:.3f} s; load {os.getloadavg()[0]:.2f}",
            )


if __name__ == "__main__":
    main()
