"""Tell the user when numba compiles omniplan's kernels (a first run), and how long it took.

Kernels are compiled on their first call and cached on disk (``__pycache__``, or
``NUMBA_CACHE_DIR``), so only a fresh install pays; without a word that first run looks hung.
numba reports each real compilation (not a load from its cache) through its event API; the first
one of our kernels prints one line, and ``finish`` prints the total.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

from numba.core import event

#: Kernels of these packages count; numba's own helpers compile only inside them.
_PACKAGES = ("dynamics.", "planner.", "api.")


class CompileNotice(event.Listener):
    """Listener for ``numba:compile``: one line at the first compilation, wall time summed.

    numba compiles under one process-wide lock, so compilations never overlap; nested events
    (a kernel compiling the kernels it calls) count once, at the outermost level.
    """

    def __init__(self, stream: TextIO | None = None) -> None:
        self._stream = stream
        self._lock = threading.Lock()
        self._depth = 0
        self._started_at = 0.0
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

    def on_end(self, ev: event.Event) -> None:
        with self._lock:
            if self._depth == 0:
                return
            self._depth -= 1
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._started_at

    def finish(self) -> None:
        """Print how long compiling took, if anything was compiled."""
        if self.kernels:
            self._write(
                f"omniplan: compiled {self.kernels} kernels in {self.seconds:.1f} s "
                "(cached; later runs start warm)"
            )


def _ours(ev: event.Event) -> bool:
    dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module.startswith(_PACKAGES)


def install(stream: TextIO | None = None) -> CompileNotice:
    """Register a ``CompileNotice`` for the rest of the process and return it."""
    notice = CompileNotice(stream)
    event.register("numba:compile", notice)
    return notice
