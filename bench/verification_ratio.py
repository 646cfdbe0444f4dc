"""Verified time / profile lower bound, local tightening vs the uniform speed-scale baseline.

On the example warehouse query's candidates (splines, chosen yaw law, untightened profile = the
lower bound T_lb), each candidate is verified by closed-loop simulation (burden, rfpt6 tuned) with
local tightening and with the uniform bisection. Printed per candidate and as medians: verified /
T_lb (goal <= 1.15) for both, local / uniform time ratio (<= 1 means local is faster), and the
simulations each needed.

Narrow aisles: the Moving AI warehouse (``../shared/maps/movingai``) at 1.2 m cells with a vehicle
of side 0.6 m, ``--narrow`` scenario routes of 10-60 m planned end to end (k = 3): verified /
T_lb of each chosen plan, max and median (goal <= 1.15 on every map and vehicle). Why they are
higher than the seed vehicle's (``--diagnose``): where a force limit binds, the burden's spring
(15 kg, 1.3 Hz, barely damped) pulls on a wheel already at its traction limit, and the 0.6 m
vehicle's tip-over lever (0.17 m to an edge) leaves little room; tightening buys that margin (see
``planner.verify.sweep._sweep`` for how its rounds go on). The steps of the path
acceleration at switches, which the controller overshot (1.2 m/s² beyond a -2.4 -> -4.4 m/s²
step tipped route #1), are ramped over ``VerifySettings.reference_shaping_s``.

    python bench/verification_ratio.py [--k 5] [--narrow 8] [--profile] [--diagnose]

``--profile``: cProfile of the narrow-aisle plans (cumulative, top 30). ``--diagnose``: for each
narrow-aisle plan, the closed-loop failures of its untightened profile, one line per episode:
when and where, the limit binding there, the path acceleration step that starts it, the nominal
traction use (|F_f| / μ F_z) of each wheel, the burden's spring force and the controller's
deformation |r_def − r_des| (what the tightening has to buy a margin against).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.graph.candidates import find_candidates  # noqa: E402
from planner.maps import load_example  # noqa: E402
from planner.path.path_cache import CachedPath  # noqa: E402
from planner.path.splines import SplineError, fit_spline  # noqa: E402
from planner.pipeline import (  # noqa: E402
    PlanOptions,
    choose_heading,
    prepare_map,
)
from planner.space.clearance import path_clearance  # noqa: E402
from planner.speed.profile import time_optimal_profile  # noqa: E402
from planner.types import as_pose  # noqa: E402
from planner.verify.local import verify_local  # noqa: E402
from planner.verify.uniform import verify_uniform  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--narrow", type=int, default=8, help="narrow-aisle routes (0: none)")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--diagnose", action="store_true")
    args = ap.parse_args()
    if args.narrow:
        narrow_aisles(args.narrow, args.profile, args.diagnose)
    prepared = prepare_map(load_example())
    q = prepared.example_query
    start, goal = as_pose(q["start"], "start"), as_pose(q["goal"], "goal")
    opts = PlanOptions(k=args.k)
    settings = opts.verify_settings()
    geom = prepared.territory.geometry
    cands = find_candidates(
        prepared.routes(), prepared.territory, start, goal, prepared.vehicle, k=args.k
    )
    rows = []
    for i, cand in enumerate(cands):
        try:
            spline = fit_spline(cand.points, geom, opts.spline_margin_m, cand.clearance_m)
        except SplineError:
            continue
        path = CachedPath(spline)
        clearance, _ = path_clearance(spline, geom)
        heading, _ = choose_heading(path, start, goal, prepared.vehicle, "auto", opts.heading_ds_m)
        base = time_optimal_profile(path, heading, prepared.vehicle, ds_m=opts.ds_m)
        t0 = time.perf_counter()
        loc = verify_local(base, clearance, settings)
        t_loc = time.perf_counter() - t0
        t0 = time.perf_counter()
        uni = verify_uniform(base, clearance, settings)
        t_uni = time.perf_counter() - t0
        rows.append((i, base.duration_s, loc, uni, t_loc, t_uni))
        print(
            f"#{i}: T_lb {base.duration_s:6.2f} s | local {loc.duration_s:6.2f} s "
            f"({'pass' if loc.passed else 'FAIL'}, {loc.simulated_profiles} sims, {t_loc:.2f} s) | "
            f"uniform {uni.duration_s:6.2f} s ({'pass' if uni.passed else 'FAIL'}, "
            f"{uni.simulated_profiles} sims, {t_uni:.2f} s)"
        )
    ok = [r for r in rows if r[2].passed and r[3].passed]
    if not ok:
        print("no candidate verified by both methods")
        return
    lr = [r[2].duration_s / r[1] for r in ok]
    ur = [r[3].duration_s / r[1] for r in ok]
    lu = [r[2].duration_s / r[3].duration_s for r in ok]
    print(
        f"verified / lower bound, local:   median {statistics.median(lr):.3f}, max {max(lr):.3f}"
        " (goal <= 1.15)"
    )
    print(f"verified / lower bound, uniform: median {statistics.median(ur):.3f}, max {max(ur):.3f}")
    print(f"local / uniform verified time:   median {statistics.median(lu):.3f}, max {max(lu):.3f}")
    print(
        f"wall time local / uniform:       median "
        f"{statistics.median([r[4] / r[5] for r in ok]):.3f}"
    )


def narrow_aisles(n: int, profile: bool, diagnose: bool = False) -> None:
    """Verified / T_lb of ``n`` plans on the narrow-aisle warehouse with a 0.6 m vehicle."""
    from dataclasses import replace

    from dynamics.vehicle import Vehicle
    from planner.maps.movingai import load_movingai_map, load_scenarios
    from planner.pipeline import plan_prepared

    mai = Path(__file__).resolve().parents[2] / "shared" / "maps" / "movingai"
    if not (mai / "warehouse-10-20-10-2-1.map").exists():
        print("narrow aisles: the Moving AI warehouse is absent, not measured")
        return
    vehicle = replace(Vehicle(), side_m=0.6)
    prepared = prepare_map(load_movingai_map(mai / "warehouse-10-20-10-2-1.map", 1.2), vehicle)
    scen = load_scenarios(mai / "warehouse-10-20-10-2-1-random-1.scen", 1.2)
    routes = [q for q in scen if 10.0 < q.optimal_length_m < 60.0][:n]
    prof = cProfile.Profile() if profile else None
    ratios = []
    for i, q in enumerate(routes):
        if prof:
            prof.enable()
        res = plan_prepared(prepared, (*q.start_xy_m, 0.0), (*q.goal_xy_m, 0.0), PlanOptions(k=3))
        if prof:
            prof.disable()
        if res.status != "ok":
            print(f"narrow #{i}: {res.status} ({res.reason[:80]})")
            continue
        ratios.append(res.duration_s / res.lower_bound_s)
        print(
            f"narrow #{i}: {res.length_m:5.1f} m, T {res.duration_s:6.2f} s, T_lb "
            f"{res.lower_bound_s:6.2f} s, ratio {ratios[-1]:.3f}, τ min "
            f"{float(res.profile.tightening.min()):.2f}, {res.verification.rounds} rounds"
        )
        if diagnose:
            failure_episodes(res.profile, prepared.territory.geometry)
    if ratios:
        print(
            f"narrow aisles (0.6 m vehicle), verified / lower bound: median "
            f"{statistics.median(ratios):.3f}, max {max(ratios):.3f} over {len(ratios)} plans"
            f" (goal <= 1.15); load {', '.join(f'{v:.1f}' for v in os.getloadavg())}"
        )
    if prof:
        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)


def failure_episodes(verified, geometry) -> None:
    """Print the closed-loop failures of the untightened profile behind ``verified``."""
    import numpy as np

    from planner.verify.verdict import VerifySettings, verify

    base = time_optimal_profile(
        verified.path, verified.heading, verified.vehicle, s_grid=verified.s, zones=verified.zones
    )
    clearance, _ = path_clearance(verified.path.path, geometry)
    verdict = verify(base, clearance, VerifySettings(record_every=1))
    print(f"  untightened: {'; '.join(verdict.reasons) or 'passes'}")
    res = verdict.results[0]
    s_t, _, u_t = base.states_at(res.t)
    drive, vertical = base.forces_at(s_t)
    mu = base.vehicle.mu or math.inf
    low = res.vertical.min(axis=1) < base.vehicle.f_safe
    bad = np.flatnonzero(low | res.slipping.any(axis=1))
    for ep in np.split(bad, np.flatnonzero(np.diff(bad) > 5) + 1) if bad.size else []:
        k, j = int(ep[0]), max(int(ep[0]) - 3, 0)
        label = next((b[2] for b in base.binding if b[0] <= s_t[k] < b[1]), "?")
        use = np.abs(drive[k]) / (mu * vertical[k])
        deform = np.abs(res.accel_deformed[k] - res.accel_desired[k])
        what = "F_safe" if low[ep].any() else "slip"
        print(
            f"  {what:6s} t {res.t[k]:6.2f}-{res.t[ep[-1]]:6.2f} s, s {s_t[k]:6.2f} m [{label}], "
            f"u {u_t[j]:5.2f} -> {u_t[k]:5.2f} m/s², nominal use {np.round(use, 2)}, "
            f"spring {res.spring_force_n[k]:4.0f} N, |r_def - r_des| {np.round(deform, 2)}"
        )


if __name__ == "__main__":
    main()
