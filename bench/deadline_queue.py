"""How long a plan request that waited in the queue past its deadline keeps the worker busy.

One spawned worker process (like the service's pool) is held by a slow computation for the whole
deadline. A plan of the example warehouse's query waits behind it and its client gets 504 at the
deadline. The figure is the worker time that plan still takes after that instant, until a probe
task behind it runs. The baseline, measured in the same run, is the budget counted from the
task's start (``deadline_s`` alone, as before the absolute deadline): the late plan then runs in
full after its client was answered.

    python bench/deadline_queue.py [--deadline 4] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from api import worker  # noqa: E402
from api.jobs import local_executor  # noqa: E402
from planner.maps import load_example, map_content_hash, map_to_json  # noqa: E402
from planner.prepared_key import prepared_key  # noqa: E402


def busy_after_deadline_s(pool, args: tuple, deadline_s: float, absolute: bool) -> float:
    """Wall time (s) the worker still spends on the late plan after its 504."""
    t0 = time.time()
    pool.submit(time.sleep, deadline_s)  # the slow request ahead of it
    late = pool.submit(
        worker.plan_task, *args, {}, deadline_s, (t0 + deadline_s) if absolute else None
    )
    pool.submit(os.getpid).result()
    busy_s = time.time() - (t0 + deadline_s)
    if absolute:
        assert late.result().outcome.kind == "timeout", late.result()
    return busy_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--deadline", type=float, default=4.0, help="request deadline (s)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    m = load_example()
    map_json = map_to_json(m)
    key = prepared_key(map_content_hash(m), None, m.localisation)
    pool = local_executor(1)
    try:
        pool.submit(worker.warm_up).result()
        payload = pool.submit(worker.prepare_task, key, map_json).result()["prepared"]["payload"]
        q = m.metadata["example_query"]
        task = (key, map_json, payload, q["start"], q["goal"])
        full = pool.submit(worker.plan_task, *task, {}, 600.0).result()
        assert full.outcome.planned, full
        old = [busy_after_deadline_s(pool, task, args.deadline, False) for _ in range(args.repeat)]
        new = [busy_after_deadline_s(pool, task, args.deadline, True) for _ in range(args.repeat)]
    finally:
        pool.shutdown()
    old_s, new_s = min(old), min(new)
    print(f"load average {os.getloadavg()[0]:.2f}; deadline {args.deadline:g} s")
    print(f"worker busy after the 504, budget from task start (baseline): {old_s:.3f} s")
    print(f"worker busy after the 504, absolute request deadline:          {new_s:.3f} s")
    print(f"ratio absolute / baseline: {new_s / old_s:.4f} (best of {args.repeat})")
    runs = {"baseline": [round(v, 3) for v in old], "absolute": [round(v, 3) for v in new]}
    print(f"all runs (s): {runs}")
    print(
        f"median (s): baseline {statistics.median(old):.3f}, absolute {statistics.median(new):.3f}"
    )


if __name__ == "__main__":
    main()
