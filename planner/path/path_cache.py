"""Memoised evaluation of an arc-length path on the few grids a profile uses over and over.

Comparing yaw laws and tightening a profile evaluate the same path at the same arc lengths many
times (spline evaluation dominates the profile's cost), so the results are kept per grid.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from planner.path.heading import ArcLengthPath
from planner.path.splines import PathSpline

_MAX_GRIDS = 6
#: Profile problems (large: rows at every dense sample) kept per path.
_MAX_MEMO = 4


class CachedPath:
    """Wraps a path (``PathSpline`` interface); same answers, computed once per (grid, quantity).

    Threads may share one (a kept plan's path read by two requests): the stores are changed under
    a lock, the values computed outside it (two threads may compute one value twice; either is
    kept, they are equal).

    Attributes:
        path: the wrapped path.
        length_m: its length (m).
    """

    def __init__(self, path: ArcLengthPath) -> None:
        self.path = path.path if isinstance(path, CachedPath) else path
        self.length_m = float(self.path.length_m)
        self._store: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._memo: OrderedDict[tuple, tuple[tuple, Any]] = OrderedDict()
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        return {"path": self.path, "length_m": self.length_m}

    def __setstate__(self, state: dict) -> None:
        self.path = state["path"]
        self.length_m = state["length_m"]
        self._store = OrderedDict()
        self._memo = OrderedDict()
        self._lock = threading.Lock()

    def memo(self, key: tuple, owners: tuple, compute: Callable[[], Any]) -> Any:
        """``compute()`` once per ``key`` and identical ``owners`` (objects compared by identity,
        e.g. the yaw law and vehicle a profile problem was built for); the last few are kept."""
        k = (key, tuple(id(o) for o in owners))
        with self._lock:
            hit = self._memo.get(k)
            if hit is not None and all(a is b for a, b in zip(hit[0], owners, strict=True)):
                self._memo.move_to_end(k)
                return hit[1]
        value = compute()
        with self._lock:
            self._memo[k] = (owners, value)
            while len(self._memo) > _MAX_MEMO:
                self._memo.popitem(last=False)
        return value

    def clear(self) -> None:
        """Forget every memoised result (they are rebuilt on demand)."""
        with self._lock:
            self._store.clear()
            self._memo.clear()

    def _get(self, what: str, s, compute) -> np.ndarray:
        arr = np.ascontiguousarray(np.asarray(s, dtype=float).reshape(-1))
        key = (what, arr.size, hash(arr.tobytes()))
        with self._lock:
            hit = self._store.get(key)
        if hit is None:
            hit = np.asarray(compute(arr))
            hit.flags.writeable = False
            with self._lock:
                self._store[key] = hit
                while len(self._store) > 6 * _MAX_GRIDS:
                    self._store.popitem(last=False)
        return hit

    def position(self, s: np.ndarray) -> np.ndarray:
        """Shape (N, 2), m."""
        return self._get("p", s, self.path.position)

    def derivative(self, s: np.ndarray, order: int = 1) -> np.ndarray:
        """d^order position / ds^order, Shape (N, 2)."""
        if order in (1, 2, 3) and isinstance(self.path, PathSpline):
            return self._differential(f"d{order}", s)
        return self._get(f"d{order}", s, lambda a: self.path.derivative(a, order))

    def _differential(self, what: str, s) -> np.ndarray:
        # A profile needs d1, d2, the curvature and its derivative on the same grid: one pass of
        # the spline's parameter derivatives gives them all (``PathSpline.differentials``).
        found: dict[str, np.ndarray] = {}

        def compute(a: np.ndarray) -> np.ndarray:
            found.update(self.path.differentials(a))
            return found[what]

        out = self._get(what, s, compute)
        for key, value in found.items():
            if key != what:
                self._get(key, s, lambda _a, v=value: v)
        return out

    def tangent(self, s: np.ndarray) -> np.ndarray:
        """Unit tangent, Shape (N, 2)."""
        return self.derivative(s, 1)

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m), Shape (N,)."""
        if isinstance(self.path, PathSpline):
            return self._differential("k", s)
        return self._get("k", s, self.path.curvature)

    def curvature_derivative(self, s: np.ndarray) -> np.ndarray:
        """d curvature / ds (1/m²), Shape (N,)."""
        if isinstance(self.path, PathSpline):
            return self._differential("dk", s)
        return self._get("dk", s, self.path.curvature_derivative)

    def __getattr__(self, name: str):
        # Everything else (to_nurbs, sample, ...) is the wrapped path's.
        if name in ("path", "_store", "_memo", "_lock", "length_m"):
            raise AttributeError(name)
        return getattr(self.path, name)
