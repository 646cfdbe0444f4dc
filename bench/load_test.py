"""HTTP load test on loopback: 50 and 200 concurrent clients planning on a cached map.

Starts the service (uvicorn subprocess, its own data directory in a temporary folder, ``--workers``
plan processes), stores the bundled example warehouse, prepares it once (territory + skeleton are
then cached), and drives ``POST /v1/maps/{id}/plans`` with an asyncio ``httpx`` client per level:
every client loops over short random valid queries until the level's time is up or its request
cap is reached, then the level drains. Bounded in count and time; stops the server by itself.

Figures per level: throughput (plans/s) as a ratio against one client measured in the same run,
p50/p99 latency, errors (any non-200, by status; goal 0), server RSS (server + worker processes)
before and after. A final repeat of the 50-client level checks for an RSS growth trend.

The clients cycle through 24 station-to-station queries, as a fleet does: after the first few,
the workers answer them from the map's stored plans (``planner.plan_cache``). Goal: >= 20
plans/s at 50 clients on 2 cores.

Usage: ``python bench/load_test.py [--quick] [--duration-s S] [--levels 50,200] [--profile]``.
Loopback only: the server binds 127.0.0.1 and the client talks to nothing else. ``--profile``:
no server; the app in-process (work on threads) answers the same queries twice over, and the
CPU time of each server-side step per request is printed (where a cached plan's time goes).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _report import result  # noqa: E402

from tests.api.server import Server  # noqa: E402


def short_queries(n: int, seed: int = 11) -> list[dict]:
    """``n`` valid start/goal pairs 4–12 m apart in the example map's territory."""
    from dynamics import Vehicle
    from planner.batch import random_queries
    from planner.maps import load_example
    from planner.space.ezone import territory

    geom = territory(load_example(), Vehicle()).geometry
    out = []
    for q in random_queries(geom, 40 * n, seed, min_separation_m=4.0):
        if math.hypot(q.goal.x_m - q.start.x_m, q.goal.y_m - q.start.y_m) <= 12.0:
            d = q.to_dict()
            out.append({"start": d["start"], "goal": d["goal"]})
        if len(out) == n:
            break
    return out


def server_rss_mb(pid: int) -> float:
    """Resident memory of the server process and all its children (MB)."""
    try:
        proc = psutil.Process(pid)
        procs = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return math.nan
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            continue
    return total / 1e6


async def run_level(
    url: str, map_id: str, queries: list[dict], clients: int, duration_s: float, cap: int
) -> dict:
    """``clients`` concurrent loops for ``duration_s`` (at most ``cap`` requests in all)."""
    latencies: list[float] = []
    statuses: Counter = Counter()
    issued = 0
    stop_at = time.perf_counter() + duration_s
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, timeout=300.0, limits=limits) as http:

        async def client(k: int) -> None:
            nonlocal issued
            i = k
            while time.perf_counter() < stop_at and issued < cap:
                issued += 1
                body = queries[i % len(queries)]
                i += clients
                t0 = time.perf_counter()
                try:
                    r = await http.post(f"/v1/maps/{map_id}/plans", json=body)
                    statuses[r.status_code] += 1
                except httpx.HTTPError as exc:
                    statuses[type(exc).__name__] += 1
                latencies.append(time.perf_counter() - t0)

        t0 = time.perf_counter()
        await asyncio.gather(*(client(k) for k in range(clients)))
        wall = time.perf_counter() - t0
    ok = statuses.get(200, 0)
    lat = sorted(latencies)
    return {
        "clients": clients,
        "requests": len(latencies),
        "ok": ok,
        "errors": len(latencies) - ok,
        "statuses": dict(statuses),
        "wall_s": wall,
        "throughput": ok / wall if wall > 0 else math.nan,
        "p50_s": statistics.median(lat) if lat else math.nan,
        "p99_s": float(np.percentile(lat, 99)) if lat else math.nan,
    }


def profile_steps(queries: list[dict], rounds: int = 2) -> None:
    """CPU time per request of each server-side step, the app in-process (see ``--profile``)."""
    import collections
    import functools

    import api.store as store_mod
    from api import worker
    from planner.maps import load_example, map_to_json
    from planner.pipeline import PlanResult
    from tests.api.conftest import make_client

    spent: collections.Counter = collections.Counter()

    def timed(owner, name: str) -> None:
        fn = getattr(owner, name)

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.thread_time() - t0

        setattr(owner, name, wrapper)

    for name in ("get_map", "get_prepared", "add_plan"):
        timed(store_mod.Store, name)
    timed(worker, "plan_task")
    timed(PlanResult, "to_dict")
    with tempfile.TemporaryDirectory(prefix="omniplan-prof-") as tmp, make_client(Path(tmp)) as c:
        map_id = c.post("/v1/maps", json=map_to_json(load_example())).json()["id"]
        assert c.get(f"/v1/maps/{map_id}/territory").status_code == 200
        for q in queries:  # planned and stored once
            c.post(f"/v1/maps/{map_id}/plans", json=q)
        spent.clear()
        c0 = time.process_time()
        n = 0
        for _ in range(rounds):
            for q in queries:
                assert c.post(f"/v1/maps/{map_id}/plans", json=q).status_code == 200
                n += 1
        total = time.process_time() - c0
    print(f"in-process, stored plans: {total / n * 1e3:.1f} ms CPU per request, of which")
    for name, t in spent.most_common():
        print(f"  {name:<14} {t / n * 1e3:6.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="15 s per level")
    parser.add_argument("--duration-s", type=float, default=None, help="seconds per level")
    parser.add_argument("--levels", default="50,200")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-requests", type=int, default=2000, help="cap per level")
    parser.add_argument("--profile", action="store_true", help="server steps, in-process")
    args = parser.parse_args()
    if args.profile:
        profile_steps(short_queries(24))
        return
    duration = args.duration_s or (15.0 if args.quick else 40.0)
    levels = [int(x) for x in args.levels.split(",") if x.strip()]
    queries = short_queries(24)
    with tempfile.TemporaryDirectory(prefix="omniplan-load-") as tmp:
        server = Server(
            Path(tmp) / "data",
            workers=args.workers,
            # Queue every client's request rather than shedding load (the default of 64 places
            # would answer the 200-client level partly with 429 client-busy by design).
            OMNIPLAN_MAX_QUEUED_PLANS=str(max(levels) + 16),
            OMNIPLAN_PLAN_DEADLINE_S="300",
        )
        server.start(timeout_s=180)
        try:
            with server.client() as http:
                from planner.maps import load_example, map_to_json

                map_id = http.post("/v1/maps", json=map_to_json(load_example())).json()["id"]
                assert http.get(f"/v1/maps/{map_id}/territory").status_code == 200  # prepare
                for q in queries[: 2 * args.workers]:  # every worker has the map cached
                    http.post(f"/v1/maps/{map_id}/plans", json=q)
            pid = server.proc.pid
            rss0 = server_rss_mb(pid)
            single = asyncio.run(run_level(server.url, map_id, queries, 1, min(duration, 20.0), 12))
            print(
                f"1 client: {single['ok']} plans, {single['throughput']:.2f} plans/s, "
                f"p50 {single['p50_s']:.3f} s"
            )
            rows = []
            # The first level again, twice: under identical load RSS must level off.
            for clients in [*levels, levels[0], levels[0]]:
                before = server_rss_mb(pid)
                lv = asyncio.run(
                    run_level(server.url, map_id, queries, clients, duration, args.max_requests)
                )
                lv["rss_before_mb"], lv["rss_after_mb"] = before, server_rss_mb(pid)
                rows.append(lv)
                print(
                    f"{clients:4d} clients: {lv['requests']} requests in {lv['wall_s']:.1f} s, "
                    f"{lv['throughput']:.2f} plans/s, p50 {lv['p50_s']:.2f} s, "
                    f"p99 {lv['p99_s']:.2f} s, errors {lv['errors']} {lv['statuses']}, "
                    f"RSS {lv['rss_before_mb']:.0f} -> {lv['rss_after_mb']:.0f} MB"
                )
        finally:
            server.kill()
    for lv in rows[: len(levels)]:
        c = lv["clients"]
        result(
            f"load: throughput at {c} concurrent clients",
            lv["throughput"],
            "plans/s",
            baseline="1 client, same server and queries",
            baseline_value=single["throughput"],
            note=f"p50 {lv['p50_s']:.2f} s, p99 {lv['p99_s']:.2f} s, {lv['requests']} requests",
        )
        result(
            f"load: errors at {c} concurrent clients",
            float(lv["errors"]),
            "count",
            goal="<= 0",
            note=f"statuses {lv['statuses']}",
        )
    prev, last = rows[-2], rows[-1]
    if last["clients"] == 50:
        # The last level repeats the first: each worker has planned and stored the 24 queries by
        # then (the first level is mostly fresh plans: each worker plans each query once).
        result(
            "load: plans/s at 50 concurrent clients, 2 workers, fleet queries repeating",
            last["throughput"],
            "plans/s",
            goal=">= 20",
            note=f"the last of three 50-client levels (stored plans warm); first level "
            f"{rows[0]['throughput']:.2f} plans/s, 1 client {single['throughput']:.2f} plans/s; "
            f"load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}",
        )
    trail = " -> ".join(f"{r['rss_after_mb']:.0f}" for r in rows)
    result(
        f"load: server RSS after the last of two identical {last['clients']}-client levels",
        last["rss_after_mb"],
        "MB",
        baseline="RSS after the one before it",
        baseline_value=prev["rss_after_mb"],
        goal="<= 1.05",
        note=f"MB at start {rss0:.0f}, after each level {trail}",
    )


if __name__ == "__main__":
    main()
