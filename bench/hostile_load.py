"""Plan latency on the example map while another client hammers a huge map (issue 16).

Starts the service (uvicorn subprocess on 127.0.0.1, 2 plan workers, 1 preparation worker,
clients told apart by ``X-Client-Id``), stores the example warehouse (prepared before timing) and
an empty square hall of ``--side`` metres whose preparation takes minutes. Then:

1. unloaded: one client plans the example query ``--plans`` times, one after another;
2. loaded: the same, while ``--hammers`` threads of a second client loop over
   ``GET /v1/maps/{huge}/territory``, plans on the huge map and plans on the example map.
   The hammer runs in a process of its own, as another client machine would: threads in the
   victim's process reading its 150 kB answers added ~15 ms of the bench's own GIL contention to
   the victim's loaded p95 (server-side 37 ms vs client-side 52 ms).

Figure: p95 plan latency loaded vs unloaded from the same run (goal ≤ 2×); also how the
hammer's requests were answered (what overload looks like: 503 + Retry-After, not 504s). Every
loop is bounded in count and time; the server and its workers are stopped at the end. Run:
``python bench/hostile_load.py [--quick]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402

from planner.maps import load_example, map_to_geojson  # noqa: E402
from tests.api.conftest import square_map  # noqa: E402
from tests.api.server import Server  # noqa: E402

VICTIM = {"X-Client-Id": "victim"}
HAMMER = {"X-Client-Id": "hammer"}


def p95(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]


def plan_times(
    c: httpx.Client, example: str, query: dict, n: int, compute: list[float] | None = None
) -> tuple[list[float], Counter]:
    """``n`` sequential plans: their latencies (s) and status counts; the worker's own compute
    time of each goes to ``compute`` (it tells CPU contention from queueing)."""
    times, codes = [], Counter()
    for _ in range(n):
        t0 = time.perf_counter()
        r = c.post(f"/v1/maps/{example}/plans", json=query, headers=VICTIM)
        codes[r.status_code] += 1
        if r.status_code == 200:
            times.append(time.perf_counter() - t0)
            if compute is not None:
                compute.append(float(r.json().get("compute_time_s", float("nan"))))
    return times, codes


def _stored(r: httpx.Response) -> str:
    """The id of a map just uploaded; the server's answer itself if it did not store it."""
    if r.status_code not in (200, 201):
        raise SystemExit(f"map upload answered {r.status_code}: {r.text[:300]}")
    return r.json()["id"]


def warm_both_workers(url: str, example: str, query: dict) -> None:
    """Two clients at once, twice: each plan worker has loaded the example map."""

    def one(name: str) -> None:
        with httpx.Client(base_url=url, timeout=300) as c:
            for _ in range(2):
                c.post(f"/v1/maps/{example}/plans", json=query, headers={"X-Client-Id": name})

    threads = [threading.Thread(target=one, args=(f"warm-{i}",)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(600)


def hammer(url: str, requests: list[tuple[str, str, dict | None]], stop, out: Counter) -> None:
    """One hammering thread cycling through ``requests``: bounded by ``stop`` and 2,000 calls."""
    with httpx.Client(base_url=url, timeout=120) as c:
        for i in range(2000):
            if stop.is_set():
                return
            method, path, body = requests[i % len(requests)]
            try:
                r = c.request(method, path, json=body, headers=HAMMER)
                out[r.status_code] += 1
                if r.status_code in (429, 503):  # a polite client honours Retry-After (capped)
                    stop.wait(min(float(r.headers.get("retry-after", "1")), 2.0))
            except httpx.HTTPError as exc:
                out[type(exc).__name__] += 1


def hammer_process(
    url: str, calls: list[list[tuple[str, str, dict | None]]], stop, started, answers
) -> None:
    """The hammering client, in a process of its own: one thread per entry of ``calls``;
    ``started`` is set once they run; the status counts go to the ``answers`` queue once
    ``stop`` is set and every thread is done."""
    out = Counter()
    threads = [threading.Thread(target=hammer, args=(url, c, stop, out)) for c in calls]
    for t in threads:
        t.start()
    started.set()
    for t in threads:
        t.join(180)
    answers.put(dict(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=12, help="victim plans per phase")
    ap.add_argument("--hammers", type=int, default=4, help="hammering threads")
    ap.add_argument("--side", type=float, default=2000.0, help="huge hall side (m)")
    ap.add_argument("--quick", action="store_true", help="6 plans per phase, 1 km hall")
    args = ap.parse_args()
    n_plans, side = (6, 1000.0) if args.quick else (args.plans, args.side)
    m = load_example()
    query = dict(m.metadata["example_query"])
    with tempfile.TemporaryDirectory(prefix="omniplan-hostile-") as d:
        server = Server(
            Path(d),
            workers=2,
            OMNIPLAN_CLIENT_HEADER="X-Client-Id",
            OMNIPLAN_PLAN_DEADLINE_S="60",
            OMNIPLAN_PREPARE_BUDGET_S="600",
            OMNIPLAN_WARM_UP="true",
        ).start(timeout_s=180)
        try:
            with server.client(timeout_s=300) as c:
                example = _stored(c.post("/v1/maps", json=map_to_geojson(m), headers=VICTIM))
                assert c.get(f"/v1/maps/{example}/territory", headers=VICTIM).status_code == 200
                huge_map = square_map(side_m=side, name="huge")
                huge = _stored(c.post("/v1/maps", json=huge_map, headers=HAMMER))
                warm_both_workers(server.url, example, query)
                compute_unloaded: list[float] = []
                compute_loaded: list[float] = []
                load_before = os.getloadavg()[0]
                unloaded, _ = plan_times(c, example, query, n_plans, compute_unloaded)
                load_unloaded = os.getloadavg()[0]
                # Half the threads keep the huge map's preparation wanted (reads and plans that
                # wait for it), half keep plans running on the example map (the reverse query).
                huge_calls = [
                    ("GET", f"/v1/maps/{huge}/territory", None),
                    (
                        "POST",
                        f"/v1/maps/{huge}/plans",
                        {"start": {"x": 5, "y": 5}, "goal": {"x": side - 100, "y": 5}},
                    ),
                ]
                reverse = {"start": query["goal"], "goal": query["start"]}
                plan_calls = [("POST", f"/v1/maps/{example}/plans", reverse)]
                calls = [huge_calls if i % 2 else plan_calls for i in range(args.hammers)]
                ctx = mp.get_context("spawn")
                stop, started, answers = ctx.Event(), ctx.Event(), ctx.Queue()
                args_ = (server.url, calls, stop, started, answers)
                proc = ctx.Process(target=hammer_process, args=args_)
                proc.start()
                try:
                    if not started.wait(120):
                        raise SystemExit("the hammering process did not start within 120 s")
                    time.sleep(3.0)  # the hammer's preparation and plans are under way
                    loaded, victim_codes = plan_times(c, example, query, n_plans, compute_loaded)
                    load_loaded = os.getloadavg()[0]
                finally:
                    stop.set()
                    hammer_codes = Counter(answers.get(timeout=240))
                    proc.join(30)
                    if proc.is_alive():
                        proc.kill()
        finally:
            server.kill()
    _report(
        side,
        unloaded,
        loaded,
        (compute_unloaded, compute_loaded),
        (load_before, load_unloaded, load_loaded),
        victim_codes,
        hammer_codes,
    )


def _report(
    side: float,
    unloaded: list[float],
    loaded: list[float],
    compute: tuple[list[float], list[float]],
    loads: tuple[float, float, float],
    victim_codes: Counter,
    hammer_codes: Counter,
) -> None:
    """Print the two phases' figures and the RESULT line: plan times (s) unloaded and loaded,
    the workers' compute times (s) of each, the 1-min load average before, between and after."""
    compute_unloaded, compute_loaded = compute
    load_before, load_unloaded, load_loaded = loads
    base, under = p95(unloaded), p95(loaded)
    print(f"unloaded: {len(unloaded)} plans, median {statistics.median(unloaded):.2f} s")
    print(f"loaded:   {len(loaded)} plans, median {statistics.median(loaded):.2f} s")
    print(
        f"worker compute time, median: unloaded {statistics.median(compute_unloaded):.2f} s, "
        f"loaded {statistics.median(compute_loaded):.2f} s"
    )
    print(
        f"1-min load average: {load_before:.1f} before, {load_unloaded:.1f} after the "
        f"unloaded phase, {load_loaded:.1f} after the loaded one (2 cores)"
    )
    print(f"victim answers while loaded: {dict(victim_codes)}")
    print(f"hammer answers: {dict(hammer_codes)}")
    load = os.getloadavg()
    result(
        f"plan p95, example map, while a client hammers a {side:g} m hall",
        under,
        "s",
        baseline="p95 unloaded, same run",
        baseline_value=base,
        goal="<= 2.0",
        note=f"victim {dict(victim_codes)}; hammer {dict(hammer_codes)}; worker compute "
        f"median {statistics.median(compute_unloaded):.2f} → "
        f"{statistics.median(compute_loaded):.2f} s; load avg {load[0]:.1f}/{load[1]:.1f}",
    )


if __name__ == "__main__":
    main()
