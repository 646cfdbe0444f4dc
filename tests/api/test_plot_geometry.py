"""api.exports.plot (the CLI plot) draws the skeleton route a bent path came from, only then."""

from __future__ import annotations

import numpy as np
import pytest

from api.exports.plot import plot_result
from planner import PlanOptions
from planner.maps import map_from_dict
from planner.pipeline import plan_prepared, prepare_map
from tests.loop_room import LOOP_GOAL, LOOP_ROOM, LOOP_START


@pytest.fixture(scope="module")
def prepared():
    return prepare_map(map_from_dict(LOOP_ROOM))


def _drawn_lines(monkeypatch, tmp_path, result, prepared) -> dict:
    import matplotlib.figure

    figures = []
    real = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kwargs):
        figures.append(fig)
        return real(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    plot_result(tmp_path / "plan.png", result, prepared)
    assert (tmp_path / "plan.png").read_bytes()[:4] == b"\x89PNG"
    return {line.get_label(): line for line in figures[0].axes[0].get_lines()}


def test_bent_plan_plot_shows_its_skeleton_route(monkeypatch, tmp_path, prepared):
    res = plan_prepared(prepared, LOOP_START, LOOP_GOAL, PlanOptions(k=1))
    assert res.geometry == "time"
    lines = _drawn_lines(monkeypatch, tmp_path, res, prepared)
    xy = np.asarray(lines["skeleton route"].get_xydata())
    # the drawn line is the skeleton spline, from the start to the goal
    np.testing.assert_allclose(xy[0], LOOP_START[:2], atol=1e-6)
    np.testing.assert_allclose(xy[-1], LOOP_GOAL[:2], atol=1e-6)
    np.testing.assert_allclose(xy, res.skeleton_spline.sample(0.1))


def test_centre_line_plan_plot_has_no_second_route(monkeypatch, tmp_path, prepared):
    res = plan_prepared(prepared, LOOP_START, LOOP_GOAL, PlanOptions(k=1, geometry="clearance"))
    assert "skeleton route" not in _drawn_lines(monkeypatch, tmp_path, res, prepared)
