"""Verified plans of long routes: the Moving AI warehouse at 3 m cells (0.5 km) and 7.5 m (1.2 km).

Map: ``../shared/maps/movingai/warehouse-10-20-10-2-1.map`` (161 × 63 cells), prepared once per
cell size (not timed here; ``bench/scaling.py`` and ``bench/skeleton_build.py`` time builds). Query:
the scenario file's longest (start and goal cell centres, yaw 0). Each figure is the wall time of
``plan_prepared`` (best of ``--repeats``; CPU time and load average beside it), goal ≤ 1 s for the
0.5 km route and ≤ 1.5 s for the 1.2 km one, against two baselines measured in the same run:
the bundled example's query (85 m: how cost grows with length) and the same long query verified
with the earlier refinement (``refine_time_tolerance=0``: bisection to 2 % of the factor). A
median-length scenario is planned first, untimed, on each map. The
result must stay verified from start to goal: the figures count the control cycles simulated.

    python bench/long_routes.py [--quick] [--cells 3,7.5] [--repeats 1] [--profile] [--speed-stage]

``--quick``: the 3 m map only. ``--profile``: cProfile of one plan per map (cumulative, top 30).
``--speed-stage``: the profile and geometry stages alone (``bench/_speed_stage.py``), in CPU
time, best of ``--repeats``, against the plan's CPU time (a RESULT line).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from dataclasses import replace
from pathlib import Path
from unittest import mock

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import _speed_stage as speed_stage  # noqa: E402
from _report import result  # noqa: E402

from planner.maps import load_example  # noqa: E402
from planner.maps.movingai import load_movingai_map, load_scenarios  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402
from planner.types import Pose  # noqa: E402

MAI = REPO.parent / "shared" / "maps" / "movingai"
MAP = MAI / "warehouse-10-20-10-2-1.map"
SCEN = MAI / "warehouse-10-20-10-2-1-random-1.scen"
GOALS_S = {3.0: 1.0, 7.5: 1.5}


def timed_plan(prepared, start, goal, options, repeats: int):
    """Best wall time (s), its CPU time (s) and the last result."""
    best = (float("inf"), 0.0, None)
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = plan_prepared(prepared, start, goal, options)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if wall < best[0]:
            best = (wall, cpu, res)
    return best


_VERIFY_SETTINGS = PlanOptions.verify_settings


def _earlier_settings(self: PlanOptions):
    """The verification settings before the refinement's time tolerance (the baseline)."""
    return replace(_VERIFY_SETTINGS(self), refine_time_tolerance=0.0)


def cycles(res) -> int:
    """Control cycles the verification simulated over every candidate."""
    return int(sum(c.to_dict().get("simulated_cycles") or 0 for c in res.candidates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cells", default="3,7.5", help="cell sizes (m)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--speed-stage", action="store_true")
    args = ap.parse_args()
    if not MAP.exists():
        print(f"{MAP} is absent: nothing measured")
        return
    cells = [3.0] if args.quick else [float(c) for c in args.cells.split(",")]
    options = PlanOptions()
    example = prepare_map(load_example())
    q = example.example_query
    plan_prepared(example, q["start"], q["goal"], options)  # compiled kernels loaded, untimed
    short_s, short_cpu, short = timed_plan(example, q["start"], q["goal"], options, args.repeats)
    print(f"example query: {short.length_m:.0f} m, {short_s:.2f} s wall, {short_cpu:.2f} s CPU")
    for cell in cells:
        t0 = time.perf_counter()
        prepared = prepare_map(load_movingai_map(MAP, cell))
        prep_s = time.perf_counter() - t0
        by_length = sorted(load_scenarios(SCEN, cell), key=lambda s: s.optimal_length_m)
        scen, warm = by_length[-1], by_length[len(by_length) // 2]
        start, goal = Pose(*scen.start_xy_m, 0.0), Pose(*scen.goal_xy_m, 0.0)
        # A shorter query first, untimed: the map's lazily built indexes are then in place for
        # both timed plans alike.
        plan_prepared(prepared, Pose(*warm.start_xy_m, 0.0), Pose(*warm.goal_xy_m, 0.0), options)
        wall, cpu, res = timed_plan(prepared, start, goal, options, args.repeats)
        stages = ", ".join(f"{k} {v:.2f}" for k, v in res.stage_times_s.items() if k != "total")
        print(
            f"{cell:g} m cells (prepared in {prep_s:.1f} s): {res.status}, {res.length_m:.0f} m, "
            f"T {res.duration_s:.2f} s (T_lb {res.lower_bound_s:.2f}); plan {wall:.2f} s wall, "
            f"{cpu:.2f} s CPU; {cycles(res) / 1e6:.2f} M cycles; stages: {stages}"
        )
        with mock.patch.object(PlanOptions, "verify_settings", _earlier_settings):
            old_wall, old_cpu, old_res = timed_plan(prepared, start, goal, options, 1)
        print(
            f"  earlier refinement: plan {old_wall:.2f} s wall, {old_cpu:.2f} s CPU, "
            f"{cycles(old_res) / 1e6:.2f} M cycles, T {old_res.duration_s:.2f} s"
        )
        load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
        km = res.length_m / 1e3
        result(
            f"verified plan, {km:.2f} km route (Moving AI warehouse at {cell:g} m cells)",
            wall,
            "s",
            goal=f"<= {GOALS_S.get(cell, 1.5)}",
            note=f"CPU {cpu:.2f} s, {cycles(res) / 1e6:.2f} M cycles simulated; load {load}",
        )
        result(
            f"verified plan, {km:.2f} km route vs the example query",
            wall,
            "s",
            baseline=f"example query ({short.length_m:.0f} m), same run",
            baseline_value=short_s,
            note=f"length ratio {res.length_m / short.length_m:.1f}",
        )
        result(
            f"verified plan, {km:.2f} km route vs the earlier refinement",
            wall,
            "s",
            baseline="refine_time_tolerance=0 (bisection to 2 % of the factor), same run",
            baseline_value=old_wall,
            note=f"verified {res.duration_s:.2f} s vs {old_res.duration_s:.2f} s",
        )
        if args.speed_stage:
            speed_stage.report(prepared, start, goal, options, args.repeats, cpu)
        if args.profile:
            prof = cProfile.Profile()
            prof.enable()
            plan_prepared(prepared, start, goal, options)
            prof.disable()
            pstats.Stats(prof).sort_stats("cumulative").print_stats(30)


if __name__ == "__main__":
    main()
