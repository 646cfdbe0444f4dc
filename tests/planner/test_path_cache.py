"""CachedPath: the same answers as the wrapped spline, computed once per grid."""

from __future__ import annotations

import pickle

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.path.path_cache import CachedPath
from tests.random_paths import turning_spline

BOX = shapely.box(-100.0, -100.0, 100.0, 100.0)


def _spline(seed: int):
    return turning_spline(seed, 6, BOX)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 400))
def test_differentials_equal_the_spline_methods(seed, n):
    spline = _spline(seed)
    s = np.linspace(0.0, spline.length_m, n)
    for first in ("d1", "d2", "d3", "k", "dk"):
        cached = CachedPath(spline)
        # Whatever is asked first, every quantity afterwards is the spline's own number.
        getattr_first = {
            "d1": lambda c: c.derivative(s, 1),
            "d2": lambda c: c.derivative(s, 2),
            "d3": lambda c: c.derivative(s, 3),
            "k": lambda c: c.curvature(s),
            "dk": lambda c: c.curvature_derivative(s),
        }
        getattr_first[first](cached)
        for order in (1, 2, 3):
            np.testing.assert_array_equal(cached.derivative(s, order), spline.derivative(s, order))
        np.testing.assert_array_equal(cached.curvature(s), spline.curvature(s))
        np.testing.assert_array_equal(
            cached.curvature_derivative(s), spline.curvature_derivative(s)
        )
        np.testing.assert_array_equal(cached.position(s), spline.position(s))


def test_memo_is_per_owner_identity_and_not_pickled():
    cached = CachedPath(_spline(1))
    calls = []
    a, b = object(), object()

    def make(tag):
        calls.append(tag)
        return tag

    assert cached.memo(("k",), (a,), lambda: make("a")) == "a"
    assert cached.memo(("k",), (a,), lambda: make("again")) == "a"
    assert cached.memo(("k",), (b,), lambda: make("b")) == "b"
    assert calls == ["a", "b"]
    clone = pickle.loads(pickle.dumps(cached))
    assert clone.memo(("k",), (a,), lambda: make("fresh")) == "fresh"
    cached.clear()
    assert cached.memo(("k",), (a,), lambda: make("cleared")) == "cleared"


def test_path_variants_keep_one_view_per_spline_among_the_last_few():
    # A spline asked for again gets the view its evaluations are memoised in; the query's
    # older scored splines are let go, and one of them asked for again is evaluated again.
    from planner.path.analytic_paths import StraightPath
    from planner.path.variants import MAX_VIEWS, PathVariants

    paths = PathVariants(BOX, 0.2)
    lines = [StraightPath((0.0, 0.0), 0.1 * i, 5.0 + i) for i in range(MAX_VIEWS + 2)]
    first = paths.view(lines[0])
    assert paths.view(lines[0]) is first and first.path is lines[0]
    v1 = paths.view(lines[1])
    for line in lines[2:MAX_VIEWS]:
        paths.view(line)
    paths.view(lines[0])  # the most recently used is kept
    for line in lines[MAX_VIEWS:]:
        paths.view(line)
    assert paths.view(lines[0]) is first
    again = paths.view(lines[1])  # evicted: a fresh view of the same path
    assert again is not v1 and again.path is lines[1] and again.length_m == 6.0
    assert len(paths._views) == MAX_VIEWS


def test_an_eviction_by_another_thread_between_lookup_and_reuse_is_harmless():
    """Two requests reading one kept plan's path: another thread evicts the memo entry a lookup
    has just found, before the lookup marks it used. The lookup still returns its value (no
    KeyError from the store) and the other thread's entries are kept after it."""
    import threading

    cached = CachedPath(_spline(2))
    owner = object()
    assert cached.memo(("kept",), (owner,), lambda: "value") == "value"
    evictor: list[threading.Thread] = []

    def evict() -> None:
        for j in range(6):  # more than are kept
            cached.memo((j,), (owner,), lambda j=j: j)

    class Owners:
        """(owner,), whose second iteration (the lookup's identity check) lets another thread
        evict first, waiting for it up to 0.2 s."""

        def __init__(self) -> None:
            self.iterations = 0

        def __iter__(self):
            self.iterations += 1
            if self.iterations == 2:
                evictor.append(threading.Thread(target=evict))
                evictor[0].start()
                evictor[0].join(timeout=0.2)
            return iter((owner,))

    assert cached.memo(("kept",), Owners(), lambda: "recomputed") == "value"
    evictor[0].join()
    assert [cached.memo((j,), (owner,), lambda: "lost") for j in range(2, 6)] == [2, 3, 4, 5]
