"""The one plan plotter: distinct light tints per layer, the legend off the goal, a rack-filled
map that stays light, and the HTTP plot drawing obstacles apart from the E-zone."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import shapely
from PIL import Image

from api.exports.plot import STYLE, MapLayers, plan_figure, plan_to_png
from tests.api.conftest import square_map
from tests.api.synthetic_plan import synthetic_plan


def _rgb(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def _tint_count(rgb: np.ndarray, role: str, tol: int = 3) -> int:
    hex_ = STYLE[role]["facecolor"].lstrip("#")
    colour = np.array([int(hex_[i : i + 2], 16) for i in (0, 2, 4)])
    return int(np.all(np.abs(rgb - colour) <= tol, axis=-1).sum())


def _mirrored_plan() -> dict:
    """The synthetic plan mirrored in x: it ends at the top left of the map, where a legend in
    the axes' upper-left corner (the old layout) sat."""
    plan = synthetic_plan()
    for p in plan["path"]:
        p["x"], p["yaw"] = -p["x"], math.pi - p["yaw"]
    plan.pop("nurbs", None), plan.pop("spline", None)
    return plan


def _layers(obstacle_fraction: float = 0.1) -> MapLayers:
    boundary = shapely.box(-9.0, -2.0, 1.0, 7.0)
    w = 10.0 * obstacle_fraction
    obstacles = shapely.box(-8.5, 5.5, -8.5 + w, 6.8)  # a rack in the corner
    territory = shapely.box(-8.0, -1.0, 0.5, 5.5)
    return MapLayers(
        territory=territory,
        ezone=boundary.difference(territory),
        obstacles=obstacles,
        boundary=boundary,
    )


def test_each_layer_has_its_own_tint():
    rgb = _rgb(plan_to_png(_mirrored_plan(), layers=_layers(), width_px=900, height_px=600))
    counts = {role: _tint_count(rgb, role) for role in ("territory", "ezone", "obstacle")}
    assert all(n > 300 for n in counts.values()), counts
    tints = {STYLE[r]["facecolor"] for r in counts}
    assert len(tints) == 3


def test_the_legend_does_not_cover_the_goal():
    plan = _mirrored_plan()
    fig = plan_figure(plan, layers=_layers(), width_px=900, height_px=600)
    fig.canvas.draw()
    ax = fig.axes[0]
    goal = plan["path"][-1]
    gx, gy = ax.transData.transform((goal["x"], goal["y"]))
    legend = ax.get_legend().get_window_extent()
    assert not legend.contains(gx, gy)
    # and in the image, the goal's pixel is the goal marker's red
    rgb = _rgb(plan_to_png(plan, layers=_layers(), width_px=900, height_px=600))
    row, col = int(round(rgb.shape[0] - gy)), int(round(gx))
    patch = rgb[row - 2 : row + 3, col - 2 : col + 3].reshape(-1, 3)
    red = (patch[:, 0] > 180) & (patch[:, 1] < 90) & (patch[:, 2] < 90)
    assert red.any(), patch


def test_a_map_full_of_racks_stays_light():
    # Two thirds of the hall are racks (a Moving AI warehouse is mostly obstacle cells).
    hall = shapely.box(-9.0, -2.0, 1.0, 7.0)
    racks = shapely.union_all(
        [shapely.box(-9.0 + 1.2 * i, -2.0, -9.0 + 1.2 * i + 0.8, 7.0) for i in range(8)]
    )
    layers = MapLayers(
        territory=shapely.box(-8.0, -1.0, 0.5, 0.8),
        ezone=hall.difference(shapely.box(-8.0, -1.0, 0.5, 0.8)),
        obstacles=racks,
        boundary=hall,
    )
    rgb = _rgb(plan_to_png(_mirrored_plan(), layers=layers, width_px=900, height_px=600))
    luminance = rgb @ np.array([0.299, 0.587, 0.114])
    assert _tint_count(rgb, "obstacle") > 5000
    assert (luminance < 90).mean() < 0.03  # text, axes, the path: not the map


@pytest.fixture(scope="module")
def http_plot(tmp_path_factory) -> np.ndarray:
    from tests.api.conftest import make_client

    with make_client(tmp_path_factory.mktemp("plot")) as client:
        map_id = client.post("/v1/maps", json=square_map()).json()["id"]
        query = {"start": {"x": 3, "y": 3, "yaw": 0}, "goal": {"x": 17, "y": 17, "yaw": 0}}
        plan = client.post(f"/v1/maps/{map_id}/plans", json={**query, "options": {"k": 1}})
        assert plan.status_code == 200 and plan.json()["status"] == "ok", plan.text
        r = client.get(f"/v1/plans/{plan.json()['id']}/plot.png?width_px=900&height_px=600")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        return _rgb(r.content)


def test_http_plot_draws_obstacles_apart_from_the_e_zone(http_plot):
    # The pillar (2 m × 2 m) is an obstacle, in the obstacle tint; the band along the walls and
    # round the pillar is E-zone, in its own.
    assert _tint_count(http_plot, "obstacle") > 200
    assert _tint_count(http_plot, "ezone") > 200
    assert _tint_count(http_plot, "territory") > 2000
