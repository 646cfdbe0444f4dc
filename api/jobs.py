"""Where CPU-bound work runs: a local process pool or a Dask cluster, behind one interface.

``make_executor`` returns a ``concurrent.futures.Executor`` either way (a Dask client's
``get_executor()`` is one), so plans, batch items and qualification share a code path.
``BatchRunner`` drives stored batches through such an executor on a background thread (over
``planner.batch.run_items``, the one batch loop), records each item as it finishes (one
transaction per item, only onto a still-pending row), resumes the batches left unfinished by a
restart, and honours cancellation between items.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from api import outcomes, worker
from api.pool import BusyError, process_pool, stop_pool
from api.preparation import PreparationError, Preparations, stored_key
from api.store import BATCH_ACTIVE, BatchItemRow, Store, cache_token
from planner.batch import Finished, ItemsLostError, run_items

log = logging.getLogger("omniplan.jobs")

#: A stored map ready for the workers: (cache token, map JSON, prepared payload); the last two
#: may be an executor's handles for them (``_shared``).
_Payload = tuple[str, Any, Any]


class _MapUnavailableError(Exception):
    """An item's map could not be had (deleted, or its preparation failed): the item fails with
    this message, and nothing runs."""


def local_executor(workers: int, nice: int = 0) -> Executor:
    """A pool of ``workers`` processes that die with this one (``api.pool.process_pool``);
    ``nice`` > 0 lowers their CPU priority.

    ``workers=0`` runs work on threads of this process, for tests and debugging only.
    """
    if workers <= 0:
        return ThreadPoolExecutor(max_workers=2, thread_name_prefix="omniplan-work")
    return process_pool(workers, nice)


class DaskExecutor(Executor):
    """A ``concurrent.futures.Executor`` over an existing Dask cluster (owns its client).

    Planning is CPU-bound and GIL-heavy: on small machines run the workers with one thread
    each and without Dask's statistical profiler (``distributed.worker.profile.enabled:
    false``), with slower event-loop ticks and monitors (``distributed.admin.tick.interval``,
    ``distributed.admin.system-monitor.interval``, ``distributed.worker.memory.monitor-interval``
    at 1-2 s) and without the nanny's ``MALLOC_TRIM_THRESHOLD_``: measured on 2 cores, the
    defaults cost an idle worker 3.4 % of a core (0.4 % with them) and the scheduler's process
    5 % (0.9 %), and the trimming +12 % CPU per query. ``bench/batch_throughput.py`` sets them
    for its LocalCluster.
    """

    def __init__(self, address: str) -> None:
        from distributed import Client

        self.client = Client(address, set_as_default=False)
        self._executor = self.client.get_executor(pure=False)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        return self._executor.submit(fn, *args, **kwargs)

    def share(self, obj: Any) -> Any:
        """``obj`` sent once to every worker (``Client.scatter``, broadcast): a handle that
        tasks take as an argument in its place, so it does not travel with each task and each
        worker deserialises it once (``planner.batch.share_prepared``). Held as long as the
        handle is; every worker holds a copy, so one worker's death loses none.

        In a list: ``scatter`` would take a dict for several named objects."""
        return self.client.scatter([obj], broadcast=True, hash=False)[0]

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._executor.shutdown(wait=wait)
        self.client.close()


def _shared(executor: Executor, prep: _Payload | str) -> _Payload | str:
    """A stored map's JSON and prepared payload as a batch's items take them: sent once to
    every worker of an executor that can (``DaskExecutor.share``) and passed as handles, not
    with each item (through the Dask scheduler: a 2 km hall's payload is megabytes per item); a
    process pool pipes them with each task (``api.worker`` unpickles a payload once per
    process and token)."""
    share = getattr(executor, "share", None)
    if isinstance(prep, str) or not callable(share):
        return prep
    token, map_json, payload = prep
    return token, share(map_json), None if payload is None else share(payload)


def worker_threads(workers: int, cores: int | None = None) -> int:
    """Compute threads per worker process (the simulation's lanes, numba's
    ``NUMBA_NUM_THREADS``) so that ``workers`` processes use the ``cores`` (default this
    machine's) without oversubscribing them: at least 1."""
    if cores is None:  # the cores this process may use (a CPU mask or a container's cpuset)
        usable = getattr(os, "sched_getaffinity", None)
        cores = len(usable(0)) if usable else (os.cpu_count() or 1)
    return max(1, cores // max(1, workers))


def make_executor(workers: int, dask_address: str | None = None, nice: int = 0) -> Executor:
    """A Dask executor when an address is given, else a local process pool (its workers at
    ``nice``, ``local_executor``; a Dask cluster's workers run where and as it runs them)."""
    if dask_address:
        return DaskExecutor(dask_address)
    return local_executor(workers, nice)


def _f_safe_n() -> float:
    from dynamics import Vehicle

    return float(Vehicle().f_safe)


class BatchRunner:
    """Runs stored batches one after another on a background thread.

    Args:
        store: the service's store.
        executor_factory: builds the executor for batch items (called lazily, again after a
            worker process died and broke the pool).
        window: items in flight at once; small enough that cancellation is prompt.
        deadline_s: compute budget of one item (s), counted from when a worker starts it, so
            waiting behind other items in the executor is not charged; the planner stops
            between stages and candidates past it, and the item is recorded ``failed`` with
            ``{"error": ..., "kind": "timeout"}``.
        preparations: the service's single-flight preparation of maps (shared with requests).
    """

    def __init__(
        self,
        store: Store,
        executor_factory: Callable[[], Executor],
        window: int = 8,
        deadline_s: float | None = None,
        *,
        preparations: Preparations,
    ) -> None:
        self.store = store
        self.preparations = preparations
        self._deadline_s = deadline_s
        self._factory = executor_factory
        self._executor: Executor | None = None
        self._window = max(1, window)
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._cancelled: set[str] = set()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    # lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the thread and queue the batches a previous process left unfinished."""
        self._thread = threading.Thread(target=self._loop, name="omniplan-batches", daemon=True)
        self._thread.start()
        for row in self.store.active_batches():
            self._queue.put(row.id)

    def stop(self) -> None:
        self._stopping.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self._executor is not None:
            stop_pool(self._executor)
            self._executor = None

    def submit(self, batch_id: str) -> None:
        self._queue.put(batch_id)

    def cancel(self, batch_id: str) -> bool:
        """Mark a batch cancelled (if still active); running items stop being scheduled."""
        with self._lock:
            self._cancelled.add(batch_id)
        return self.store.set_batch_status(batch_id, "cancelled", only_if=BATCH_ACTIVE)

    def _is_cancelled(self, batch_id: str) -> bool:
        with self._lock:
            return batch_id in self._cancelled or self._stopping.is_set()

    def _get_executor(self) -> Executor:
        if self._executor is None:
            self._executor = self._factory()
        return self._executor

    def _reset_executor(self) -> None:
        if self._executor is not None:
            stop_pool(self._executor)
        self._executor = None

    # the work --------------------------------------------------------------------------------

    def _loop(self) -> None:
        while True:
            batch_id = self._queue.get()
            if batch_id is None or self._stopping.is_set():
                return
            try:
                self._run(batch_id)
            except Exception as exc:  # one broken batch must not stop the others
                log.exception("batch %s failed", batch_id)
                self.store.set_batch_status(
                    batch_id, "failed", only_if=BATCH_ACTIVE, error=f"internal error: {exc}"
                )

    def _prepared_payload(
        self, map_id: str, vehicle: dict[str, Any] | None = None
    ) -> _Payload | str:
        """(token, map_json, payload) for a stored map and a vehicle's footprint, preparing it
        if needed (``api.preparation``, shared with requests); or an error text."""
        row = self.store.get_map(map_id)
        if row is None:
            return f"map {map_id} no longer exists"
        while True:
            try:
                prep = self.preparations.start(row, "batches", vehicle).result()
                break
            except BusyError as exc:  # the preparation pool is full: wait for a place
                if self._stopping.wait(exc.retry_after_s):
                    return "the service stopped"
            except PreparationError as exc:
                return exc.detail
        return cache_token(prep), row.map_json, prep.payload

    def _run(self, batch_id: str) -> None:
        batch = self.store.get_batch(batch_id)
        if batch is None or batch.status not in BATCH_ACTIVE or self._is_cancelled(batch_id):
            return
        self.store.set_batch_status(batch_id, "running", only_if=BATCH_ACTIVE)
        options = dict(batch.spec_json.get("options") or {})
        # Plans and qualification both run for the batch's vehicle, on its footprint's map.
        vehicle = batch.spec_json.get("vehicle_profile")
        # Items in flight when a worker process died (killed, out of memory) are retried once
        # on a rebuilt pool, and their results say so (``attempts``: 2); an item in flight at
        # a second death is recorded failed, so a poison item cannot stall the batch.
        lost: set[int] = set()
        while True:
            try:
                self._run_items(batch_id, batch.kind, options, lost, vehicle)
                break
            except ItemsLostError as exc:
                item_ids = {item.id for item in exc.items}
                self._reset_executor()
                log.warning("batch %s: worker lost, %d items retried", batch_id, len(item_ids))
                for item_id in item_ids & lost:
                    self.store.record_item(
                        item_id,
                        "failed",
                        {
                            "error": "the worker process died twice running this item "
                            "(killed or out of memory)",
                            "attempts": 2,
                        },
                    )
                lost |= item_ids
        if self._is_cancelled(batch_id):
            return
        if batch.kind == "qualify":
            self._finish_qualification(batch_id, vehicle)
        else:
            self._finish(batch_id)

    def _submit(
        self,
        executor: Executor,
        kind: str,
        prep: _Payload,
        query: dict[str, Any],
        options: dict[str, Any],
        vehicle: dict[str, Any] | None = None,
    ) -> Future:
        token, map_json, payload = prep
        if kind == "qualify":
            return executor.submit(
                worker.qualify_task, token, map_json, payload, query, options, vehicle
            )
        return executor.submit(
            worker.plan_task,
            token,
            map_json,
            payload,
            query["start"],
            query["goal"],
            options,
            self._deadline_s,
            None,
            vehicle,
        )

    def _run_items(
        self,
        batch_id: str,
        kind: str,
        options: dict[str, Any],
        lost: set[int],
        vehicle: dict[str, Any] | None = None,
    ) -> None:
        """Run the batch's pending items, recording each as it ends; items in flight when a
        worker died raise ``ItemsLostError`` (``lost``: the ids already lost once)."""
        prepared: dict[str, _Payload | str] = {}
        executor = self._get_executor()

        def submit(item: BatchItemRow) -> Future | Finished[BatchItemRow, Any]:
            if item.map_id not in prepared:
                prepared[item.map_id] = _shared(
                    executor, self._prepared_payload(item.map_id, vehicle)
                )
            prep = prepared[item.map_id]
            if isinstance(prep, str):
                return Finished(item, error=_MapUnavailableError(prep))
            return self._submit(executor, kind, prep, item.query_json, options, vehicle)

        # Items a dead worker took down run first and alone, so a second death names its item
        # exactly and no innocent item that happened to share the pool with it is failed.
        items = sorted(self.store.pending_items(batch_id), key=lambda row: row.id not in lost)
        for done in run_items(
            items,
            submit,
            window=self._window,
            alone=lambda row: row.id in lost,
            stop=lambda: self._is_cancelled(batch_id),
            lost_on=(BrokenProcessPool,),
        ):
            self._record(done, 2 if done.item.id in lost else 1)

    def _record(self, done: Finished[BatchItemRow, Any], attempts: int = 1) -> None:
        """Store how an item ended: a plan's ``worker.PlanReply`` or a qualification's reply
        (``api.outcomes``), or why it failed."""
        exc = done.error
        if isinstance(exc, _MapUnavailableError):
            status, result = "failed", {"error": str(exc)}
        elif exc is not None:
            log.error("batch item %s failed: %r", done.item.id, exc)
            status, result = "failed", {"error": "internal error in the planner"}
        elif isinstance(done.value, worker.PlanReply):
            status, result = outcomes.batch_item(done.value.outcome, attempts)
        else:
            status, result = outcomes.qualify_item(done.value, attempts)
        self.store.record_item(done.item.id, status, result)

    def _results_by_map(
        self, batch_id: str
    ) -> tuple[dict[str, list[dict[str, Any]]], dict[str, int]]:
        """The batch's done results by map id, and the number of failed items by map id."""
        by_map: dict[str, list[dict[str, Any]]] = defaultdict(list)
        failed: dict[str, int] = defaultdict(int)
        for item in self.store.iter_batch_items(batch_id):
            if item.status == "done" and item.result_json is not None:
                by_map[item.map_id].append(item.result_json)
            else:
                failed[item.map_id] += 1
        return by_map, failed

    def _finish(self, batch_id: str) -> None:
        from planner.batch import aggregate

        by_map, failed = self._results_by_map(batch_id)
        f_safe = _f_safe_n()
        aggregates = {}
        for map_id in sorted(set(by_map) | set(failed)):
            agg = aggregate(by_map.get(map_id, []), f_safe).to_dict()
            agg["n_failed"] = failed.get(map_id, 0)
            aggregates[map_id] = agg
        self.store.set_batch_status(batch_id, "done", only_if=("running",), aggregates=aggregates)

    def _finish_qualification(self, batch_id: str, vehicle: dict[str, Any] | None) -> None:
        """Apply the qualified weights to each map's prepared graph for ``vehicle``'s footprint
        and store it (with the profile's name and hash: footprints are shared)."""
        by_map, failed = self._results_by_map(batch_id)
        aggregates: dict[str, Any] = {}
        for map_id in sorted(set(by_map) | set(failed)):
            results = by_map.get(map_id, [])
            passed = [r for r in results if r.get("passed")]
            speeds = [r["safe_speed_mps"] for r in passed if r.get("safe_speed_mps") is not None]
            extra = [r["extra_time_s"] for r in passed if r.get("extra_time_s") is not None]
            summary = {
                "n_items": len(results) + failed.get(map_id, 0),
                "n_passed": len(passed),
                "n_unsafe": len(results) - len(passed),
                "n_failed": failed.get(map_id, 0),
                "min_safe_speed_mps": min(speeds) if speeds else None,
                "mean_extra_time_s": sum(extra) / len(extra) if extra else None,
                "batch_id": batch_id,
                "vehicle": worker.vehicle_ref(vehicle),
            }
            aggregates[map_id] = summary
            prep = self._prepared_payload(map_id, vehicle)
            row = self.store.get_map(map_id)
            if isinstance(prep, str) or row is None or not results:
                continue
            out = (
                self._get_executor()
                .submit(worker.apply_qualification_task, *prep, results, vehicle)
                .result()
            )
            key = stored_key(row, vehicle)
            current = self.store.get_prepared(key)
            version = 1 + int((current.qualification or {}).get("version", 0)) if current else 1
            self.store.set_qualification(
                key, out["payload"], {**summary, "version": version}, out["graph_geojson"]
            )
        self.store.set_batch_status(batch_id, "done", only_if=("running",), aggregates=aggregates)
