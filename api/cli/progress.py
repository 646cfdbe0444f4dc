"""Progress of long CLI work: a rich bar on a terminal, plain log lines otherwise.

A redirected stderr (a CI log, ``2> run.log``, a container's log driver) gets one line per step
and per tenth of the work done (at most one every ``min_interval_s``), so a long batch still
shows that it moves; a terminal gets the live bar.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO


class PlainProgress:
    """``advance()`` counts finished items and logs ``omniplan: <what> i/n (p %), t s``."""

    def __init__(
        self, what: str, total: int, stream: TextIO | None = None, min_interval_s: float = 5.0
    ) -> None:
        self.what, self.total, self.done = what, total, 0
        self.stream = stream or sys.stderr
        self.min_interval_s = min_interval_s
        self.t0 = self._last = time.monotonic()
        self._next_fraction = 0.1
        self._log()

    def _log(self) -> None:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        elapsed = time.monotonic() - self.t0
        print(
            f"omniplan: {self.what} {self.done}/{self.total} ({pct:.0f} %), {elapsed:.1f} s",
            file=self.stream,
            flush=True,
        )
        self._last = time.monotonic()

    def advance(self, *_: Any) -> None:
        self.done += 1
        fraction = self.done / self.total if self.total else 1.0
        due = time.monotonic() - self._last >= self.min_interval_s
        if self.done == self.total or (fraction >= self._next_fraction and due):
            self._log()
            while self._next_fraction <= fraction:
                self._next_fraction += 0.1


@contextmanager
def step(console: Any, text: str) -> Iterator[None]:
    """A spinner on a terminal; one ``omniplan: <text>`` line otherwise."""
    if console.is_terminal:
        with console.status(text):
            yield
    else:
        print(f"omniplan: {text}", file=console.file, flush=True)
        yield


#: A redirected stderr hears of a step only once it has run this long (s): quick commands keep
#: their one-line output (and one-line errors), long ones show that they move.
SLOW_STEP_S = 10.0


@contextmanager
def slow_step(
    text: str, after_s: float = SLOW_STEP_S, stream: TextIO | None = None
) -> Iterator[None]:
    """One ``omniplan: <text> …`` line on stderr once the step has run ``after_s`` seconds, and
    ``omniplan: <text>: done in T s`` when it ends; nothing for a step that ends sooner. On a
    terminal and off it alike (a terminal user also wants to know why nothing happens)."""
    out = stream or sys.stderr
    t0 = time.monotonic()
    told = threading.Event()

    def tell() -> None:
        told.set()
        print(f"omniplan: {text} …", file=out, flush=True)

    timer = threading.Timer(after_s, tell)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if told.is_set():
            print(f"omniplan: {text}: done in {time.monotonic() - t0:.1f} s", file=out, flush=True)


@contextmanager
def progress(console: Any, what: str, total: int) -> Iterator[Any]:
    """An object with ``advance()``: a rich bar on a terminal, :class:`PlainProgress` otherwise."""
    if not console.is_terminal:
        yield PlainProgress(what, total, stream=console.file)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    )
    with bar:
        task = bar.add_task(what, total=total)

        class _Advance:
            def advance(self, *_: Any) -> None:
                bar.advance(task)

        yield _Advance()
