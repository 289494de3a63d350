"""The comparison of two methods in Rerun (read back from the .rrd) and in Viser (the sink's state)."""

import time
from dataclasses import replace

import cv2
import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from mscv_viz.comparison import pixel_errors, who_is_right
from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.diagnostics.frame_comparison import compare_frames
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.comparison_views import (
    C,
    ComparisonRerunSink,
    ComparisonViserSink,
    comparison_blueprint,
    difference_colours,
    method_names,
)
from mscv_viz.sinks.entities import ENTITIES as E
from tests.sinks.chromium import ARGS, CHROMIUM, needs_chromium
from tests.sinks.test_rerun_sink import data_columns


@pytest.fixture(scope="module")
def sample():
    return crop_sample(open_dataset("kitti2015", SAMPLE_ROOT)[0], 64, 256)


@pytest.fixture(scope="module")
def frames(sample):
    a = Pipeline(ViewerOptions(weights="untrained", num_pixels=2)).run(sample, "kitti2015")
    pixels = tuple((p.x, p.y) for p in a.curves)
    b = Pipeline(ViewerOptions(method="sgbm", pixels=pixels)).run(sample, "kitti2015")
    return a, b


@pytest.fixture(scope="module")
def comparison(frames, sample):
    return compare_frames(*frames, sample, "untrained", "sgbm")


@pytest.fixture(scope="module")
def rrd(comparison, tmp_path_factory):
    path = tmp_path_factory.mktemp("compare") / "compare.rrd"
    sink = ComparisonRerunSink(path, labels=("untrained", "sgbm"), recording_id="test")
    sink.log_comparison(0, comparison)
    assert sink.finish_file() == path
    return path


def test_method_names_are_entity_path_parts_and_distinct():
    assert method_names("mscvnet", "checkpoints/real-mix/last.pt") == ("mscvnet", "checkpoints-real-mix-last-pt")
    assert method_names("a.pt", "a-pt") == ("A-a-pt", "B-a-pt")


def test_both_methods_and_the_comparison_come_back(rrd, frames):
    paths = {str(p).strip("/") for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    for name in ("untrained", "sgbm"):
        stages = [E.prediction, E.error_map, E.cloud_prediction, E.left, E.metrics_table, f"{E.curves(1)}/about"]
        assert {C.method(name, p) for p in stages} <= paths
    assert C.method("untrained", E.wta("census")) in paths and C.method("sgbm", E.wta("sgm_s2")) in paths
    assert {C.difference, C.error_difference, C.who, C.who_classes, C.metrics, C.scores} <= paths
    assert not {E.prediction, E.left} & paths  # nothing at the root: every stage is under its method
    assert len(RrdReader(str(rrd)).blueprints()) == 1


def test_the_who_is_right_map_is_that_of_the_two_predictions(rrd, frames, sample):
    cols = data_columns(rrd)
    seg = cols[("/" + C.who_classes, "SegmentationImage:buffer")][0].as_py()[0]
    logged = np.asarray(seg, np.uint8).reshape(sample.shape)
    has_gt, wrong_a = pixel_errors("kitti2015", frames[0].prediction, sample)
    _, wrong_b = pixel_errors("kitti2015", frames[1].prediction, sample)
    np.testing.assert_array_equal(logged, who_is_right(has_gt, wrong_a, wrong_b))
    assert len(np.unique(logged)) >= 3  # a real mixture, not one class


def test_difference_maps_metrics_and_curves_come_back(rrd, comparison, frames):
    cols = data_columns(rrd)
    rgb = comparison.difference_rgb()
    img = cols[("/" + C.difference, "Image:buffer")][0].as_py()[0]
    np.testing.assert_array_equal(np.asarray(img, np.uint8).reshape(rgb.shape), rgb)
    text = cols[("/" + C.metrics, "TextDocument:text")][0].as_py()[0]
    a, b = frames[0].metrics["d1_all"], frames[1].metrics["d1_all"]
    assert f"| d1_all | {a:.3f} | {b:.3f} | {b - a:+.3f} |" in text and "Who is right" in text
    scores = cols[("/" + C.scores, "b_minus_a_d1_all")][0].as_py()
    assert scores == pytest.approx([b - a], abs=1e-4)
    for name in ("untrained", "sgbm"):  # the cost curves of both at A's pixels
        about = cols[("/" + C.method(name, f"{E.curves(0)}/about"), "TextDocument:text")][0].as_py()[0]
        assert frames[0].curves[0].label in about


def test_blueprint_tabs(comparison, frames, sample):
    tabs = comparison_blueprint(comparison, ("untrained", "sgbm"), dataset=True).root_container
    assert isinstance(tabs, rrb.Tabs)
    names = ["Compare", "3D", "Causes", "Cost curves", "Pairs", "A (untrained)", "B (sgbm)"]
    assert [t.name for t in tabs.contents] == names
    both_networks = compare_frames(frames[0], frames[0], sample, "x", "y")
    names = [t.name for t in comparison_blueprint(both_networks, ("x", "y")).root_container.contents]
    assert names[:4] == ["Compare", "3D", "Causes", "Winner-take-all"]


def test_the_causes_b_removed_and_added(frames, sample):
    from mscv_viz.diagnostics.frame_comparison import UNKNOWN_CAUSE
    from mscv_viz.diagnostics.why_wrong import CAUSES, NOT_WRONG, WhyWrong

    a, b = frames
    H, W = sample.shape
    _, wrong_a = pixel_errors("kitti2015", a.prediction, sample)
    _, wrong_b = pixel_errors("kitti2015", b.prediction, sample)
    fixed, broke = wrong_a & ~wrong_b, wrong_b & ~wrong_a
    assert fixed.any() and broke.any()
    causes = np.full((H, W), NOT_WRONG, np.int8)
    causes[wrong_a] = 2  # every error of A has cause 2 ...
    causes[wrong_a & (np.arange(W) < W // 2)] = 4  # ... but those in the left half cause 4
    why = WhyWrong(causes, np.zeros((H, W), bool), np.zeros((H, W), bool))
    c = compare_frames(replace(a, why=why), b, sample, "A", "B")
    left = np.arange(W)[None, :] < W // 2
    rows = {cause: (r, n) for cause, r, n in c.cause_changes()}
    assert rows[CAUSES[4]][0] == int((fixed & left).sum()) and rows[CAUSES[2]][0] == int((fixed & ~left).sum())
    assert rows[UNKNOWN_CAUSE_NAME := "unknown (no stages)"] == (0, int(broke.sum()))  # SGBM has no causes
    assert (c.added == UNKNOWN_CAUSE).sum() == broke.sum() and UNKNOWN_CAUSE_NAME in c.metrics_markdown()
    assert "removed by B" in c.metrics_markdown()
    rgb = c.cause_changes_rgb("added")
    assert (rgb[broke] == 255).all() and rgb.shape == (H, W, 3)
    # Swapped: B's errors that A (now SGBM) did not make are in B's causes; A's fixed ones unknown.
    swapped = compare_frames(b, replace(a, why=why), sample, "sgbm", "mscvnet")
    rows = {cause: (r, n) for cause, r, n in swapped.cause_changes()}
    assert rows[CAUSES[4]][1] == int((fixed & left).sum()) and rows["unknown (no stages)"][0] == int(broke.sum())
    bare = replace(a, why=None)
    assert compare_frames(bare, b, sample).removed is None  # neither has causes: no table
    assert "removed by B" not in compare_frames(bare, b, sample).metrics_markdown()


def test_the_method_switch_changes_the_drawn_cloud(comparison, frames):
    a, b = frames
    sink = ComparisonViserSink(port=0, labels=("untrained", "sgbm"))
    try:
        sink.show_comparison(comparison, 0)
        keep = a.cloud.depth <= a.max_depth_m
        np.testing.assert_array_equal(sink.cloud_handle.points, a.cloud.xyz[keep])
        assert "d1_all" in sink.gui_compare.content and "A: untrained" in sink.gui_status.content
        assert "removed by B" in sink.gui_causes.content and "removed by B" not in sink.gui_compare.content
        sink.gui_method.value = "B: sgbm"  # the callback only records the choice
        np.testing.assert_array_equal(sink.cloud_handle.points, a.cloud.xyz[keep])
        assert sink.apply()
        keep = b.cloud.depth <= sink.state.max_depth
        np.testing.assert_array_equal(sink.cloud_handle.points, b.cloud.xyz[keep])
        assert "B: sgbm" in sink.gui_status.content

        assert "difference" in sink.gui_color.options
        sink.gui_color.value = "difference"
        assert sink.apply()
        rgb, key, label = difference_colours(comparison, b)
        np.testing.assert_array_equal(sink.cloud_handle.colors, b.cloud.colored_by(rgb)[keep])
        assert sink.gui_difference_key.visible and sink.gui_difference_key.label == label
        assert "|e_B| - |e_A|" in label
        assert sink.gui_legend_image.label == label  # the scene's own key says so too, not "image colours"
        from mscv_viz.diagnostics.colors import KEY_HEIGHT_PX, KEY_WIDTH_PX

        assert key.shape[:2] == (KEY_HEIGHT_PX, KEY_WIDTH_PX)  # the key at its own size, not the image's width
        sink.gui_method.value = "A: untrained"  # the colouring stays: A's cloud in the same difference colours
        assert sink.apply()
        keep = a.cloud.depth <= sink.state.max_depth
        np.testing.assert_array_equal(sink.cloud_handle.colors, a.cloud.colored_by(rgb)[keep])
    finally:
        sink.stop()


def test_without_ground_truth_the_difference_is_of_disparities(frames, sample):
    bare = replace(sample, disparity=None, disparity_noc=None)
    a, b = (replace(f, ground_truth=None) for f in frames)
    c = compare_frames(a, b, bare, "untrained", "sgbm")
    rgb, _, label = difference_colours(c, b)
    np.testing.assert_array_equal(rgb, c.difference_rgb()[: sample.shape[0]])
    assert label.startswith("B - A disparity")


@pytest.mark.browser
@needs_chromium
def test_in_a_browser_the_method_switch_redraws_the_cloud(comparison, frames):
    """The dropdown picked in headless Chromium reaches Python, and the canvas shows B's cloud."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright Python package")
    sink = ComparisonViserSink(port=0, labels=("untrained", "sgbm"), point_size=0.05)
    sink.show_comparison(comparison, 0)

    def canvas(page) -> np.ndarray:
        png = page.locator("canvas").first.screenshot()
        return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.float32)

    def wait_until(condition, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.1)
        return condition()

    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.route("**/*", lambda r: r.continue_() if "127.0.0.1" in r.request.url else r.abort())
                page.goto(sink.url)
                page.wait_for_selector("canvas", timeout=60_000)
                assert wait_until(lambda: len(sink.server.get_clients()) > 0, 30)
                time.sleep(4)  # first frame of the cloud
                before = canvas(page)
                assert before.std() > 10, "the canvas is blank"
                page.get_by_role("combobox", name="method").click()
                page.get_by_role("option", name="B: sgbm").click()
                assert wait_until(lambda: "method" in sink.state.dirty, 10)
                assert sink.apply()
                b = frames[1]
                np.testing.assert_array_equal(
                    sink.cloud_handle.points, b.cloud.xyz[b.cloud.depth <= sink.state.max_depth]
                )
                time.sleep(3)
                assert np.abs(canvas(page) - before).mean() > 1.0, "the canvas still shows A's cloud"
            finally:
                browser.close()
    finally:
        sink.stop()


def test_the_causes_maps_carry_their_key_and_the_3d_tab_starts_off_the_camera(rrd, comparison):
    """The Causes tab pointed to a Why wrong tab a compare recording does not have: its maps have
    their own key now. The 3D views start above and behind each camera, as a pair's own 3D tab."""
    paths = {str(p).strip("/") for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    assert {E.key(C.why_removed), E.key(C.why_added)} <= paths
    blueprint = comparison_blueprint(comparison, ("untrained", "sgbm"))
    causes = next(t for t in blueprint.root_container.contents if t.name == "Causes")
    assert "Why wrong tab" not in str([v.name for v in causes.contents[0].contents])
    world = next(t for t in blueprint.root_container.contents if t.name == "3D")
    for view in world.contents:
        eye = view.properties["EyeControls3D"]
        x, y, z = eye.position.as_arrow_array().to_pylist()[0]
        assert y < 0 and z < 0 and x != 0
