"""Per-stage latency of a plan on the bundled example warehouse, the map prepared (cached) once.

Prints the median over ``--repeat`` runs of each stage (candidates = attach + k routes, splines,
profile = yaw search + grid-only profiles (the lower bounds), geometry = paths bent for time and
their yaw search, verification = the dense profiles of the paths branch and bound simulates +
closed-loop simulations, samples) and the total
(goal <= 0.25 s), against baselines measured in the same run: the uncached query (prepare_map +
plan), the query without branch and bound (every candidate verified), and, for the reuse of
verified plans across queries (``plan_prepared(..., reuse=True)``), a repeated query answered
from the map's stored plans against the fresh plan (checked to be the same result).

    python bench/plan_latency.py [--repeat 3] [--k 5] [--profile] [--speed-stage]

``--profile``: cProfile of one more fresh plan (cumulative and own time, top 30 each).
``--speed-stage``: the profile and geometry stages alone (``bench/_speed_stage.py``), in CPU time,
best of ``--repeat``, against the plan's median CPU time (a RESULT line).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.maps import load_example  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _speed_stage as speed_stage  # noqa: E402
from _report import result as report  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--speed-stage", action="store_true")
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
    rows = [c.to_dict() for c in result.candidates]
    # Load-independent size of the verification: control cycles simulated (1 ms each).
    hold_s = opts.verify_settings().hold_s
    cycles = (
        sum(
            c.get("simulated_profiles", 0)
            * ((c["verified_duration_s"] or c["lower_bound_s"]) + hold_s)
            for c in rows
            if c.get("simulated_profiles")
        )
        / opts.verify_settings().dt_s
    )
    if all("simulated_cycles" in c for c in rows if c.get("simulated_profiles")):
        # Counted by the verification itself (lanes stopped at a breach count what they ran).
        cycles = sum(c.get("simulated_cycles", 0) for c in rows)
    print(
        f"example warehouse query {start} -> {goal}: {result.status}, "
        f"{result.duration_s:.2f} s path, {len(result.candidates)} candidates"
    )
    for k, v in stages.items():
        if k != "total":
            print(f"  {k:<13} {statistics.median(v):7.3f} s")
    print(f"  {'total':<13} {total:7.3f} s   (goal <= 0.25 s; ratio to goal {total / 0.25:.2f})")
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
    reuse_report(prepared, start, goal, opts, result)
    if args.speed_stage:
        speed_stage.report(prepared, start, goal, opts, args.repeat, statistics.median(cpu))
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        plan_prepared(prepared, start, goal, opts)
        prof.disable()
        stats = pstats.Stats(prof)
        stats.sort_stats("cumulative").print_stats(30)
        stats.sort_stats("tottime").print_stats(30)


def reuse_report(prepared, start, goal, opts: PlanOptions, fresh) -> None:
    """A repeated query from the map's stored plans vs a fresh plan; the results must agree."""
    t0 = time.perf_counter()
    first = plan_prepared(prepared, start, goal, opts, reuse=True)  # planned and stored
    stored_s = time.perf_counter() - t0
    hits = []
    for _ in range(20):
        t0 = time.perf_counter()
        hit = plan_prepared(prepared, start, goal, opts, reuse=True)
        hits.append(time.perf_counter() - t0)
    same = hit is first and hit.duration_s == fresh.duration_s
    hit_s = statistics.median(hits)
    print(
        f"reuse: first {stored_s:.3f} s (planned, stored); repeated query {hit_s * 1e3:.3f} ms "
        f"(median of 20), same verified result as the fresh plan: {same}"
    )
    report(
        "plan latency, a repeated query answered from the map's stored plans",
        hit_s,
        "s",
        baseline="the fresh plan of the same query, same run",
        baseline_value=stored_s,
        goal="<= 0.01",
        note=f"same verified result as the fresh plan: {same}",
    )


if __name__ == "__main__":
    main()
