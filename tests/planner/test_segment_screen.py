"""planner.graph.segment_screen: its certain verdicts agree with GEOS's segment distance."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.graph.segment_screen import CLEAR, NEAR, UNSURE, screen_segments
from planner.space.clearance import boundary_segments, geometry_boundary_index

box = st.tuples(st.floats(0.5, 8.5), st.floats(0.5, 8.5), st.floats(0.1, 1.5), st.floats(0.1, 1.5))


@given(st.lists(box, min_size=1, max_size=8), st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_verdicts_match_geos_distance(boxes, seed):
    holes = shapely.union_all([shapely.box(x, y, x + w, y + h) for x, y, w, h in boxes])
    geom = shapely.box(0, 0, 10, 10).difference(holes)
    index = geometry_boundary_index(geom)
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.5, 10.5, (200, 2))
    b = a + rng.normal(0, 2.0, (200, 2))
    need = rng.uniform(0.0, 0.5 * index.grid.cell_m, 200)
    verdict = screen_segments(index.grid, a, b, need)
    tree = shapely.STRtree(boundary_segments(geom))
    _, dist = tree.query_nearest(
        shapely.linestrings(np.stack([a, b], axis=1)), return_distance=True, all_matches=False
    )
    assert set(np.unique(verdict)) <= {CLEAR, NEAR, UNSURE}
    assert np.all(dist[verdict == CLEAR] >= need[verdict == CLEAR])
    assert np.all(dist[verdict == NEAR] < need[verdict == NEAR])
    # the screen decides most segments itself (else it would be no screen)
    assert np.mean(verdict == UNSURE) < 0.5


def test_a_segment_through_a_wall_is_near_at_any_threshold():
    geom = shapely.box(0, 0, 10, 10).difference(shapely.box(4, 0, 5, 8))
    grid = geometry_boundary_index(geom).grid
    verdict = screen_segments(grid, np.array([[1.0, 2.0]]), np.array([[9.0, 2.0]]), [1e-6])
    assert verdict.tolist() == [NEAR]
    # along the free strip above the wall, 1 m from it and from the map's edge
    verdict = screen_segments(grid, np.array([[1.0, 9.0]]), np.array([[9.0, 9.0]]), [0.04])
    assert verdict.tolist() == [CLEAR]
