"""Batch throughput with 1 and 2 workers: local processes and a Dask LocalCluster.

The same random queries on the bundled example warehouse (prepared once) run through
``planner.batch.run_batch`` with each executor. Every worker is warmed up first (imports, numba
cache load) so the figure is planning throughput, not start-up. The baseline is 1 worker of the
same kind, measured in the same run; the goal is a speed-up >= 1.7 at 2 workers (DESIGN §7).

Run: ``python bench/batch_throughput.py [--queries N] [--quick] [--no-dask]``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor, wait
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import result  # noqa: E402

from dynamics import Vehicle  # noqa: E402
from planner.batch import random_queries, run_batch, run_query  # noqa: E402
from planner.maps import load_example  # noqa: E402
from planner.pipeline import PlanOptions, prepare_map  # noqa: E402


def throughput(executor: Executor, workers: int, prepared, queries, options) -> float:
    """Queries per second through ``executor`` after warming each worker up."""
    warm = [executor.submit(run_query, prepared, q, options) for q in queries[: 2 * workers]]
    wait(warm)
    t0 = time.perf_counter()
    report = run_batch(
        {"example": prepared}, {"example": queries}, options, Vehicle().f_safe, executor
    )
    elapsed = time.perf_counter() - t0
    assert len(report.results["example"]) == len(queries)
    return len(queries) / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=24)
    parser.add_argument("--quick", action="store_true", help="8 queries")
    parser.add_argument("--no-dask", action="store_true")
    args = parser.parse_args()
    n = 8 if args.quick else args.queries
    # One compute thread per worker process: the speed-up then measures processes, not numba's
    # own threads competing for the same cores. Spawned workers inherit the environment.
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    prepared = prepare_map(load_example())
    queries = list(random_queries(prepared.territory.geometry, n, seed=11, min_separation_m=10))
    options = PlanOptions()
    ctx = multiprocessing.get_context("spawn")
    local = {}
    for k in (1, 2):
        with ProcessPoolExecutor(max_workers=k, mp_context=ctx) as ex:
            local[k] = throughput(ex, k, prepared, queries, options)
        print(f"local processes, {k} worker(s): {local[k]:.2f} queries/s")
    result(
        "batch throughput, local processes, 2 workers",
        local[2],
        "queries/s",
        baseline="1 local worker",
        baseline_value=local[1],
        goal=">= 1.7",
        note=f"{n} random queries on the example warehouse, {multiprocessing.cpu_count()} cores",
    )
    if args.no_dask:
        return
    from distributed import Client, LocalCluster

    dask = {}
    for k in (1, 2):
        with (
            LocalCluster(
                n_workers=k,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            ) as cluster,
            Client(cluster) as client,
        ):
            ex = client.get_executor(pure=False)
            dask[k] = throughput(ex, k, prepared, queries, options)
        print(f"Dask LocalCluster, {k} worker(s): {dask[k]:.2f} queries/s")
    result(
        "batch throughput, Dask LocalCluster, 2 workers",
        dask[2],
        "queries/s",
        baseline="1 Dask worker",
        baseline_value=dask[1],
        goal=">= 1.7",
        note=f"{n} random queries on the example warehouse",
    )
    result(
        "batch throughput, Dask vs local processes (2 workers)",
        dask[2],
        "queries/s",
        baseline="2 local workers",
        baseline_value=local[2],
    )


if __name__ == "__main__":
    main()
