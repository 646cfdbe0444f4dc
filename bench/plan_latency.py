"""Per-stage latency of a plan on the bundled example warehouse, the map prepared (cached) once.

Prints the median over ``--repeat`` runs of each stage (candidates = attach + k routes, splines,
profile = yaw search + profiles, verification = closed-loop simulations, samples) and the total
(goal < 1 s on one core), against two baselines measured in the same run: the uncached query
(prepare_map + plan) and the query without branch and bound (every candidate verified).

    python bench/plan_latency.py [--repeat 3] [--k 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.maps import load_example  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--k", type=int, default=5)
    args = ap.parse_args()
    m = load_example()
    t0 = time.perf_counter()
    prepared = prepare_map(m)
    prepare_s = time.perf_counter() - t0
    q = prepared.example_query
    start, goal = q["start"], q["goal"]
    opts = PlanOptions(k=args.k)
    plan_prepared(prepared, start, goal, opts)  # warm-up: compiled kernels loaded
    stages: dict[str, list[float]] = {}
    totals = []
    cpu = []
    result = None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        c0 = time.process_time()
        result = plan_prepared(prepared, start, goal, opts)
        cpu.append(time.process_time() - c0)
        totals.append(time.perf_counter() - t0)
        for k, v in result.stage_times_s.items():
            stages.setdefault(k, []).append(v)
    t0 = time.perf_counter()
    plan_prepared(prepared, start, goal, PlanOptions(k=args.k, exhaustive=True))
    exhaustive_s = time.perf_counter() - t0
    total = statistics.median(totals)
    # Load-independent size of the verification: control cycles simulated (1 ms each).
    hold_s = opts.verify_settings().hold_s
    cycles = (
        sum(
            c.get("simulated_profiles", 0)
            * ((c["verified_duration_s"] or c["lower_bound_s"]) + hold_s)
            for c in result.candidates
            if c.get("simulated_profiles")
        )
        / opts.verify_settings().dt_s
    )
    if all("simulated_cycles" in c for c in result.candidates if c.get("simulated_profiles")):
        # Counted by the verification itself (lanes stopped at a breach count what they ran).
        cycles = sum(c.get("simulated_cycles", 0) for c in result.candidates)
    print(
        f"example warehouse query {start} -> {goal}: {result.status}, "
        f"{result.duration_s:.2f} s path, {len(result.candidates)} candidates"
    )
    for k, v in stages.items():
        if k != "total":
            print(f"  {k:<13} {statistics.median(v):7.3f} s")
    print(f"  {'total':<13} {total:7.3f} s   (goal < 1 s; ratio to goal {total / 1.0:.2f})")
    # CPU time of this process (all its threads): the load-insensitive figure; run under
    # `NUMBA_NUM_THREADS=1 taskset -c 0` for one core.
    print(f"  {'total CPU':<13} {statistics.median(cpu):7.3f} s   (process_time, median)")
    ver = statistics.median(stages["verification"])
    print(
        f"verification simulated ~{cycles / 1e6:.2f} M control cycles: "
        f"{cycles / ver / 1e6:.2f} M cycles/s on this machine now"
    )
    print(
        f"baseline uncached (prepare_map {prepare_s:.3f} s + query): ratio cached/uncached "
        f"{total / (prepare_s + total):.3f}"
    )
    print(
        f"baseline without branch and bound: {exhaustive_s:.3f} s; ratio {total / exhaustive_s:.3f}"
    )


if __name__ == "__main__":
    main()
