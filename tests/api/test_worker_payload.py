"""A stored prepared map that no longer unpickles (an older release's classes moved) is prepared
again instead of failing the query."""

from __future__ import annotations

import pickle

import pytest

from api import worker
from planner.pipeline import PreparedMap
from tests.loop_room import LOOP_ROOM


@pytest.mark.parametrize(
    "payload",
    [
        b"not a pickle at all",
        # what a pickle of a class from the module before the planner's move looks like
        b"\x80\x05\x95\x1d\x00\x00\x00\x00\x00\x00\x00\x8c\x0cplanner.plan\x94\x8c\x0bPreparedMap\x94\x93\x94.",
    ],
)
def test_an_unreadable_stored_payload_is_prepared_again(payload):
    worker._prepared_cache.clear()
    with pytest.raises((pickle.UnpicklingError, ImportError, AttributeError, EOFError)):
        pickle.loads(payload)  # noqa: S301 (the case under test)
    prepared, computed = worker._prepared("k-old", LOOP_ROOM, payload)
    assert computed and isinstance(prepared, PreparedMap)
    # the fresh one is what the process keeps for that key from now on
    assert worker._prepared("k-old", LOOP_ROOM, payload) == (prepared, False)
    worker._prepared_cache.clear()
