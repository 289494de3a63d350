"""A real browser on the Viser page: Debian's chromium, headless, driven by playwright.

Nothing is downloaded: the browser is /usr/bin/chromium (never `playwright install`) and every
request that is not to 127.0.0.1 is blocked (the test fails if the page tried one).
"""

import os
import time
from dataclasses import replace
from pathlib import Path
from urllib.parse import urlparse

import cv2
import numpy as np
import pytest

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.diagnostics.mask import mask_debug
from mscv_viz.diagnostics.pointcloud import disparity_to_points
from mscv_viz.metrics.interpolation import fill_prediction
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.viser_sink import ViserSessions, ViserSink
from tests.sinks.chromium import ARGS, CHROMIUM, needs_chromium

pytestmark = [
    pytest.mark.browser,
    needs_chromium,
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


SHOTS = os.environ.get("MSCV_SCREENSHOTS")  # a folder: keep the screenshots there to look at


def shot(page, name: str, locator=None) -> np.ndarray:
    # A clip of the page, not an element screenshot: those wait for the WebGL canvas to be "stable".
    png = page.screenshot(clip=locator.bounding_box()) if locator is not None else page.screenshot()
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        (Path(SHOTS) / f"viser-{name}.png").write_bytes(png)
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


@pytest.fixture(scope="module")
def frame():
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    frame = Pipeline(ViewerOptions(method="sgbm")).run(crop_sample(sample, 160, 480), "kitti2015")
    # KITTI's sparse truth marks few pixels in a crop: the filled SGBM disparity as a dense truth
    # gives the mask debugger something to draw.
    gt = fill_prediction(frame.prediction)
    frame = replace(frame, ground_truth=gt, mask_debug=mask_debug(frame.prediction, gt, 1.0, 0.5))
    frame.cloud_ground_truth = disparity_to_points(gt, frame.calib, frame.left, frame.max_depth_m)
    assert len(frame.cloud) < 200_000  # first render in SwiftShader grows with the point count
    return frame


@pytest.fixture(scope="module")
def sink(frame, tmp_path_factory):
    s = ViserSink(port=0, ply_path=lambda f: tmp_path_factory.mktemp("ply") / "cloud.ply", point_size=0.05)
    s.show(frame)
    yield s
    s.stop()


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ between two screenshots."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 24).mean())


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
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.route("**/*", route)
            page.goto(sink.url)
            page.wait_for_selector("canvas", timeout=60_000)
            assert wait_until(lambda: len(sink.server.get_clients()) > 0, 30)
            time.sleep(4)  # first frame of the cloud
            canvas = page.locator("canvas[data-engine]")  # three.js draws the scene there

            image = shot(page, "0-scene", canvas)
            assert image.std() > 10, "the canvas is blank"
            assert len(np.unique(image.reshape(-1, 3) // 16, axis=0)) > 20
            shot(page, "0-page")

            # The ground-truth toggle draws the tinted truth over the prediction.
            gt_box = page.locator(f'[id="{sink.gui_gt._impl.uuid}"]')  # viser names a checkbox by its uuid
            gt_box.evaluate("e => e.click()")  # no actionability waits: a busy 2-core machine never looks "stable"
            assert wait_until(lambda: sink.state.show_ground_truth, 10)
            sink.apply()
            time.sleep(2)
            with_gt = shot(page, "1-ground-truth", canvas)
            assert changed(image, with_gt) > 0.01, "the ground-truth toggle changed nothing on the canvas"

            # Keyboard on the point-size slider: the browser's change reaches the Python callback,
            # and the key moves the slider only, not the 3-D camera (viser's client would).
            before = sink.state.point_size
            client = next(iter(sink.server.get_clients().values()))
            camera = np.array(client.camera.position)
            slider = page.locator('[role="slider"]').nth(_slider_index(page, "point size"))
            slider.focus()
            for key in ("ArrowRight", "ArrowUp", "ArrowLeft", "ArrowRight"):
                page.keyboard.press(key)
            assert wait_until(lambda: sink.state.point_size != before, 10)
            sink.apply()
            assert sink.cloud_handle.point_size == pytest.approx(sink.state.point_size)
            time.sleep(1)
            np.testing.assert_allclose(client.camera.position, camera, atol=1e-6)
            page.evaluate("document.activeElement.blur()")  # ... while elsewhere they still move it
            page.keyboard.down("ArrowUp")
            time.sleep(0.5)
            page.keyboard.up("ArrowUp")
            assert wait_until(lambda: np.abs(np.array(client.camera.position) - camera).max() > 1e-4, 5)

            # The mask debugger: a larger eps marks fewer pixels, and the panel's image shows it.
            eps = page.locator('[role="slider"]').nth(_slider_index(page, "eps (px)"))
            eps.evaluate("e => e.scrollIntoView()")
            time.sleep(1)
            before_mask = shot(page, "2-mask")
            eps.focus()
            for _ in range(8):
                page.keyboard.press("ArrowRight")
            assert wait_until(lambda: sink.state.mask_eps == 3.0, 10)  # all eight steps of 0.25 arrived
            sink.apply()
            time.sleep(1)
            after_mask = shot(page, "3-mask-eps")
            assert sink.mask_debug.eps == sink.state.mask_eps
            gui = slice(int(0.72 * before_mask.shape[1]), None)  # the GUI panel
            assert changed(before_mask[:, gui], after_mask[:, gui]) > 0.002, "eps changed nothing in the GUI panel"

            # A click on the cloud picks that pixel: its curves replace the default ones. The camera
            # goes back to its first view (the arrow key on the scene moved it), aimed at the cloud's middle.
            cam = sink.server.initial_camera
            for client in sink.server.get_clients().values():
                client.camera.position, client.camera.look_at = cam.position, cam.look_at
            time.sleep(2)
            summary = sink.gui_curve_summary.content
            box = canvas.bounding_box()
            page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
            assert wait_until(lambda: sink.state.pick_ray is not None, 10)
            sink.apply()
            assert sink.shown_curves.kind == "clicked" and sink.gui_curve_summary.content != summary
            time.sleep(1)
            shot(page, "4-picked")

            with page.expect_download(timeout=30_000) as download:  # the browser saves it, not only the server
                page.get_by_role("button", name="save PLY").click()
                assert wait_until(lambda: "save" in sink.state.dirty, 10)
                sink.apply()
            assert sink.last_saved.stat().st_size > 1000
            assert download.value.suggested_filename == sink.last_saved.name
            assert Path(download.value.path()).read_bytes() == sink.last_saved.read_bytes()
        finally:
            browser.close()
    assert outside == []


def _slider_index(page, label: str) -> int:
    """Index among the page's sliders of the one whose GUI row is labelled `label`."""
    labels = page.evaluate(
        """() => [...document.querySelectorAll('[role="slider"]')].map(s => {
            let e = s; for (let i = 0; i < 8 && e; i++) { e = e.parentElement;
              const t = e && e.querySelector('label'); if (t) return t.textContent.trim(); }
            return ''; })"""
    )
    return labels.index(label)


def test_two_tabs_each_have_their_own_view(frame):
    """Two people on one server: the second tab starts where the first did, and changing eps in
    it leaves the first tab's eps, mask and GUI as they were."""
    sessions = ViserSessions(port=0, point_size=0.05)
    sessions.show(frame)
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            try:
                pages = []
                for n in (1, 2):
                    page = browser.new_page(viewport={"width": 1400, "height": 1000})
                    page.route("**/*", lambda r: r.continue_() if "127.0.0.1" in r.request.url else r.abort())
                    page.goto(sessions.url)
                    page.wait_for_selector("canvas", timeout=60_000)
                    assert wait_until(lambda n=n: len(sessions.views) == n, 30)
                    pages.append(page)
                sessions.apply()  # the new tabs are shown the frame
                first, second = sessions.views.values()
                assert first.frame is frame and second.frame is frame and first.gui_eps is not second.gui_eps
                time.sleep(3)
                eps = pages[1].locator('[role="slider"]').nth(_slider_index(pages[1], "eps (px)"))
                eps.evaluate("e => e.scrollIntoView()")
                eps.focus()
                for _ in range(4):
                    pages[1].keyboard.press("ArrowRight")
                assert wait_until(lambda: second.state.mask_eps == 2.0, 10)  # four steps of 0.25
                sessions.apply()
                assert second.mask_debug.eps == second.state.mask_eps > 1.0
                assert first.state.mask_eps == 1.0 and first.gui_eps.value == 1.0  # the first tab is untouched
                assert first.mask_debug.eps == 1.0
                pages[0].close()
                assert wait_until(lambda: len(sessions.views) == 1, 10)  # a closed tab's view goes
            finally:
                browser.close()
    finally:
        sessions.stop()
