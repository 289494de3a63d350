"""The Viser scene in-process: callbacks only change state, `apply` changes the scene."""

from dataclasses import replace

import numpy as np
import pytest

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.diagnostics.mask import mask_debug
from mscv_viz.metrics.interpolation import fill_prediction
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.entities import stage_title
from mscv_viz.sinks.viser_sink import ViserSink


@pytest.fixture(scope="module")
def frames():
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    pipeline = Pipeline(ViewerOptions(method="sgbm"))
    return [
        pipeline.run(crop_sample(sample, 96, 320), "kitti2015"),
        pipeline.run(crop_sample(sample, 64, 256), "kitti2015"),
    ]


@pytest.fixture
def sink(frames, tmp_path):
    s = ViserSink(port=0, pair_names=["a", "b"], ply_path=lambda f: tmp_path / "cloud.ply")
    s.show(frames[0], 0)
    yield s
    s.stop()


def test_scene_shows_the_cloud_and_the_camera(sink, frames):
    f = frames[0]
    keep = f.cloud.depth <= f.max_depth_m
    assert sink.cloud_handle.points.dtype == np.float32  # not float16: it bands far points
    np.testing.assert_array_equal(sink.cloud_handle.points, f.cloud.xyz[keep])
    np.testing.assert_array_equal(sink.cloud_handle.colors, f.cloud.rgb[keep])
    assert sink.gt_handle is not None and not sink.gt_handle.visible
    names = (sink.cloud_handle.name, sink.gt_handle.name, sink.frustum.name)
    assert names == ("/" + E.cloud_prediction, "/" + E.cloud_ground_truth, "/" + E.camera)  # the entity table
    assert len(sink.server.get_scene_serializer().serialize()) > sink.cloud_handle.points.nbytes // 4
    assert "cost volume sgm_s2" in sink.gui_stage.options and "KITTI error map" in sink.gui_stage.options
    assert not any("/" in o for o in sink.gui_stage.options)  # titles, not entity paths
    assert "epe" in sink.gui_metrics.content


def test_callbacks_only_change_state(sink, frames):
    before = sink.cloud_handle.colors.copy()
    sink.gui_color.value = "disparity"  # runs the callback synchronously, as a browser would
    assert sink.state.color_by == "disparity" and "cloud" in sink.state.dirty
    np.testing.assert_array_equal(sink.cloud_handle.colors, before)  # nothing drawn yet
    assert sink.apply()
    assert not np.array_equal(sink.cloud_handle.colors, before)
    assert not sink.apply()  # nothing left to do


def test_depth_point_size_and_ground_truth_toggle(sink):
    sink.gui_depth.value = 10.0
    sink.gui_point_size.value = 0.1
    sink.gui_gt.value = True
    sink.apply()
    assert sink.cloud_handle.points[:, 2].max() <= 10.0
    assert sink.cloud_handle.point_size == pytest.approx(0.1)
    assert sink.gt_handle.visible and sink.gt_handle.point_size == pytest.approx(0.1)


def test_error_colours(sink, frames):
    sink.gui_color.value = "error"
    sink.apply()
    assert len(np.unique(sink.cloud_handle.colors, axis=0)) > 3


def test_stage_selector_and_disparity_slider(sink, frames):
    sink.gui_stage.value = stage_title(E.volume("sgm_s2"))
    sink.apply()
    assert not sink.gui_disparity.disabled and sink.gui_disparity.max == 190 and sink.gui_disparity.step == 2
    first = sink.gui_image.image.copy()
    sink.gui_disparity.value = 80  # in pixels
    sink.apply()
    assert "d = 80 px (index 40 of 96)" in sink.gui_caption.content
    image = sink.gui_image.image
    assert image.shape[1] == 160 and image.shape[0] > 48 and not np.array_equal(first, image)
    key = image[48:]  # the slice, then its colour key as a strip (as Rerun's), not a line of text
    assert len(np.unique(key.reshape(-1, 3), axis=0)) > 20
    assert "viridis" not in sink.gui_caption.content
    sink.gui_stage.value = stage_title(E.error_map)
    sink.apply()
    assert sink.gui_disparity.disabled
    np.testing.assert_array_equal(sink.gui_image.image, frames[0].error_map)


def test_save_ply_button(sink, tmp_path):
    sink.gui_save.value = True  # a click; the export runs in apply, not in the callback
    assert not (tmp_path / "cloud.ply").exists()
    sink.apply()
    assert (tmp_path / "cloud.ply").stat().st_size > 1000
    assert "saved" in sink.gui_status.content


def test_save_ply_sends_the_file_for_the_browser_to_save(sink):
    """A click from a browser tab: the file goes to that tab to be saved at once (Viser's default
    only shows a link to it in a notification, and nothing was downloaded)."""

    class Tab:
        sent, notes = [], []

        def send_file_download(self, name, content, **kw):
            self.sent.append((name, len(content), kw))

        def add_notification(self, *args, **kw):
            self.notes.append(args)

    tab = Tab()
    sink._save_ply(tab, sink.state)
    assert tab.sent == [("cloud.ply", sink.last_saved.stat().st_size, {"save_immediately": True})]


def test_pair_selector_asks_the_provider(sink, frames):
    asked = []

    def provider(i):
        asked.append(i)
        return frames[i]

    sink.gui_pair.value = "b"
    assert asked == []
    sink.apply(provider)
    assert asked == [1] and sink.frame is frames[1] and sink.pair_index == 1
    assert len(sink.cloud_handle.points) == int((frames[1].cloud.depth <= 80).sum())


def test_mask_debugger_recomputes_live(sink, frames):
    # KITTI's sparse truth marks few pixels in a crop: use the filled SGBM disparity as a dense truth.
    gt = fill_prediction(frames[0].prediction)
    f = replace(frames[0], ground_truth=gt, mask_debug=mask_debug(frames[0].prediction, gt, 1.0, 0.5))
    f.mask = f.mask_debug.mask
    assert f.mask.sum() > 50
    sink.show(f, 0)
    assert sink.mask_debug is f.mask_debug and "| discontinuity |" in sink.gui_mask_stats.content
    assert sink.gui_row.value == f.mask_debug.profile.row and sink.gui_row.max == f.shape[0] - 1
    before_image, before_stats = sink.gui_mask_image.image.copy(), sink.gui_mask_stats.content
    sink.gui_eps.value = 4.0  # the slider only changes state ...
    assert sink.mask_debug is f.mask_debug
    sink.apply()  # ... apply recomputes mask, loss and statistics
    assert sink.mask_debug.eps == 4.0 and sink.mask_debug.mask.sum() < f.mask.sum()
    assert sink.gui_mask_stats.content != before_stats and "eps = 4 px" in sink.gui_mask_stats.content
    assert not np.array_equal(sink.gui_mask_image.image, before_image)
    sink.gui_lambda.value = 1.0
    sink.apply()
    assert np.nanmax(sink.mask_debug.loss[sink.mask_debug.mask]) == pytest.approx(1.0)  # marked pixels: weight 0
    sink.gui_row.value = 10
    sink.apply()
    assert sink.mask_debug.profile.row == 10 and "row 10" in sink.gui_profile_y.title
    x, y, y_max = sink.gui_profile_y.data
    assert len(x) == np.isfinite(f.ground_truth[10]).sum() and (np.asarray(y_max) >= np.asarray(y)).all()
    for view in ("mask only", "mask over the error map", "per-pixel loss", "loss weight"):
        sink.gui_mask_view.value = view
        sink.apply()
        assert sink.gui_mask_image.label == view and sink.gui_mask_image.image.std() > 0


def test_plots_have_a_numeric_x_axis_ranged_on_their_data(sink):
    """uPlot's default x axis is time, and its automatic range stayed at the first data's: every
    plot of the page is numeric, with ranges that cover its current data."""
    for plot in [sink.gui_profile_y, sink.gui_profile_m, *sink.curve_plots]:
        x = plot.data[0]
        assert plot.scales["x"]["time"] is False and len(x) > 2
        assert tuple(plot.scales["x"]["range"]) == (x.min(), x.max())
        lo, hi = plot.scales["y"]["range"]
        assert all(lo <= np.nanmin(d) and np.nanmax(d) <= hi for d in plot.data[1:])
        assert plot.series[0]["label"].endswith("(px)")


def test_cost_curves_of_a_typed_and_a_clicked_pixel(sink, frames):
    f = frames[0]
    assert sink.gui_curve_pixel.options[0].startswith("0: ") and len(sink.curve_plots) == len(f.volumes)
    data = sink.curve_plots[0].data
    np.testing.assert_array_equal(data[1], f.curves[0].curves[0].values)  # the first volume at pixel 0
    sink.gui_pick.value = "999,5"
    sink.apply()
    assert "outside the 320x96 image" in sink.gui_curve_summary.content
    sink.gui_pick.value = "100,50"
    sink.apply()
    assert sink.gui_curve_pixel.value == "typed: (100, 50)" and sink.shown_curves.kind == "typed"
    assert "past d = x = 100 px" in sink.gui_curve_summary.content  # the volumes reach 190 px
    plot = sink.curve_plots[0]
    padding = next(i for i, se in enumerate(plot.series) if "outside the right image" in se["label"])
    d = plot.data[0]
    assert np.isnan(plot.data[padding][d <= 100]).all() and np.isfinite(plot.data[padding][d > 100]).all()
    assert plot.series[padding]["stroke"] == "#6e6e6e"  # greyed, as Rerun's padding bars
    v = f.volumes[0]
    exact = v.quantized.dequantize()[:, 25, 50]
    np.testing.assert_allclose(sink.shown_curves.curves[0].values, exact, rtol=1e-6)
    # A click in the 3D view: a ray from the camera through pixel (200, 60) picks that pixel's point.
    i = int(np.flatnonzero(f.cloud.pixel_index == 60 * 320 + 200)[0])
    point = f.cloud.xyz[i].astype(np.float64)
    sink.state.pick_ray = ((0.0, 0.0, 0.0), tuple(point / np.linalg.norm(point)))
    sink.state.dirty.add("curves")
    sink.apply()
    assert sink.shown_curves.label == "(200, 60)" and "clicked: (200, 60)" in sink.gui_curve_pixel.options
    assert sink.shown_curves.kind == "clicked"
    assert sink.gui_pick.value == "200,60"  # the box names the shown pixel, not the one typed before
    np.testing.assert_allclose(sink.pick_marker.position, point, rtol=1e-4)  # a marker at it in 3D
    assert sink.pick_marker.visible
    sink.apply()
    assert sink.shown_curves.label == "(200, 60)"  # the box's new value did not pick again


def test_why_wrong_colours_the_cloud_and_a_typed_pixel_tells_its_story(tmp_path):
    from mscv_viz.diagnostics.why_wrong import CAUSE_COLORS, CAUSES

    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    frame = Pipeline(ViewerOptions(weights="untrained")).run(crop_sample(sample, 96, 320), "kitti2015")
    s = ViserSink(port=0, ply_path=lambda f: tmp_path / "cloud.ply")
    try:
        s.show(frame, 0)
        s.gui_color.value = "why wrong"
        s.apply()
        assert s.gui_legend_image.label.startswith("why wrong")
        wrong = np.argwhere(frame.why.causes >= 0)
        y, x = (int(v) for v in wrong[len(wrong) // 2])
        colour = tuple(CAUSE_COLORS[frame.why.causes[y, x]])
        i = np.flatnonzero(frame.cloud.pixel_index == y * frame.shape[1] + x)
        if len(i):  # a wrong pixel that made it into the cloud wears its cause's colour
            assert tuple(s._cloud_colors("why wrong")[0][i[0]]) == colour
        s.gui_pick.value = f"{x},{y}"
        s.apply()
        story = s.gui_curve_summary.content
        assert f"({x}, {y}) typed: true " in story and f"**{CAUSES[frame.why.causes[y, x]]}**" in story
        assert story.count(" true ") == 1  # the summary says where and what; the story does not repeat it
        assert "- census: best" in story and "- head's logits: best" in story
    finally:
        s.stop()


def test_a_refining_networks_stages_are_in_the_selector(frames):
    from mscv_viz.sinks.viser_sink import stage_images

    f = frames[0]
    H, W = f.shape
    residual = np.linspace(-2.0, 2.0, H * W, dtype=np.float32).reshape(H, W)
    refined = replace(f, unrefined_disparity=f.prediction - residual, refinement_residual=residual)
    images = stage_images(refined)
    assert E.unrefined in images and E.refinement_residual in images and E.unrefined not in stage_images(f)
    shown = images[E.refinement_residual]
    assert shown.shape[1] == W and shown.shape[0] > H  # the diverging map with its key in px below
    assert shown[0, 0, 2] > shown[0, 0, 0] and shown[H - 1, W - 1, 0] > shown[H - 1, W - 1, 2]
    assert "refinement" in stage_title(E.refinement_residual) and "(px)" in stage_title(E.refinement_residual)


def test_the_pair_panel_says_the_scale_a_pair_is_shown_at(sink, frames):
    from mscv_viz.diagnostics.frame import ShownScale

    H, W = frames[0].shape
    shown = ShownScale(0.5, (2 * H, 2 * W), (H, W), 380.0, 190.0, "sgbm")
    sink.show(replace(frames[0], shown_scale=shown), 0)
    assert f"shown and scored at 0.5 scale ({W} x {H} of {2 * W} x {2 * H}): its range (380 px) passes sgbm's" in (
        sink.gui_status.content
    )
    sink.show(frames[0], 0)
    assert "scale" not in sink.gui_status.content


def test_the_mask_panel_says_when_the_truth_gives_no_mask(sink, frames):
    flat = np.full(frames[0].shape, 10.0, np.float32)  # a plane: nothing hidden, no discontinuity pixels
    sink.show(replace(frames[0], ground_truth=flat, mask_debug=mask_debug(frames[0].prediction, flat)), 0)
    assert "**No discontinuity pixels on this pair**" in sink.gui_mask_stats.content
    dense = fill_prediction(frames[0].prediction)  # a dense truth marks pixels
    sink.show(replace(frames[0], ground_truth=dense, mask_debug=mask_debug(frames[0].prediction, dense)), 0)
    assert sink.mask_debug.mask.any() and "No discontinuity pixels" not in sink.gui_mask_stats.content
