"""Tell the user when numba compiles omniplan's kernels (a first run), and how long it took.

Kernels are compiled on their first call and cached on disk (``__pycache__``, or
``NUMBA_CACHE_DIR``), so only a fresh install pays; without a word that first run looks hung.
numba reports each real compilation (not a load from its cache) through its event API; the first
one of our kernels prints one line, and ``finish`` prints the total.

A command about to plan calls ``expect_planning`` once it has imported the planner. On a first run
(the lane kernel not in the cache) that forks a helper process (``warm_late`` of
``api.warmup``; a fork starts with this process's imports) that compiles what the plan will need,
from the last (the verifying simulation's lane) back, into the same on-disk cache while this
process compiles from the first. Both claim each kernel before compiling it
(``api.compile_claims``): this process loads what the helper has saved, waits for what it is
compiling (compiling the helper's remaining kernels itself rather than idle), and neither
compiles a kernel twice. ``finish`` ends the helper if it is still running.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TextIO

from numba.core import event

from api import compile_claims

#: Kernels of these packages count; numba's own helpers compile only inside them.
_PACKAGES = ("dynamics.", "planner.", "api.")

#: The notice ``install`` registered last (the one ``expect_planning`` starts the helper of).
_installed: CompileNotice | None = None


def warm_late() -> None:
    """What the helper process runs: ``api.warmup.warm_late``."""
    from api.warmup import warm_late as run

    run()


class CompileNotice(event.Listener):
    """Listener for ``numba:compile``: one line at the first compilation, wall time summed.

    numba compiles under one process-wide lock, so compilations never overlap; nested events
    (a kernel compiling the kernels it calls) count once, at the outermost level.
    """

    def __init__(
        self, stream: TextIO | None = None, helper: Callable[[], None] | None = warm_late
    ) -> None:
        self._stream = stream
        self._lock = threading.Lock()
        self._depth = 0
        self._started_at = 0.0
        self._helper_run = helper
        #: The helper process, once started (see the module docstring).
        self.helper: BaseProcess | None = None
        self.seconds = 0.0
        self.kernels = 0

    def _write(self, text: str) -> None:
        stream = self._stream or sys.stderr
        print(text, file=stream, flush=True)

    def on_start(self, ev: event.Event) -> None:
        with self._lock:
            if self._depth == 0:
                if not _ours(ev):
                    return
                if self.kernels == 0:
                    self._write("omniplan: compiling kernels, first run only …")
                self._started_at = time.perf_counter()
                self.kernels += 1
            self._depth += 1

    def start_helper(self) -> None:
        """Start the helper process unless it was started already (or there is none)."""
        with self._lock:
            if self.helper is None and self._helper_run is not None:
                self.helper = _start_helper(self._helper_run)

    def on_end(self, ev: event.Event) -> None:
        with self._lock:
            if self._depth == 0:
                return
            self._depth -= 1
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._started_at

    def finish(self) -> None:
        """End the helper process if it still runs; print how long compiling took, if anything
        was compiled."""
        global _installed
        if _installed is self:
            _installed = None
        compile_claims.uninstall()
        if self.helper is not None:
            if self.helper.is_alive():
                # What it is still compiling, this process did not need.
                self.helper.terminate()
            self.helper.join()
        if self.kernels:
            self._write(
                f"omniplan: compiled {self.kernels} kernels in {self.seconds:.1f} s "
                "(cached; later runs start warm)"
            )


def _module(ev: event.Event) -> str:
    dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
    return getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""


def _ours(ev: event.Event) -> bool:
    return _module(ev).startswith(_PACKAGES)


def _lane_cached() -> bool:
    """Whether numba's disk cache has an entry for the verifying simulation's lane kernel
    (``dynamics.simulate.LANE_KERNEL``, the last a first plan compiles: with it cached, the run
    is warm), looked up with numba's own cache locators without compiling or loading it.
    ``expect_planning`` calls this once the planner, and with it ``dynamics.simulate``, is
    imported, so the import here costs nothing. True when that cannot be told (numba's cache
    internals differ; the first compilation then decides)."""
    from numba.core.caching import CacheImpl

    from dynamics.simulate import LANE_KERNEL

    py_func = LANE_KERNEL.py_func
    source = py_func.__code__.co_filename
    # numba's cache entries are named ``<file stem>.<qualname>-<line>.<abi>.nbi``.
    pattern = f"{Path(source).stem}.{py_func.__qualname__}-*.nbi"
    for locator_class in getattr(CacheImpl, "_locator_classes", ()):
        locator = locator_class.from_function(py_func, source)
        if locator is not None:
            return any(Path(locator.get_cache_path()).glob(pattern))
    return True


def _start_helper(run: Callable[[], None]) -> BaseProcess:
    """``run`` in a forked process: it starts with this process's imports (the planner's, a
    second or more of CPU a fresh interpreter would spend again); daemonic, so it ends with this
    process at the latest."""
    process = multiprocessing.get_context("fork").Process(
        target=_helper_main, args=(run,), name="omniplan-compile-helper", daemon=True
    )
    process.start()
    return process


def _helper_main(run: Callable[[], None]) -> None:
    if sys.platform == "linux":
        # Ended with this process even when it is killed (a daemonic child is ended only at a
        # normal exit): prctl(PR_SET_PDEATHSIG, SIGTERM).
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)
    # The fork has this process's notice and output: the helper reports nothing.
    if _installed is not None:
        event.unregister("numba:compile", _installed)
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (1, 2):
        os.dup2(devnull, fd)
    sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 (for the process's life)
    run()


def install(
    stream: TextIO | None = None, helper: Callable[[], None] | None = warm_late
) -> CompileNotice:
    """Register a ``CompileNotice`` for the rest of the process and claim its compilations
    (``api.compile_claims``, until ``finish``); return the notice. ``helper``: what the helper
    process runs, ``None`` for no helper."""
    global _installed
    notice = CompileNotice(stream, helper)
    event.register("numba:compile", notice)
    compile_claims.install(spare=_spare)
    _installed = notice
    return notice


def expect_planning() -> None:
    """Called by a command about to plan, once it has imported the planner: on a first run,
    start the installed notice's helper."""
    if _installed is not None and not _lane_cached():
        from numba.core.registry import cpu_target

        # numba's CPU target (LLVM and the lowering registries, ~0.4 s of CPU), which this
        # process builds at its first compilation anyway, built before the fork: the helper
        # starts with it.
        cpu_target.target_context.refresh()
        _installed.start_helper()


def _spare() -> list[compile_claims.Spare]:
    """What this process compiles while it would wait for the helper: the helper's kernels of
    known signatures (not its lane, which it reaches by running simulations: those must not
    run inside a compilation, which holds numba's lock while its threads would need it)."""
    # Imported on first use: installing the notice must not load the kernels.
    from api.warmup import late_steps

    return late_steps()[:-1]
