"""The loop room shared by the plan tests: two routes round a central block, so every query
across it has several candidates."""

from __future__ import annotations

import math

LOOP_ROOM = {
    "format": "omniplan-map",
    "version": 1,
    "name": "loop-room",
    "units": "m",
    "boundary": [[[0, 0], [20, 0], [20, 12], [0, 12], [0, 0]]],
    "obstacles": [[[[7, 4], [13, 4], [13, 8], [7, 8], [7, 4]]]],
    "markers": [],
}
#: (x m, y m, yaw rad) of the query across the block.
LOOP_START = (2.5, 6.0, 0.0)
LOOP_GOAL = (17.5, 6.0, math.pi / 2)
