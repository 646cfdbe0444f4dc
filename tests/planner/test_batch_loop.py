"""planner.batch.run_items: the one loop over batch items (window, isolation, stop, lost work)."""

from __future__ import annotations

import threading
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool

import pytest

from planner.batch import Finished, ItemsLostError, run_items


class _Manual:
    """Futures the test finishes by hand; records what was in flight at each submission."""

    def __init__(self) -> None:
        self.futures: dict[int, Future] = {}
        self.in_flight_at_submit: list[int] = []

    def submit(self, item: int) -> Future:
        self.in_flight_at_submit.append(sum(not f.done() for f in self.futures.values()))
        fut: Future = Future()
        fut.set_running_or_notify_cancel()
        self.futures[item] = fut
        return fut


def _done(value: object = None, error: BaseException | None = None) -> Future:
    fut: Future = Future()
    if error is None:
        fut.set_result(value)
    else:
        fut.set_exception(error)
    return fut


def test_every_item_once_with_its_value_or_error() -> None:
    boom = ValueError("bad item")

    def submit(i: int) -> Future | Finished[int, int]:
        if i == 0:
            return Finished(i, 100)  # ended without work to wait for
        return _done(error=boom) if i == 3 else _done(i * i)

    got = {f.item: f for f in run_items(range(5), submit, window=2)}
    assert sorted(got) == [0, 1, 2, 3, 4]
    assert got[0].value == 100 and got[2].value == 4 and got[4].value == 16
    assert got[3].error is boom and got[3].value is None


def test_window_bounds_the_items_in_flight() -> None:
    manual = _Manual()
    loop = run_items(range(6), manual.submit, window=2, poll_s=0.01)
    finisher = threading.Thread(target=_finish_in_order, args=(manual, 6), daemon=True)
    finisher.start()
    assert sorted(f.item for f in loop) == list(range(6))
    finisher.join(5)
    assert max(manual.in_flight_at_submit) <= 1  # so never more than two at once


def _finish_in_order(manual: _Manual, n: int) -> None:
    for i in range(n):
        while i not in manual.futures:
            threading.Event().wait(0.001)
        manual.futures[i].set_result(i)


def test_alone_items_run_with_nothing_beside_them() -> None:
    in_flight: list[int] = []
    peak_with_alone: list[int] = []

    def submit(i: int) -> Future:
        in_flight.append(i)
        if any(j in (0, 1) for j in in_flight):
            peak_with_alone.append(len(in_flight))
        return _done(i)

    for f in run_items([0, 1, 2, 3, 4], submit, window=3, alone=lambda i: i in (0, 1)):
        in_flight.remove(f.item)
    assert peak_with_alone and max(peak_with_alone) == 1


def test_stop_cancels_what_is_in_flight_and_ends() -> None:
    futures: dict[int, Future] = {}
    stopped = threading.Event()

    def submit(i: int) -> Future:
        futures[i] = _done("a") if i == 0 else Future()
        return futures[i]

    seen = []
    for f in run_items(range(10), submit, window=3, stop=stopped.is_set):
        seen.append(f.item)
        stopped.set()
    assert seen == [0]
    assert sorted(futures) == [0, 1, 2]  # nothing new was submitted after the stop
    assert futures[1].cancelled() and futures[2].cancelled()


def test_lost_work_raises_with_the_items_still_in_flight_after_the_finished_ones() -> None:
    futures: dict[int, Future] = {}

    def submit(i: int) -> Future:
        futures[i] = _done("a") if i == 0 else Future()
        return futures[i]

    loop = run_items(range(4), submit, window=3, lost_on=(BrokenProcessPool,))
    seen: list[int] = []
    with pytest.raises(ItemsLostError) as info:
        for f in loop:
            seen.append(f.item)
            futures[1].set_exception(BrokenProcessPool("a worker died"))
    assert seen == [0]  # it ended before the loss, so it is kept
    assert sorted(info.value.items) == [1, 2, 3]  # 3 took the place 0 left


def test_a_submit_that_raises_a_lost_error_names_it_and_the_items_in_flight() -> None:
    def submit(i: int) -> Future:
        if i == 2:
            raise BrokenProcessPool("the pool broke before it took the item")
        return Future()  # never finishes

    with pytest.raises(ItemsLostError) as info:
        list(run_items(range(4), submit, window=4, lost_on=(BrokenProcessPool,)))
    assert sorted(info.value.items) == [0, 1, 2]


def test_a_lost_error_not_declared_is_the_items_own_error() -> None:
    broken = BrokenProcessPool("a worker died")
    (only,) = run_items([7], lambda i: _done(error=broken), window=1)
    assert only.item == 7 and only.error is broken


def test_a_caller_that_stops_iterating_cancels_what_is_in_flight() -> None:
    futures: list[Future] = []

    def submit(i: int) -> Future:
        fut = _done(i) if i == 0 else Future()
        futures.append(fut)
        return fut

    loop = run_items(range(3), submit, window=3)
    assert next(loop).item == 0
    loop.close()
    assert all(f.cancelled() for f in futures[1:])
