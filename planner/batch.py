"""Batch map evaluation: many maps × many queries → per-query results and per-map aggregates.

Pure: the caller hands prepared maps (``planner.pipeline.prepare_map``) and queries; work fans out
through any ``concurrent.futures.Executor`` (a local process pool, or a Dask client's
``get_executor()``), so one code path serves both. Queries come from an explicit list, a Moving AI
``.scen`` (``planner.maps.load_scenarios``), or ``n`` random valid pairs drawn with a seed.

``run_items`` is the one loop over batch items: ``run_batch`` here and the service's stored
batches (``api.jobs.BatchRunner``, which adds persistence, retries and cancellation around it)
both drive their items through it.
"""

from __future__ import annotations

import math
import pickle
import queue
import threading
import uuid
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
import shapely

from planner.types import Outcome, Pose

#: Percentiles of the duration reported per map.
DURATION_PERCENTILES = (50, 90, 95)


@dataclass(frozen=True)
class BatchQuery:
    """One start/goal query (poses of the mass centre, metres and radians, map frame).

    A Moving AI scenario line also gives its ``bucket`` and the benchmark's ``optimal_length_m``
    (the octile grid optimum × cell size), which the results repeat beside the planned length.
    """

    start: Pose
    goal: Pose
    label: str = ""
    bucket: int | None = None
    optimal_length_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "start": {"x": self.start.x_m, "y": self.start.y_m, "yaw": self.start.yaw_rad},
            "goal": {"x": self.goal.x_m, "y": self.goal.y_m, "yaw": self.goal.yaw_rad},
            "label": self.label,
        }
        if self.bucket is not None:
            out["bucket"] = self.bucket
        if self.optimal_length_m is not None:
            out["optimal_length_m"] = self.optimal_length_m
        return out

    def annotate(self, result: Mapping[str, Any]) -> dict[str, Any]:
        """``result`` with this query's label (and scenario bucket, optimal length and the
        planned length's ratio to it, ≥ 1 up to the grid's discretisation)."""
        out = {**result, "label": self.label}
        if self.bucket is not None:
            out["bucket"] = self.bucket
        if self.optimal_length_m is not None:
            out["optimal_length_m"] = self.optimal_length_m
            length = result.get("length_m")
            out["length_ratio"] = (
                float(length) / self.optimal_length_m
                if length is not None and self.optimal_length_m > 0
                else None
            )
        return out


def random_queries(
    territory_geometry: shapely.Geometry,
    n: int,
    seed: int,
    min_separation_m: float = 0.0,
    max_draws: int = 100_000,
) -> tuple[BatchQuery, ...]:
    """``n`` start/goal pairs drawn uniformly inside the territory, reproducible by ``seed``.

    Start and goal lie in the same connected component (a pair across components would test
    nothing but the component check) and at least ``min_separation_m`` apart; yaws are uniform
    in [-π, π). Raises ValueError when the territory is empty or too few valid pairs exist.
    """
    if n < 0:
        raise ValueError(f"the number of random queries must be ≥ 0, got {n}")
    if territory_geometry is None or shapely.is_empty(territory_geometry):
        raise ValueError("the map has no useful territory, so no valid random query exists")
    parts = list(shapely.get_parts(territory_geometry))
    areas = shapely.area(parts)
    rng = np.random.default_rng(seed)
    out: list[BatchQuery] = []
    draws = 0
    while len(out) < n:
        if draws >= max_draws:
            raise ValueError(
                f"found only {len(out)} of {n} valid random pairs in {max_draws} draws; "
                "lower n or min_separation_m"
            )
        # Components are chosen in proportion to area, so points are uniform over the territory.
        part = parts[rng.choice(len(parts), p=areas / areas.sum())]
        xmin, ymin, xmax, ymax = shapely.bounds(part)
        batch = 64
        pts = rng.uniform((xmin, ymin), (xmax, ymax), size=(batch, 2))
        draws += batch
        pts = pts[shapely.contains_xy(part, pts[:, 0], pts[:, 1])]
        for a, b in zip(pts[0::2], pts[1::2], strict=False):
            if len(out) == n:
                break
            if math.dist(a, b) < min_separation_m:
                continue
            yaw_a, yaw_b = rng.uniform(-math.pi, math.pi, size=2)
            out.append(
                BatchQuery(
                    Pose(float(a[0]), float(a[1]), float(yaw_a)),
                    Pose(float(b[0]), float(b[1]), float(yaw_b)),
                    label=f"random-{seed}-{len(out)}",
                )
            )
    return tuple(out)


def scenario_queries(scenarios: Sequence[Any], limit: int | None = None) -> tuple[BatchQuery, ...]:
    """Queries from Moving AI scenario lines (``planner.maps.load_scenarios``), yaw 0.

    The loader has already converted cells to metres (cell centres, map frame, y up).
    """
    rows = scenarios if limit is None else scenarios[:limit]
    return tuple(
        BatchQuery(
            Pose(float(q.start_xy_m[0]), float(q.start_xy_m[1]), 0.0),
            Pose(float(q.goal_xy_m[0]), float(q.goal_xy_m[1]), 0.0),
            label=f"scen-{q.bucket}-{i}",
            bucket=int(q.bucket),
            optimal_length_m=float(q.optimal_length_m),
        )
        for i, q in enumerate(rows)
    )


def run_query(prepared: Any, query: BatchQuery, options: Any) -> Outcome:
    """Plan one query on a prepared map → how it ended (``planner.types.Outcome``).

    A query invalid in itself (start/goal outside the territory) is a result of the batch, not a
    failure of it: its row is ``status="invalid_query"`` with the reason. A query that ran out of
    ``options.time_budget_s`` (counted from this query's start, not the batch's) before any
    candidate was verified is a ``timeout`` row, so one slow query neither stops the batch nor
    disappears from it.
    """
    from planner.pipeline import plan_outcome

    return plan_outcome(prepared, query.start, query.goal, options)


#: Prepared maps this process unpickled from ``SharedMap`` payloads, by token (newest last).
_SHARED: OrderedDict[str, Any] = OrderedDict()
#: How many such maps a worker keeps (one batch's maps; a later batch's evict the oldest).
SHARED_MAPS_KEPT = 8
_SHARED_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class SharedMap:
    """A prepared map pickled once for a batch, for workers in other processes.

    Every task carries the same bytes (copying them is cheap), and each worker process
    unpickles them once — which rebuilds the routing index — and keeps the map for the batch's
    other queries, instead of unpickling a fresh copy per query (``share_prepared``).
    """

    token: str
    payload: bytes

    def get(self) -> Any:
        """The prepared map: this process's copy, unpickled on the first call."""
        with _SHARED_LOCK:
            if self.token in _SHARED:
                _SHARED.move_to_end(self.token)
                return _SHARED[self.token]
        prepared = pickle.loads(self.payload)  # the caller's own pickle (share_prepared)
        with _SHARED_LOCK:
            prepared = _SHARED.setdefault(self.token, prepared)
            while len(_SHARED) > SHARED_MAPS_KEPT:
                _SHARED.popitem(last=False)
        return prepared


def share_prepared(prepared: Any, executor: Executor) -> Any:
    """What the tasks of ``run_shared_query`` on ``executor`` receive for ``prepared``.

    An executor with a ``share(obj)`` method (``api.jobs.DaskExecutor``: scattered once to
    every worker) returns its handle; threads of this process get the map itself; any other
    executor (process pools) gets a ``SharedMap``.
    """
    share = getattr(executor, "share", None)
    if callable(share):
        return share(prepared)
    if isinstance(executor, ThreadPoolExecutor):
        return prepared
    return SharedMap(uuid.uuid4().hex, pickle.dumps(prepared, protocol=pickle.HIGHEST_PROTOCOL))


def run_shared_query(shared: Any, query: BatchQuery, options: Any) -> Outcome:
    """``run_query`` on a map from ``share_prepared`` (a ``SharedMap`` or the map itself)."""
    prepared = shared.get() if isinstance(shared, SharedMap) else shared
    return run_query(prepared, query, options)


ItemT = TypeVar("ItemT")
ValueT = TypeVar("ValueT")


@dataclass(frozen=True)
class Finished(Generic[ItemT, ValueT]):
    """One batch item that ended: the ``value`` its work returned, or the ``error`` it raised."""

    item: ItemT
    value: ValueT | None = None
    error: BaseException | None = None


class ItemsLostError(Exception):
    """The executor lost ``items`` in flight (an error of ``run_items``'s ``lost_on`` types, e.g.
    ``BrokenProcessPool`` when a worker process died); the items already yielded are not among
    them."""

    def __init__(self, items: Sequence[Any]) -> None:
        super().__init__(f"{len(items)} batch items lost in flight")
        self.items = tuple(items)


def run_items(
    items: Iterable[ItemT],
    submit: Callable[[ItemT], Future | Finished[ItemT, ValueT]],
    *,
    window: int,
    alone: Callable[[ItemT], bool] | None = None,
    stop: Callable[[], bool] | None = None,
    lost_on: tuple[type[BaseException], ...] = (),
    poll_s: float = 1.0,
) -> Iterator[Finished[ItemT, ValueT]]:
    """Run ``items`` in their order through ``submit``, at most ``window`` in flight; yield each
    as it ends (in the order they end).

    Args:
        submit: starts an item's work → its future, or its ``Finished`` when the item ended
            without work to wait for (run inline, or refused before it started).
        alone: items it is true for run with nothing else in flight (to tell exactly which item
            breaks an executor); put them first in ``items``.
        stop: asked before each round (at least every ``poll_s`` seconds); once true, the
            items in flight are cancelled and the iteration ends.
        lost_on: errors that mean the executor lost its work, not that the item failed. A
            future ending in one (or ``submit`` raising one) raises ``ItemsLostError`` with
            that item and every item still in flight, after the items that ended beside it
            have been yielded.

    Raises:
        ItemsLostError: see ``lost_on``.
    """
    pending = list(items)
    pending.reverse()  # popped from the end: the first item first
    in_flight: dict[Future, ItemT] = {}
    # Futures report here as they end, so a round costs what ended, not what is in flight.
    ended: queue.SimpleQueue[Future] = queue.SimpleQueue()

    def room() -> int:
        if alone is not None and (
            any(alone(i) for i in in_flight.values()) or (pending and alone(pending[-1]))
        ):
            return 1
        return max(1, window)

    try:
        while pending or in_flight:
            if stop is not None and stop():
                for fut in in_flight:
                    fut.cancel()
                return
            while pending and len(in_flight) < room():
                item = pending.pop()
                try:
                    started = submit(item)
                except lost_on:
                    raise ItemsLostError([item, *in_flight.values()]) from None
                if isinstance(started, Finished):
                    yield started
                else:
                    in_flight[started] = item
                    started.add_done_callback(ended.put)
            if not in_flight:
                continue
            done = _ended_by_now(ended, poll_s)
            lost: list[ItemT] = []
            for fut in done:
                item = in_flight.pop(fut)
                exc = fut.exception()
                if isinstance(exc, lost_on):
                    lost.append(item)
                else:
                    yield Finished(item, None if exc is not None else fut.result(), exc)
            if lost:
                # Items that ended before the loss are kept (yielded); the rest went with it.
                raise ItemsLostError([*lost, *in_flight.values()])
    except GeneratorExit:
        # The caller stopped iterating (it failed): what it no longer waits for need not run.
        for fut in in_flight:
            fut.cancel()
        raise


def _ended_by_now(ended: queue.SimpleQueue[Future], timeout_s: float) -> list[Future]:
    """The futures in ``ended`` after waiting up to ``timeout_s`` for the first: those that have
    ended by now are one round (empty when none ended in time)."""
    try:
        done = [ended.get(timeout=timeout_s)]
    except queue.Empty:
        return []
    while True:
        try:
            done.append(ended.get_nowait())
        except queue.Empty:
            return done


def candidate_rejection(candidate: Mapping[str, Any]) -> str | None:
    """Why a candidate of a PlanResult lost, or None for the chosen one.

    The candidate's ``status`` (e.g. ``pruned``, ``slower``, ``rejected``) is the category; the
    free-text ``rejected_reason`` is used only when a row has no status.
    """
    if candidate.get("chosen"):
        return None
    status = candidate.get("status")
    if isinstance(status, str) and status:
        return None if status == "chosen" else status
    reason = candidate.get("rejected_reason")
    return reason if isinstance(reason, str) and reason else None


@dataclass(frozen=True)
class MapAggregate:
    """Figures of one map over its queries (durations s, forces N).

    ``min_fz_margin_n`` is the smallest (min vertical force − F_safe) over the successful plans;
    ``rejected_by_reason`` counts losing candidates by why they lost.
    """

    n_queries: int
    n_ok: int
    status_counts: dict[str, int]
    success_rate: float
    mean_duration_s: float | None
    duration_percentiles_s: dict[str, float]
    min_vertical_force_n: float | None
    min_fz_margin_n: float | None
    rejected_by_reason: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_queries": self.n_queries,
            "n_ok": self.n_ok,
            "status_counts": dict(self.status_counts),
            "success_rate": self.success_rate,
            "mean_duration_s": self.mean_duration_s,
            "duration_percentiles_s": dict(self.duration_percentiles_s),
            "min_vertical_force_n": self.min_vertical_force_n,
            "min_fz_margin_n": self.min_fz_margin_n,
            "rejected_by_reason": dict(self.rejected_by_reason),
        }


def aggregate(results: Sequence[Mapping[str, Any]], f_safe_n: float) -> MapAggregate:
    """Aggregate PlanResult dicts of one map (see ``MapAggregate``)."""
    statuses = Counter(str(r.get("status", "error")) for r in results)
    ok = [r for r in results if r.get("status") == "ok"]
    durations = np.array([float(r["duration_s"]) for r in ok if r.get("duration_s") is not None])
    forces = np.array(
        [float(r["min_vertical_force_n"]) for r in ok if r.get("min_vertical_force_n") is not None]
    )
    rejected: Counter[str] = Counter()
    for r in results:
        for cand in r.get("candidates") or ():
            reason = candidate_rejection(cand)
            if reason is not None:
                rejected[reason] += 1
    n = len(results)
    return MapAggregate(
        n_queries=n,
        n_ok=len(ok),
        status_counts=dict(sorted(statuses.items())),
        success_rate=len(ok) / n if n else 0.0,
        mean_duration_s=float(durations.mean()) if durations.size else None,
        duration_percentiles_s=(
            {f"p{p}": float(np.percentile(durations, p)) for p in DURATION_PERCENTILES}
            if durations.size
            else {}
        ),
        min_vertical_force_n=float(forces.min()) if forces.size else None,
        min_fz_margin_n=float(forces.min() - f_safe_n) if forces.size else None,
        rejected_by_reason=dict(sorted(rejected.items())),
    )


@dataclass(frozen=True)
class BatchReport:
    """Per-query results ``results[map_key][i]`` (in query order) and per-map aggregates."""

    results: dict[str, list[dict[str, Any]]]
    aggregates: dict[str, MapAggregate]

    def to_dict(self) -> dict[str, Any]:
        return {
            "results": self.results,
            "aggregates": {k: a.to_dict() for k, a in self.aggregates.items()},
        }


def _span_m(query: BatchQuery) -> float:
    return math.hypot(query.goal.x_m - query.start.x_m, query.goal.y_m - query.start.y_m)


def run_batch(
    prepared: Mapping[str, Any],
    queries: Mapping[str, Sequence[BatchQuery]],
    options: Any,
    f_safe_n: float,
    executor: Executor | None = None,
    on_result: Callable[[str, int, dict[str, Any]], None] | None = None,
) -> BatchReport:
    """Plan every query of every map.

    Args:
        prepared: map key → prepared map.
        queries: map key → its queries (keys must be a subset of ``prepared``'s).
        options: ``PlanOptions`` for every query.
        f_safe_n: the vehicle's F_safe (N) for the margin figure.
        executor: where queries run; ``None`` runs them here, in order.
        on_result: called as ``(map_key, index, result)`` when a result arrives (any order).
    """
    missing = sorted(set(queries) - set(prepared))
    if missing:
        raise ValueError(f"queries given for maps that were not prepared: {', '.join(missing)}")
    slots = [(key, i) for key, qs in queries.items() for i in range(len(qs))]
    if executor is not None:
        # Longest first (by straight-line distance, a rough cost): the last queries to start
        # are short ones, so the workers end close together instead of one waiting on a long
        # query started last.
        slots.sort(key=lambda s: -_span_m(queries[s[0]][s[1]]))
        # Each map is unpickled once per worker, not with every query (Dask: also sent once;
        # a process pool still pipes its bytes with each task).
        shared = {key: share_prepared(prepared[key], executor) for key in queries}

    def submit(slot: tuple[str, int]) -> Future | Finished[tuple[str, int], Outcome]:
        key, i = slot
        if executor is None:
            # here, in order; its errors raise here
            return Finished(slot, run_query(prepared[key], queries[key][i], options))
        return executor.submit(run_shared_query, shared[key], queries[key][i], options)

    results: dict[str, list[dict[str, Any] | None]] = {
        k: [None] * len(q) for k, q in queries.items()
    }
    # Inline, one at a time so that ``on_result`` reports progress; else all are queued at once.
    window = 1 if executor is None else len(slots)
    for done in run_items(slots, submit, window=window):
        if done.error is not None:
            raise done.error
        key, i = done.item
        res = queries[key][i].annotate(done.value.row())
        results[key][i] = res
        if on_result is not None:
            on_result(key, i, res)
    final = {k: [r for r in v if r is not None] for k, v in results.items()}
    return BatchReport(
        results=final, aggregates={k: aggregate(v, f_safe_n) for k, v in final.items()}
    )
