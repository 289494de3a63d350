"""A real browser on the Viser page: Debian's chromium, headless, driven by playwright.

Nothing is downloaded: the browser is /usr/bin/chromium (never `playwright install`) and every
request that is not to 127.0.0.1 is blocked (the test fails if the page tried one).
"""

import shutil
import time
from pathlib import Path
from urllib.parse import urlparse

import cv2
import numpy as np
import pytest

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.viser_sink import ViserSink

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.is_file() or shutil.which(str(CHROMIUM)) is None,
        reason="needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)",
    ),
]
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="needs the playwright Python package (pip install playwright)"
)


def wait_until(condition, timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step_s)
    return condition()


@pytest.fixture(scope="module")
def sink(tmp_path_factory):
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    frame = Pipeline(ViewerOptions(method="sgbm")).run(crop_sample(sample, 160, 480), "kitti2015")
    assert len(frame.cloud) < 200_000  # first render in SwiftShader grows with the point count
    s = ViserSink(port=0, ply_path=lambda f: tmp_path_factory.mktemp("ply") / "cloud.ply", point_size=0.05)
    s.show(frame)
    yield s
    s.stop()


def test_page_renders_and_controls_reach_python(sink):
    outside = []

    def route(r):
        if urlparse(r.request.url).hostname in ("127.0.0.1", "localhost"):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.route("**/*", route)
            page.goto(sink.url)
            page.wait_for_selector("canvas", timeout=60_000)
            assert wait_until(lambda: len(sink.server.get_clients()) > 0, 30)
            time.sleep(4)  # first frame of the cloud

            png = page.locator("canvas").first.screenshot()
            image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
            assert image.std() > 10, "the canvas is blank"
            assert len(np.unique(image.reshape(-1, 3) // 16, axis=0)) > 20

            # Keyboard on the point-size slider: the browser's change reaches the Python callback.
            before = sink.state.point_size
            slider = page.locator('[role="slider"][aria-valuemax="0.3"]')  # point size (0.005 .. 0.3)
            slider.focus()
            page.keyboard.press("ArrowRight")
            assert wait_until(lambda: sink.state.point_size != before, 10)
            assert sink.state.point_size == pytest.approx(before + 0.005)
            sink.apply()
            assert sink.cloud_handle.point_size == pytest.approx(sink.state.point_size)

            page.get_by_role("button", name="save PLY").click()
            assert wait_until(lambda: "save" in sink.state.dirty, 10)
            sink.apply()
            assert sink.last_saved.stat().st_size > 1000
        finally:
            browser.close()
    assert outside == []
