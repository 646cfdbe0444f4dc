"""The viewer on real maps, in Debian's chromium (playwright) against a live uvicorn: a ROS map
(yaml + pgm) and a Moving AI map (with its cell size) uploaded through the page, zoom about the
cursor, pan, axes in metres, the cursor's map coordinates, a start in the E-zone flagged at once
with the nearest valid point, a plan drawn (checked in the screenshot's pixels), and a layout that
does not scroll sideways at 800 px.

Truth: the map's own geometry (the ROS origin and resolution give where things are), the service's
territory (shapely) for the E-zone and the nearest valid point, and the page's own transform.
"""

from __future__ import annotations

import io
import math
import os
import re
from pathlib import Path

import httpx
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from tests.api.server import Server
from tests.api.test_viewer import CHROMIUM, CHROMIUM_ARGS, _screen

pytestmark = pytest.mark.browser

RESOLUTION_M = 0.1
ORIGIN_M = (-2.0, -1.0)
WIDTH_PX, HEIGHT_PX = 240, 140  # a 24 m × 14 m hall
BLOCK_M = (6.0, 4.0, 14.0, 8.0)  # x0, y0, x1, y1 of the central block (map frame)
MOVINGAI = "type octile\nheight 10\nwidth 24\nmap\n" + "\n".join(
    ["@" * 24] + ["@" + "." * 22 + "@"] * 8 + ["@" * 24]
)


def _ros_map(tmp: Path) -> tuple[Path, Path]:
    """A map_server map: walls one pixel thick round the hall, a block in the middle."""
    img = np.full((HEIGHT_PX, WIDTH_PX), 254, dtype=np.uint8)
    img[[0, -1], :] = 0
    img[:, [0, -1]] = 0
    x0, y0, x1, y1 = BLOCK_M
    cols = slice(round((x0 - ORIGIN_M[0]) / RESOLUTION_M), round((x1 - ORIGIN_M[0]) / RESOLUTION_M))
    # image row 0 is the top (largest y)
    rows = slice(
        HEIGHT_PX - round((y1 - ORIGIN_M[1]) / RESOLUTION_M),
        HEIGHT_PX - round((y0 - ORIGIN_M[1]) / RESOLUTION_M),
    )
    img[rows, cols] = 0
    pgm = tmp / "hall.pgm"
    pgm.write_bytes(f"P5\n{WIDTH_PX} {HEIGHT_PX}\n255\n".encode() + img.tobytes())
    yaml = tmp / "hall.yaml"
    yaml.write_text(
        f"image: hall.pgm\nresolution: {RESOLUTION_M}\n"
        f"origin: [{ORIGIN_M[0]}, {ORIGIN_M[1]}, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
    )
    return yaml, pgm


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed (apt-get install chromium)")
    pytest.importorskip("playwright.sync_api")
    srv = Server(tmp_path_factory.mktemp("viewer-real"), workers=1, OMNIPLAN_LOAD_EXAMPLE="false")
    srv.start()
    try:
        yield srv.url
    finally:
        srv.kill()


def _cursor(page) -> tuple[float, float]:
    text = page.locator("#cursor-xy").inner_text()
    x, y = re.findall(r"-?\d+\.\d+", text)
    return float(x), float(y)


def _territory(base: str, map_id: str) -> shapely.Geometry:
    fc = httpx.get(f"{base}/v1/maps/{map_id}/territory", timeout=120).json()
    parts = [shape(f["geometry"]) for f in fc["features"] if f["properties"]["role"] == "territory"]
    return shapely.union_all(parts)


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def _near(rgb: np.ndarray, hex_: str, tol: int = 12) -> int:
    c = np.array([int(hex_[i : i + 2], 16) for i in (1, 3, 5)])
    return int(np.all(np.abs(rgb - c) <= tol, axis=-1).sum())


def test_ros_map_upload_zoom_ezone_flag_plan_and_narrow_layout(server, tmp_path):
    from playwright.sync_api import sync_playwright

    yaml, pgm = _ros_map(tmp_path)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            errors: list[str] = []
            plan_posts: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on(
                "request",
                lambda r: (
                    plan_posts.append(r.url)
                    if r.method == "POST" and r.url.endswith("/plans")
                    else None
                ),
            )
            page.goto(server + "/")
            page.set_input_files("#map-upload", [str(yaml), str(pgm)])
            page.wait_for_selector("body[data-map-ready]", timeout=180_000)
            map_id = page.locator("body").get_attribute("data-map-ready")
            info = httpx.get(f"{server}/v1/maps/{map_id}", timeout=30).json()
            assert info["source_format"].startswith("ros")
            assert info["bounds_m"] == pytest.approx([-2.0, -1.0, 22.0, 13.0], abs=0.11)
            assert page.locator("#layer-obstacles path.obstacle").count() >= 1

            # Axes: tick labels in metres spanning the hall.
            xs = [float(t) for t in page.locator("#map-axes text.tick-x").all_text_contents()]
            ys = [float(t) for t in page.locator("#map-axes text.tick-y").all_text_contents()]
            assert len(xs) >= 3 and len(ys) >= 2
            assert min(xs) <= 2.0 and max(xs) >= 18.0 and min(ys) <= 2.0 and max(ys) >= 10.0

            # The cursor's map coordinates, where the map puts them (ROS origin included).
            sx, sy = _screen(page, 3.0, 2.0)
            page.mouse.move(sx, sy)
            assert _cursor(page) == pytest.approx((3.0, 2.0), abs=0.05)

            # A start 0.3 m from the left wall is in the E-zone: flagged at once, no request.
            territory = _territory(server, map_id)
            bad = (-1.6, 6.0)
            assert not territory.contains(shapely.Point(bad))
            page.mouse.click(*_screen(page, *bad))
            page.wait_for_selector("body[data-flagged=start]", timeout=5_000)
            assert "E-zone" in page.locator("#status").inner_text()
            assert page.locator("#nearest-valid").count() == 1
            near = tuple(
                float(v)
                for v in page.locator("body").get_attribute("data-nearest-valid").split(",")
            )
            assert territory.buffer(1e-6).contains(shapely.Point(near))
            # it is the nearest point of the territory (up to the small step inwards)
            assert math.dist(bad, near) == pytest.approx(
                territory.distance(shapely.Point(bad)), abs=0.06
            )
            assert plan_posts == []

            # Plan between two valid points on either side of the block.
            inner = territory.buffer(-0.4)
            start, goal = (0.8, 2.0), (19.0, 10.0)
            assert inner.contains(shapely.Point(start)) and inner.contains(shapely.Point(goal))
            page.mouse.click(*_screen(page, *start))
            assert page.locator("body").get_attribute("data-flagged") is None
            page.mouse.click(*_screen(page, *goal))
            page.wait_for_selector("body[data-plan-status]", timeout=240_000)
            assert page.locator("body").get_attribute("data-plan-status") == "ok", page.locator(
                "#status"
            ).inner_text()
            assert len(plan_posts) == 1
            page.wait_for_selector("body[data-forces-drawn]", timeout=60_000)

            # The screenshot shows the drawn elements in their colours.
            rgb = _pixels(page.locator("#map-view").screenshot())
            if "OMNIPLAN_VIEWER_SCREENSHOT_DIR" in os.environ:
                page.screenshot(path=os.environ["OMNIPLAN_VIEWER_SCREENSHOT_DIR"] + "/viewer.png")
            assert _near(rgb, "#d7ecd0", tol=14) > 5000  # territory green over the white floor
            assert _near(rgb, "#8a8a8a", tol=8) > 500  # the block
            assert _near(rgb, "#111111", tol=20) > 200  # the path's outline
            assert _near(rgb, "#1f77b4", tol=20) > 20 and _near(rgb, "#d62728", tol=20) > 20
            viridis_mid = (rgb[..., 1] > 120) & (rgb[..., 0] < 120) & (rgb[..., 2] > 80)
            assert viridis_mid.sum() > 30  # the path coloured by speed

            # Zoom with the wheel about the cursor: the point under it stays under it.
            cx, cy = _screen(page, 10.0, 10.5)
            page.mouse.move(cx, cy)
            before_w = float(page.locator("body").get_attribute("data-view-width"))
            before_xy = _cursor(page)
            page.mouse.wheel(0, -600)
            page.wait_for_function(
                "w => parseFloat(document.body.dataset.viewWidth) < 0.6 * w", arg=before_w
            )
            page.mouse.move(cx + 1, cy)
            page.mouse.move(cx, cy)
            assert _cursor(page) == pytest.approx(before_xy, abs=0.05)
            zoomed = [float(t) for t in page.locator("#map-axes text.tick-x").all_text_contents()]
            assert max(zoomed) - min(zoomed) < max(xs) - min(xs)
            # Pan with Shift-drag: the map moves with the pointer.
            page.keyboard.down("Shift")
            page.mouse.down()
            page.mouse.move(cx + 120, cy, steps=4)
            page.mouse.up()
            page.keyboard.up("Shift")
            page.mouse.move(cx + 120, cy)
            assert _cursor(page) == pytest.approx(before_xy, abs=0.1)
            assert page.locator("body").get_attribute("data-plan-status") == "ok"
            page.click("#zoom-fit")
            assert float(page.locator("body").get_attribute("data-view-width")) == pytest.approx(
                before_w, rel=1e-3
            )

            # 800 px wide: nothing scrolls sideways, the candidates table stays in its panel.
            page.set_viewport_size({"width": 800, "height": 900})
            page.wait_for_timeout(200)
            assert page.evaluate("document.documentElement.scrollWidth") <= 800
            table = page.locator("#candidates-table").bounding_box()
            aside = page.locator("aside").bounding_box()
            assert page.locator("#candidates-table tr").count() >= 2
            assert table["x"] + table["width"] <= aside["x"] + aside["width"] + 1
            assert page.locator("#map-view").bounding_box()["width"] > 600
            shots = Path(os.environ.get("OMNIPLAN_VIEWER_SCREENSHOT_DIR", str(tmp_path)))
            page.screenshot(path=str(shots / "viewer-800.png"), full_page=True)
            assert errors == []
        finally:
            browser.close()


def test_moving_ai_upload_needs_and_uses_the_cell_size(server, tmp_path):
    from playwright.sync_api import sync_playwright

    grid = tmp_path / "hall.map"
    grid.write_text(MOVINGAI + "\n")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            posts: list[str] = []
            page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
            page.goto(server + "/")
            page.wait_for_function("document.getElementById('status').textContent.length > 0")
            page.set_input_files("#map-upload", str(grid))
            page.wait_for_function(
                "document.getElementById('status').textContent.includes('cell size')"
            )
            assert "error" in page.locator("#status").get_attribute("class")
            assert posts == []
            before = page.locator("body").get_attribute("data-map-ready")
            page.fill("#cell-size", "1.5")
            page.set_input_files("#map-upload", str(grid))
            page.wait_for_function(
                "b => document.body.dataset.mapReady && document.body.dataset.mapReady !== b",
                arg=before,
                timeout=180_000,
            )
            map_id = page.locator("body").get_attribute("data-map-ready")
            info = httpx.get(f"{server}/v1/maps/{map_id}", timeout=30).json()
            assert info["source_format"].startswith("movingai")
            # 24 × 10 cells of 1.5 m
            x0, y0, x1, y1 = info["bounds_m"]
            assert (x1 - x0, y1 - y0) == pytest.approx((36.0, 15.0), abs=1e-6)
        finally:
            browser.close()
