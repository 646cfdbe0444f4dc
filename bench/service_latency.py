"""Plan latency through the HTTP service vs the same query planned in-process.

The example warehouse's own example query is planned repeatedly (a) by ``plan_prepared`` in
this process and (b) by ``POST /v1/maps/{id}/plans`` on the app with one worker process (map
cached, worker warm). The ratio is what the service adds: JSON, validation, the process hop,
storing the plan. Each repeat turns the goal yaw by another milliradian, so neither side answers
from the map's stored plans; a second figure is the repeated query over HTTP, answered from them
(``planner.plan_cache``), against the fresh plans. Run:
``python bench/service_latency.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from api.app import create_app  # noqa: E402
from api.settings import Settings  # noqa: E402
from planner.maps import load_example, map_to_geojson  # noqa: E402
from planner.pipeline import PlanOptions, plan_prepared, prepare_map  # noqa: E402
from planner.types import Pose  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="3 repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    m = load_example()
    q = dict(m.metadata["example_query"])
    prepared = prepare_map(m)
    start = Pose(q["start"]["x"], q["start"]["y"], q["start"]["yaw"])
    goal = Pose(q["goal"]["x"], q["goal"]["y"], q["goal"]["yaw"])
    plan_prepared(prepared, start, goal, PlanOptions())  # compile / load kernels
    goals = [{**q["goal"], "yaw": q["goal"]["yaw"] + 1e-3 * (k + 1)} for k in range(repeats)]
    direct = []
    for g in goals:
        t0 = time.perf_counter()
        plan_prepared(prepared, start, Pose(g["x"], g["y"], g["yaw"]), PlanOptions())
        direct.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        app = create_app(Settings(data_dir=Path(d), workers=1, plan_deadline_s=600))
        with TestClient(app) as c:
            map_id = c.post("/v1/maps", json=map_to_geojson(m)).json()["id"]
            body = {"start": q["start"], "goal": q["goal"]}
            c.post(f"/v1/maps/{map_id}/plans", json=body)  # prepares, warms the worker
            http, repeated = [], []
            for g in goals:
                t0 = time.perf_counter()
                r = c.post(f"/v1/maps/{map_id}/plans", json={**body, "goal": g})
                http.append(time.perf_counter() - t0)
                assert r.status_code == 200, r.text
                t0 = time.perf_counter()
                r = c.post(f"/v1/maps/{map_id}/plans", json=body)
                repeated.append(time.perf_counter() - t0)
                assert r.status_code == 200, r.text
    d_med, h_med = statistics.median(direct), statistics.median(http)
    print(f"in-process plan: median {d_med:.3f} s; over HTTP: median {h_med:.3f} s")
    result(
        "plan latency over HTTP, example warehouse, cached map",
        h_med,
        "s",
        baseline="plan_prepared in-process",
        baseline_value=d_med,
        note=f"median of {repeats}; one worker process",
    )
    r_med = statistics.median(repeated)
    print(f"repeated query over HTTP (a stored plan): median {r_med:.3f} s")
    result(
        "plan latency over HTTP, a repeated query (the map's stored plan)",
        r_med,
        "s",
        baseline="fresh plans over HTTP, same run",
        baseline_value=h_med,
        note=f"median of {repeats}",
    )


if __name__ == "__main__":
    main()
