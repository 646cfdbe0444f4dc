"""Tell the user when numba compiles omniplan's kernels (a first run), and how long it took.

Kernels are compiled on their first call and cached on disk (``__pycache__``, or
``NUMBA_CACHE_DIR``), so only a fresh install pays; without a word that first run looks hung.
numba reports each real compilation (not a load from its cache) through its event API; the first
one of our kernels prints one line, and ``finish`` prints the total.

The first compilation of a planner kernel also starts a helper process (``HELPER_COMMAND``) that
compiles what a plan reaches after its map and its paths (``api.warmup.warm_late``: the speed
profile's kernels, then the verifying simulation) into the same on-disk cache while this process
compiles the map's and the paths'. numba looks in its cache before compiling a kernel, so this
process then loads them: a first plan compiles on both cores. Should the plan get to its
simulation first, it waits for the helper (``dynamics.simulate.before_first_lane``) rather than
compile the lane a second time. ``finish`` ends the helper if it is still running.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TextIO

from numba.core import event

#: Kernels of these packages count; numba's own helpers compile only inside them.
_PACKAGES = ("dynamics.", "planner.", "api.")

#: The helper process's command line (run with this package importable).
HELPER_COMMAND = (sys.executable, "-c", "from api.warmup import warm_late; warm_late()")


class CompileNotice(event.Listener):
    """Listener for ``numba:compile``: one line at the first compilation, wall time summed.

    numba compiles under one process-wide lock, so compilations never overlap; nested events
    (a kernel compiling the kernels it calls) count once, at the outermost level.
    """

    def __init__(
        self, stream: TextIO | None = None, helper: Sequence[str] | None = HELPER_COMMAND
    ) -> None:
        self._stream = stream
        self._lock = threading.Lock()
        self._depth = 0
        self._started_at = 0.0
        self._helper_command = helper
        #: The helper process, once started (see the module docstring).
        self.helper: subprocess.Popen | None = None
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
                if (
                    self.helper is None
                    and self._helper_command
                    and _module(ev).startswith("planner.")
                ):
                    self.helper = _start_helper(self._helper_command)
                    _simulation().before_first_lane.append(self.wait_for_helper)
                self._started_at = time.perf_counter()
                self.kernels += 1
            self._depth += 1

    def on_end(self, ev: event.Event) -> None:
        with self._lock:
            if self._depth == 0:
                return
            self._depth -= 1
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._started_at

    def wait_for_helper(self, timeout_s: float = 300.0) -> None:
        """Wait until the helper process has ended (at most ``timeout_s``), if there is one."""
        if self.helper is not None:
            # After the timeout this process compiles what it needs itself.
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.helper.wait(timeout=timeout_s)

    def finish(self) -> None:
        """End the helper process if it still runs; print how long compiling took, if anything
        was compiled."""
        if self.helper is not None:
            hooks = _simulation().before_first_lane
            if self.wait_for_helper in hooks:
                hooks.remove(self.wait_for_helper)
            if self.helper.poll() is None:
                # What it is still compiling, this process did not need.
                self.helper.terminate()
                self.helper.wait()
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


def _simulation() -> ModuleType:
    # Imported on first use: installing the notice must not load the dynamics kernels.
    return importlib.import_module("dynamics.simulate")


def _start_helper(command: Sequence[str]) -> subprocess.Popen:
    """``command`` in the background, silent, with this checkout's packages first on its path."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.environ.get("PYTHONPATH")
    env = dict(os.environ, PYTHONPATH=root + (os.pathsep + path if path else ""))
    return subprocess.Popen(
        list(command),
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def install(
    stream: TextIO | None = None, helper: Sequence[str] | None = HELPER_COMMAND
) -> CompileNotice:
    """Register a ``CompileNotice`` for the rest of the process and return it; ``helper``: the
    helper process's command line, ``None`` for none."""
    notice = CompileNotice(stream, helper)
    event.register("numba:compile", notice)
    return notice
