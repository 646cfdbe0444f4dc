"""Batch throughput with 1 and 2 workers: local processes and a Dask LocalCluster.

The same random queries on the bundled example warehouse (prepared once) run through
``planner.batch.run_batch`` with each executor — the product's own: ``api.jobs.local_executor``
and ``api.jobs.DaskExecutor`` on a LocalCluster. Every worker is warmed up first (imports, numba
cache load) so the figure is planning throughput, not start-up. The baseline is 1 worker of the
same kind, measured in the same run; the goal is a speed-up >= 1.7 at 2 workers (DESIGN §7).

The machine's 2 cores are shared, so the wall-time ratio also measures how much CPU the other
processes left; each row's note gives the workers' CPU time per query (what the batch costs)
and the share of the wall time they were on a CPU (what they got), and a reported row per
executor gives the CPU-time speed-up: k × (CPU per query at 1 worker) / (CPU per query at k),
i.e. the speed-up with k whole cores, were nothing else running. The note also gives the share
of the wall time the workers spent runnable but waiting for a CPU (the kernel's run-queue delay,
summed over their threads, so a Dask worker's event-loop thread adds a little): on CPU +
waiting ≈ 100 % means the executor kept them busy and the missing speed-up is the other
processes' load; what is neither is the executor leaving them idle. With L other CPU-bound
processes of the same priority sharing the 2 cores fairly, k workers get k·min(1, 2/(k+L)) cores,
so even a perfect executor's 2-worker ratio is 4/(2+L) for L <= 1 (2.0 on an idle machine, 1.33
beside one busy process) and 2(1+L)/(2+L) above (1.5 beside two): >= 1.7 needs L <= 0.35, so the
goal can only be judged on an idle machine.

The LocalCluster runs without Dask's statistical profiler (a thread in each worker sampling the
stack every 10 ms), with its event-loop health tick, system and memory monitors at 1-2 s instead
of 20-500 ms (idle, these cost each worker 3.4 % of a core and the scheduler's process 5 %; with
them slowed, 0.4 % and 0.9 %: on 2 cores that was ~12 % of the machine) and without the nanny's
``MALLOC_TRIM_THRESHOLD_=65536`` (returning freed memory to the system at every free made the
queries' numpy allocations page-fault ~9× as often: +12 % CPU per query).

Run: ``python bench/batch_throughput.py [--queries N] [--quick] [--no-dask] [--rounds R]``
(``--rounds``: best of R interleaved measurements per configuration, default 2: the others'
load comes and goes within seconds, and one round's 1- and 2-worker runs saw different loads).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import sys
import time
from concurrent.futures import Executor, wait
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from planner.batch import random_queries, run_batch, run_query  # noqa: E402
from planner.maps import load_example  # noqa: E402
from planner.pipeline import PlanOptions, prepare_map  # noqa: E402

#: Dask settings of the bench's LocalCluster (see the module docstring).
DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ": {
        "OMP_NUM_THREADS": 1,
        "MKL_NUM_THREADS": 1,
        "OPENBLAS_NUM_THREADS": 1,
    },
}


def _cpu_now() -> float:
    return time.process_time()


def _local_cpu(executor: Executor) -> float:
    """CPU time (s) used so far by a process pool's workers."""
    import psutil

    total = 0.0
    for proc in (getattr(executor, "_processes", None) or {}).values():
        with contextlib.suppress(psutil.Error):
            t = psutil.Process(proc.pid).cpu_times()
            total += t.user + t.system
    return total


def _waited_s(pids: list[int]) -> float:
    """Time (s) the threads of ``pids`` have spent runnable but waiting for a CPU (the
    scheduler's run-queue delay, /proc/PID/task/TID/schedstat; 0 where it is not available)."""
    total = 0
    for pid in pids:
        for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
            with contextlib.suppress(OSError, ValueError, IndexError):
                total += int(stat.read_text().split()[1])
    return total / 1e9


def measure(executor: Executor, workers: int, prepared, queries, options, cpu, pids) -> tuple:
    """(queries/s, worker CPU s per query, workers' CPU share of the wall time, their share of
    it waiting for a CPU) through ``executor`` after warming each worker up; ``cpu()`` is the
    workers' CPU time so far, ``pids()`` their process ids.

    Runnable, a worker is either on a CPU or waiting for one: what is neither is the executor
    leaving it idle. On the shared machine the wait is the other processes' load."""
    warm = [executor.submit(run_query, prepared, q, options) for q in queries[: 2 * workers]]
    wait(warm)
    procs = pids()
    c0, w0, t0 = cpu(), _waited_s(procs), time.perf_counter()
    report = run_batch(
        {"example": prepared}, {"example": queries}, options, Vehicle().f_safe, executor
    )
    elapsed, used, waited = time.perf_counter() - t0, cpu() - c0, _waited_s(procs) - w0
    assert len(report.results["example"]) == len(queries)
    span = workers * elapsed
    return len(queries) / elapsed, used / len(queries), used / span, waited / span


def _rows(kind: str, one: str, runs: dict, n: int, extra: str) -> None:
    (q1, c1, s1, w1), (q2, c2, s2, w2) = runs[1], runs[2]
    result(
        f"batch throughput, {kind}, 2 workers",
        q2,
        "queries/s",
        baseline=one,
        baseline_value=q1,
        goal=">= 1.7",
        note=f"{n} random queries on the example warehouse{extra}; worker CPU per query "
        f"{c1:.3f} s (1) / {c2:.3f} s (2), workers on a CPU {100 * s1:.0f} % / {100 * s2:.0f} % "
        f"of the wall time, waiting for one {100 * w1:.0f} % / {100 * w2:.0f} %; load {_load()}",
    )
    result(
        f"batch CPU-time speed-up, {kind}, 2 workers "
        "(2 × CPU per query at 1 ÷ at 2; an upper bound)",
        2 * c1 / c2,
        "x",
        note="an upper bound on the wall-time speed-up with two whole cores (it leaves out idle "
        "workers, the parent's pickling and the scheduler); the wall row is what the shared "
        "machine gave",
    )


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def _best(old, new) -> tuple:
    return new if old is None or new[0] > old[0] else old


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=24)
    parser.add_argument("--quick", action="store_true", help="8 queries")
    parser.add_argument("--no-dask", action="store_true")
    parser.add_argument("--rounds", type=int, default=None, help="default 2 (quick: 1)")
    args = parser.parse_args()
    n = 8 if args.quick else args.queries
    rounds = args.rounds if args.rounds is not None else (1 if args.quick else 2)
    # One compute thread per worker process (processes × threads = the 2 cores): the speed-up
    # then measures processes, not the simulation's lane threads competing for the same cores.
    # Spawned workers inherit the environment.
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    from api.jobs import local_executor

    print(f"load average at start {_load()}", flush=True)
    prepared = prepare_map(load_example())
    queries = list(random_queries(prepared.territory.geometry, n, seed=11, min_separation_m=10))
    options = PlanOptions()
    local: dict[int, tuple | None] = {1: None, 2: None}
    dask: dict[int, tuple | None] = {1: None, 2: None}
    for _ in range(max(1, rounds)):
        for k in (1, 2):
            ex = local_executor(k)
            try:
                run = measure(
                    ex,
                    k,
                    prepared,
                    queries,
                    options,
                    lambda ex=ex: _local_cpu(ex),
                    lambda ex=ex: list(getattr(ex, "_processes", None) or ()),
                )
            finally:
                ex.shutdown()
            local[k] = _best(local[k], run)
            print(
                f"local processes, {k} worker(s): {run[0]:.2f} queries/s, CPU {run[1]:.3f} "
                f"s/query, on CPU {100 * run[2]:.0f} %, waiting for one {100 * run[3]:.0f} %; "
                f"load {_load()}",
                flush=True,
            )
        if args.no_dask:
            continue
        import dask as dask_config
        from distributed import LocalCluster

        from api.jobs import DaskExecutor

        for k in (1, 2):
            with (
                dask_config.config.set(DASK_CONFIG),
                LocalCluster(
                    n_workers=k,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                ) as cluster,
            ):
                ex = DaskExecutor(cluster.scheduler_address)
                try:

                    def cpu(client=ex.client) -> float:
                        return sum(client.run(_cpu_now).values())

                    def pids(client=ex.client) -> list[int]:
                        return list(client.run(os.getpid).values())

                    run = measure(ex, k, prepared, queries, options, cpu, pids)
                finally:
                    ex.shutdown()
            dask[k] = _best(dask[k], run)
            print(
                f"Dask LocalCluster, {k} worker(s): {run[0]:.2f} queries/s, CPU {run[1]:.3f} "
                f"s/query, on CPU {100 * run[2]:.0f} %, waiting for one {100 * run[3]:.0f} %; "
                f"load {_load()}",
                flush=True,
            )
    best = f", best of {rounds} round(s)"
    cores = f", {multiprocessing.cpu_count()} cores{best}"
    _rows("local processes", "1 local worker", local, n, cores)
    if args.no_dask:
        return
    _rows(
        "Dask LocalCluster",
        "1 Dask worker",
        dask,
        n,
        f" (profiler off, slow ticks, no malloc trim){best}",
    )
    result(
        "batch throughput, Dask vs local processes (2 workers)",
        dask[2][0],
        "queries/s",
        baseline="2 local workers",
        baseline_value=local[2][0],
    )


if __name__ == "__main__":
    main()
