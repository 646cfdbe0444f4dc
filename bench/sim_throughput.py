"""Plant + controller steps per second per core: the compiled loop vs the same loop in plain Python.

The representative run is RFPT variant (6) with the coupled burden, traction limits on and a 0.8×
mass model, tracking a circle with a sinusoidal yaw; one step is one control cycle (controller step
plus one RK4 step of the plant, four evaluations of eq. (2)). The plain-Python figure runs the very
same code with numba's JIT disabled (``NUMBA_DISABLE_JIT=1``, in a child process), in this run.

Usage: ``python bench/sim_throughput.py [--steps N] [--python-steps M]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynamics import ControllerSpec, Lane, Plant, Reference, Vehicle  # noqa: E402
from dynamics.simulate import simulate  # noqa: E402


def _reference(n: int, dt: float = 1e-3) -> Reference:
    t = np.arange(n + 1) * dt
    w = 2.0 * math.pi / 8.0
    c, s = np.cos(w * t), np.sin(w * t)
    radius, yaw = 1.5, 0.5
    return Reference(
        dt,
        np.column_stack([radius * c, radius * s, yaw * s]),
        np.column_stack([-radius * w * s, radius * w * c, yaw * w * c]),
        np.column_stack([-radius * w * w * c, -radius * w * w * s, -yaw * w * w * s]),
    )


def _lane(n: int) -> Lane:
    return Lane(_reference(n), ControllerSpec("rfpt6", model=Vehicle().scaled(0.8)), Plant())


def _time_steps(n: int, repeats: int) -> float:
    """Best CPU time (s) of one lane of n steps on one thread.

    CPU time, not wall time: the machine is shared, and a per-core rate should not count the
    time the scheduler gives to other processes.
    """
    lane = _lane(n)
    best = math.inf
    for _ in range(repeats):
        t0 = time.thread_time()
        res = simulate([lane], record_every=100, parallel=False)[0]
        best = min(best, time.thread_time() - t0)
    if not res.completed:
        raise RuntimeError("the benchmark run did not complete; the figures would be meaningless")
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="compiled steps per repeat")
    parser.add_argument("--python-steps", type=int, default=2_000, help="plain-Python steps")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps({"seconds": _time_steps(args.python_steps, 1)}))
        return
    load_start = os.getloadavg()
    _time_steps(100, 1)  # compile (or load the cache) outside the timing
    compiled_s = _time_steps(args.steps, 3)
    compiled_rate = args.steps / compiled_s
    # Lanes in parallel threads (wall time: this figure depends on how busy the machine is).
    lanes = [_lane(args.steps)] * (os.cpu_count() or 1)
    simulate(lanes[:2], record_every=100, parallel=True)
    t0 = time.perf_counter()
    simulate(lanes, record_every=100, parallel=True)
    threaded_rate = len(lanes) * args.steps / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    simulate(lanes, record_every=100, parallel=False)
    serial_wall_rate = len(lanes) * args.steps / (time.perf_counter() - t0)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, __file__, "--child", "--python-steps", str(args.python_steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    python_s = json.loads(out.stdout.strip().splitlines()[-1])["seconds"]
    python_rate = args.python_steps / python_s
    print(
        f"compiled loop : {compiled_rate:12,.0f} steps/s/core  "
        f"({args.steps} steps, best of 3, CPU time)"
    )
    print(f"plain Python  : {python_rate:12,.0f} steps/s/core  ({args.python_steps} steps)")
    print(f"ratio         : {compiled_rate / python_rate:12,.0f}x")
    print(
        f"{len(lanes)} lanes, threads: {threaded_rate:12,.0f} steps/s in total vs "
        f"{serial_wall_rate:,.0f} on one thread (wall time; {os.cpu_count()} shared cores)"
    )
    print("goal          :    1,000,000 steps/s/core and >= 50x")
    # CPU time excludes waiting for a core, but a loaded machine still shares caches and turbo.
    load_end = os.getloadavg()
    print(
        "load average  : "
        + ", ".join(f"{x:.2f}" for x in load_start)
        + " at start, "
        + ", ".join(f"{x:.2f}" for x in load_end)
        + " at end (1, 5, 15 min)"
    )


if __name__ == "__main__":
    main()
