"""The viewer in a real browser: Debian's chromium driven by playwright against a live uvicorn.

The service runs in a subprocess on a free loopback port with a fresh data directory and the
bundled example warehouse; the test clicks a start and a goal (dragging the goal to give it a
heading) and checks that the chosen path is drawn as an SVG path through many points.
Skips cleanly when chromium or playwright is absent.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--headless",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
REPO = Path(__file__).resolve().parents[2]
ROOM_GEOJSON = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "properties": {"role": "boundary", "name": "room"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[0, 0], [12, 0], [12, 8], [0, 8], [0, 0]]],
            },
        },
        {
            "type": "Feature",
            "properties": {"role": "obstacle"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[5, 3], [7, 3], [7, 5], [5, 5], [5, 3]]],
            },
        },
    ],
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed (apt-get install chromium)")
    pytest.importorskip("playwright.sync_api")
    port = _free_port()
    data = tmp_path_factory.mktemp("viewer-data")
    env = {
        **os.environ,
        "OMNIPLAN_DATA_DIR": str(data),
        "OMNIPLAN_LOAD_EXAMPLE": "true",
        "OMNIPLAN_WORKERS": "1",
        "OMNIPLAN_API_KEY": "",
    }
    log = (data / "server.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "api.app:create_app"]
        + ["--host", "127.0.0.1", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"uvicorn exited: {(data / 'server.log').read_text()[-2000:]}")
            try:
                if httpx.get(f"{base}/livez", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("uvicorn did not answer /livez within 60 s")
            time.sleep(0.2)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _start_goal(base: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """Two points well inside the example's territory, far apart (m, map frame)."""
    maps = httpx.get(f"{base}/v1/maps", timeout=10).json()["items"]
    territory = httpx.get(f"{base}/v1/maps/{maps[0]['id']}/territory", timeout=120).json()
    geoms = [
        shape(f["geometry"])
        for f in territory["features"]
        if f["properties"]["role"] == "territory"
    ]
    parts = shapely.get_parts(shapely.union_all(geoms))
    region = max(parts, key=lambda p: p.area).buffer(-0.3)
    x0, y0, x1, y1 = region.bounds
    gx, gy = np.meshgrid(np.linspace(x0, x1, 40), np.linspace(y0, y1, 40))
    pts = np.c_[gx.ravel(), gy.ravel()]
    inside = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
    assert len(inside) >= 2, "the example territory is too small to click in"
    a = inside[np.argmin(inside[:, 0] + inside[:, 1])]
    b = inside[np.argmax(np.hypot(*(inside - a).T))]
    return (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))


def _screen(page, x: float, y: float) -> tuple[float, float]:
    return tuple(
        page.evaluate(
            """([x, y]) => {
                const m = document.getElementById('world').getScreenCTM();
                return [m.a * x + m.c * y + m.e, m.b * x + m.d * y + m.f];
            }""",
            [x, y],
        )
    )


def test_plan_by_clicking_draws_the_path(server, tmp_path):
    from playwright.sync_api import sync_playwright

    start, goal = _start_goal(server)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server + "/")
            page.wait_for_selector("body[data-map-ready]", timeout=120_000)
            assert page.locator("#layer-territory path.territory").count() >= 1
            assert page.locator("#layer-skeleton path").count() >= 1
            assert page.locator("#layer-map path.boundary").count() == 1

            sx, sy = _screen(page, *start)
            page.mouse.click(sx, sy)
            assert page.locator("#layer-poses [data-pose=start]").count() == 1
            # The goal is dragged eastwards by 60 px: its heading becomes yaw ≈ 0 (map x axis)
            # while the drag itself is exercised.
            gx, gy = _screen(page, *goal)
            page.mouse.move(gx, gy)
            page.mouse.down()
            page.mouse.move(gx + 30, gy, steps=3)
            page.mouse.move(gx + 60, gy, steps=3)
            page.mouse.up()

            page.wait_for_selector("body[data-plan-status]", timeout=120_000)
            assert page.locator("body").get_attribute("data-plan-status") == "ok", page.locator(
                "#status"
            ).inner_text()
            path = page.locator("#chosen-path")
            n_points = int(path.get_attribute("data-points"))
            d = path.get_attribute("d")
            assert n_points >= 20
            assert d.count("L") == n_points - 1
            assert page.locator("#path-speed path").count() == n_points - 1
            assert page.locator("#plot-speed path.series").count() == 1
            assert "ok" in page.locator("#status").inner_text()
            assert page.locator("#layer-candidates path.candidate").count() >= 1
            # A path bent for time is drawn with the skeleton route it came from.
            bent = path.get_attribute("data-geometry") == "time"
            assert page.locator("#skeleton-route").count() == int(bent)
            assert page.locator("#fz-min").count() == 1
            # The F_z(t) plot follows from the /forces export.
            page.wait_for_selector("body[data-forces-drawn]", timeout=30_000)
            assert page.locator("#plot-fz path.series").count() == 1
            assert page.locator("#plot-fz line.limit").count() == 1
            # The drawn path starts at the clicked start (within a few pixels).
            first = d[1:].split("L")[0].split(",")
            px, py = _screen(page, float(first[0]), float(first[1]))
            assert abs(px - sx) < 25 and abs(py - sy) < 25
            page.screenshot(path=str(tmp_path / "viewer.png"), full_page=True)
            # Every export link of the plan answers.
            for href in page.locator("#exports a").evaluate_all("as => as.map(a => a.href)"):
                assert httpx.get(href, timeout=30).status_code == 200, href
            shot = os.environ.get("OMNIPLAN_VIEWER_SCREENSHOT")
            if shot:
                page.screenshot(path=shot, full_page=True)

            # Upload a small map of our own through the file input: it becomes the chosen map.
            upload = tmp_path / "room.geojson"
            upload.write_text(json.dumps(ROOM_GEOJSON))
            before = page.locator("body").get_attribute("data-map-ready")
            page.set_input_files("#map-upload", str(upload))
            page.wait_for_function(
                "b => document.body.dataset.mapReady && document.body.dataset.mapReady !== b",
                arg=before,
                timeout=120_000,
            )
            assert page.locator("#map-select option").count() == 2
            assert page.locator("#layer-obstacles path.obstacle").count() == 1
            assert page.locator("#layer-territory path.territory").count() >= 1
            assert page.locator("#chosen-path").count() == 0
            assert errors == []
        finally:
            browser.close()


def test_viewer_picks_a_stored_vehicle_and_draws_site_rules(server, tmp_path):
    from playwright.sync_api import sync_playwright

    from tests.site_rules_map import GOAL, START, TINY, aisle_map

    map_id = httpx.post(f"{server}/v1/maps", json=aisle_map(), timeout=30).json()["id"]
    vehicle = httpx.post(f"{server}/v1/vehicles", json=TINY, timeout=30).json()["id"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server + "/")
            page.wait_for_selector("body[data-map-ready]", timeout=120_000)
            page.wait_for_selector(f"#vehicle-select option[value='{vehicle}']", state="attached")
            page.select_option("#map-select", map_id)
            page.wait_for_selector(f"body[data-map-ready='{map_id}']", timeout=120_000)
            assert page.locator("#layer-obstacles path[data-role=keepout]").count() == 1
            zone = page.locator("#layer-obstacles path[data-role=speed_limit]")
            assert zone.count() == 1 and "0.3 m/s" in zone.locator("title").text_content()
            # The seed vehicle has no territory in 1 m aisles; the stored small one has.
            assert page.locator("#layer-territory path.territory").count() == 0
            page.select_option("#vehicle-select", vehicle)
            page.wait_for_selector("#layer-territory path.territory", timeout=120_000)
            for pose in (START, GOAL):
                x, y = _screen(page, pose[0], pose[1])
                page.mouse.click(x, y)
            page.wait_for_selector("body[data-plan-status]", timeout=120_000)
            assert page.locator("body").get_attribute("data-plan-status") == "ok", page.locator(
                "#status"
            ).inner_text()
            page.screenshot(path=str(tmp_path / "viewer-vehicle.png"), full_page=True)
            assert not errors, errors
        finally:
            browser.close()
