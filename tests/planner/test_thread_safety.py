"""One prepared map, planned on from several threads at once.

GEOS prepared geometries are not thread-safe: their lazily built indexes and the line
predicates' scratch state are shared (libgeos/geos#825), and shapely releases the GIL around
them, so two threads querying one prepared territory crash the process (seen in CI: a segfault
in ``shapely.covers`` from two batch threads). Thread pools, Dask workers with several threads
and a user's own threads all share prepared maps, so ``plan_prepared`` must be safe there.

The threads run in a child process: a crash then fails this test instead of killing pytest.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

_SCRIPT = textwrap.dedent(
    """
    import pickle, sys, threading
    from concurrent.futures import ThreadPoolExecutor

    from planner.maps import map_from_dict
    from planner.pipeline import PlanOptions, plan_prepared, prepare_map
    from planner.types import Pose
    from tests.loop_room import LOOP_GOAL, LOOP_ROOM, LOOP_START

    base = prepare_map(map_from_dict(LOOP_ROOM))
    options = PlanOptions(k=1)
    queries = [
        (Pose(*LOOP_START), Pose(*LOOP_GOAL)),
        (Pose(2.5, 2.0, 0.0), Pose(17.5, 10.0, 0.0)),
        (Pose(10.0, 2.0, 0.0), Pose(10.0, 10.0, 1.0)),
    ]
    serial = [plan_prepared(base, s, g, options).duration_s for s, g in queries]
    for _ in range(int(sys.argv[1])):
        # A fresh copy each round, as a worker unpickles a stored map: nothing prepared yet,
        # so the threads also race to build the lazy indexes.
        prepared = pickle.loads(pickle.dumps(base))
        gate = threading.Barrier(4)

        def run(i):
            gate.wait()
            s, g = queries[i % len(queries)]
            return plan_prepared(prepared, s, g, options).duration_s

        with ThreadPoolExecutor(4) as pool:
            got = list(pool.map(run, range(4)))
        assert got == [serial[i % len(queries)] for i in range(4)], (got, serial)
    print("ok")
    """
)


@pytest.mark.slow
def test_plan_prepared_from_several_threads_on_one_map() -> None:
    # The race needs luck to show: before the fix 40 rounds crashed 2 runs in 3, and a
    # crash can also leave the child hung on a corrupted heap (hence the timeout).
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _SCRIPT, "80"],
            cwd=REPO,
            env={**os.environ, "PYTHONPATH": str(REPO)},
            capture_output=True,
            text=True,
            timeout=250,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the threads hung (a corrupted GEOS heap?):\n{exc.stderr}")
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), (
        f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    )


def test_the_lock_travels_with_the_territory() -> None:
    import pickle
    import threading
    from dataclasses import replace

    from planner.maps import map_from_dict
    from planner.pipeline import prepare_map
    from tests.loop_room import LOOP_ROOM

    prepared = prepare_map(map_from_dict(LOOP_ROOM))
    # A map derived by replace shares the territory's geometries, so it shares their lock.
    derived = replace(prepared, graph=prepared.graph.copy())
    assert derived.exclusive() is prepared.exclusive()
    # Pickled maps get a lock of their own when loaded (a lock cannot cross processes).
    loaded = pickle.loads(pickle.dumps(prepared))
    assert loaded.exclusive() is not prepared.exclusive()
    got: list[bool] = []
    with loaded.exclusive():
        # Re-entrant for the holder, closed to another thread until released.
        with loaded.exclusive():
            pass
        other = threading.Thread(target=lambda: got.append(loaded.exclusive().acquire(False)))
        other.start()
        other.join()
    assert got == [False]
