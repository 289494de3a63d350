"""The .rrd read back with Rerun's own reader: every stage's entity, archetype and values."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.diagnostics.frame import LoggedVolume
from mscv_viz.diagnostics.pointcloud import disparity_to_points, voxel_downsample
from mscv_viz.diagnostics.volumes import QuantizedVolume
from mscv_viz.metrics.interpolation import fill_prediction
from mscv_viz.model.stages import FEATURE_STAGES
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.rerun_sink import RerunSink, build_blueprint

VOLUMES = ("census", "ad_u", "ad_v", "corr_s2", "corr_s4")


@pytest.fixture(scope="module")
def sample():
    return open_dataset("kitti2015", SAMPLE_ROOT)[0]


@pytest.fixture(scope="module")
def frame(sample):
    return Pipeline(ViewerOptions(weights="untrained", num_pixels=2)).run(crop_sample(sample, 64, 192), "kitti2015")


def log_to(path: Path, *frames, **kw) -> Path:
    sink = RerunSink(path, recording_id="test", **kw)
    for i, f in enumerate(frames):
        sink.log_frame(i, f)
    assert sink.finish_file() == path
    return path


def data_columns(path: Path) -> dict[tuple[str, str], object]:
    """(entity, component) -> the last logged arrow column of that component."""
    out = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        for i, f in enumerate(rb.schema):
            md = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if md.get("rerun:kind") == "data":
                out[(str(chunk.entity_path), md["rerun:component"])] = rb.column(i)
    return out


def expected(frame) -> list[tuple[str, str, str | None]]:
    """(entity, component, archetype) that every stage of an MSCVNet frame must have."""
    rows = [
        (E.description, "TextDocument:text", "TextDocument"),
        (E.left, "Image:buffer", "Image"),
        (E.right, "Image:buffer", "Image"),
        (E.mask, "SegmentationImage:buffer", "SegmentationImage"),
        (E.mask, "AnnotationContext:context", "AnnotationContext"),
        (E.inconsistent, "SegmentationImage:buffer", "SegmentationImage"),
        (E.inconsistent, "AnnotationContext:context", "AnnotationContext"),
        (E.right_view, "DepthImage:buffer", "DepthImage"),
        (E.pixels, "Points2D:positions", "Points2D"),
        (E.world, "ViewCoordinates:xyz", "ViewCoordinates"),
        (E.camera, "Transform3D:translation", "Transform3D"),
        (E.pinhole, "Pinhole:image_from_camera", "Pinhole"),
        (E.camera_image, "EncodedImage:blob", "EncodedImage"),
        (E.cloud_prediction, "Points3D:positions", "Points3D"),
        (E.cloud_ground_truth, "Points3D:positions", "Points3D"),
        (E.prediction, "DepthImage:buffer", "DepthImage"),
        (E.ground_truth, "DepthImage:buffer", "DepthImage"),
        (E.loss_weight, "Image:buffer", "Image"),
        (E.loss_weight_markers, "Points2D:positions", "Points2D"),
        (E.mask_markers, "Points2D:positions", "Points2D"),
        (E.mask_row, "LineStrips2D:strips", "LineStrips2D"),
        (E.mask_over_error, "Image:buffer", "Image"),
        (E.mask_classes, "SegmentationImage:buffer", "SegmentationImage"),
        (E.mask_classes, "AnnotationContext:context", "AnnotationContext"),
        (E.loss, "Image:buffer", "Image"),
        (E.mask_statistics, "TextDocument:text", "TextDocument"),
        *((f"{E.profile}/{n}", "BarChart:values", "BarChart") for n in ("y", "y_max", "marked", "eps")),
        (f"{E.profile}/difference_hidden", "BarChart:abscissa", "BarChart"),
        (E.error_map, "Image:buffer", "Image"),
        *(
            (E.key(image), component, archetype)
            for image in (E.prediction, E.ground_truth, E.right_view, E.error_map, E.mask_over_error, E.loss)
            for component, archetype in (("Image:buffer", "Image"), ("Transform3D:scale", "Transform3D"))
        ),
        (E.key(E.loss_weight), "Image:buffer", "Image"),
        (E.key(E.why_classes), "Image:buffer", "Image"),
        (E.metrics, "epe", None),
        (E.metrics, "d1_all", None),
        (E.metrics, "bad_3", None),
        (E.metrics_table, "TextDocument:text", "TextDocument"),
    ]
    for name in VOLUMES:
        rows += [
            (E.volume(name), "Tensor:data", "Tensor"),
            (E.volume(name), "Tensor:value_range", "Tensor"),
            (E.wta(name), "DepthImage:buffer", "DepthImage"),
            (E.epipolar(name), "Image:buffer", "Image"),
            (E.key(E.wta(name)), "Image:buffer", "Image"),
            (E.key_volume(name), "Image:buffer", "Image"),
        ]
    rows += [(E.feature(name), "EncodedImage:blob", "EncodedImage") for name in FEATURE_STAGES]
    for i in range(len(frame.curves)):
        rows.append((f"{E.curves(i)}/about", "TextDocument:text", "TextDocument"))
        for name in VOLUMES:
            rows += [
                (f"{E.curves(i)}/{name}", "BarChart:abscissa", "BarChart"),
                (f"{E.curves(i)}/{name}/predicted_disparity", "BarChart:values", "BarChart"),
                (f"{E.curves(i)}/{name}/best_match", "BarChart:values", "BarChart"),
                (f"{E.curves(i)}/{name}/axis_end", "BarChart:abscissa", "BarChart"),
            ]
    return rows


def test_every_stage_has_its_entity_and_archetype(frame, tmp_path):
    path = log_to(tmp_path / "pair.rrd", frame)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pair.rrd"]  # the temporary file was renamed
    schema = RrdReader(str(path)).store().schema()
    entities = set(schema.entity_paths())
    missing = []
    for entity, component, archetype in expected(frame):
        if "/" + entity not in entities:
            missing.append(entity)
            continue
        column = schema.column_for("/" + entity, component)
        assert column is not None, (entity, component)
        assert column.archetype == (f"rerun.archetypes.{archetype}" if archetype else None), (
            entity,
            component,
        )
    assert not missing


def test_colour_keys_sit_under_their_images_at_their_width(frame, tmp_path):
    columns = data_columns(log_to(tmp_path / "pair.rrd", frame))
    H, W = frame.shape
    key = "/" + E.key(E.prediction)
    key_shape = columns[(key, "Image:format")][0].as_py()[0]
    translation = columns[(key, "Transform3D:translation")][0].as_py()[0]
    scale = columns[(key, "Transform3D:scale")][0].as_py()[0]
    assert translation[0] == 0 and H < translation[1] < 1.1 * H + 3  # just below the image
    assert key_shape["width"] * scale[0] == pytest.approx(W)  # as wide as the image


def test_values_come_back(frame, tmp_path):
    cols = data_columns(log_to(tmp_path / "pair.rrd", frame))
    census = next(v for v in frame.volumes if v.name == "census")
    td = cols[("/" + E.volume("census"), "Tensor:data")].flatten()
    assert td.field("shape")[0].as_py() == list(census.quantized.data.shape)
    assert td.field("names")[0].as_py() == ["disparity (x 2 = px)", "rows (1/2)", "columns (1/2)"]
    values = np.asarray(td.field("buffer")[0].value.values).reshape(census.quantized.data.shape)
    np.testing.assert_array_equal(values, census.quantized.data)  # uint8, exact
    assert cols[("/" + E.volume("census"), "Tensor:value_range")][0].as_py() == [[0.0, 24.0]]
    for name in VOLUMES:  # always an explicit value range
        lo, hi = cols[("/" + E.volume(name), "Tensor:value_range")][0].as_py()[0]
        assert hi > lo
    assert cols[("/" + E.metrics, "epe")][0].as_py() == [pytest.approx(frame.metrics["epe"])]
    points = cols[("/" + E.cloud_prediction, "Points3D:positions")][0].as_py()
    assert len(points) == len(voxel_downsample(frame.cloud, frame.voxel_m)) > 0  # the fitted voxel
    mask = cols[("/" + E.mask, "SegmentationImage:buffer")][0].as_py()[0]
    assert len(mask) == frame.mask.size and sum(mask) == int(frame.mask.sum())
    markers = cols[("/" + E.mask_markers, "Points2D:positions")][0].as_py()
    assert len(markers) == int(frame.mask.sum())  # one dot per marked pixel, at its centre
    assert sorted((int(y), int(x)) for x, y in markers) == sorted(zip(*np.nonzero(frame.mask)))
    p = frame.mask_debug.profile
    y = cols[("/" + E.profile + "/y", "BarChart:values")].flatten()
    np.testing.assert_array_equal(np.asarray(y.field("buffer")[0].value.values), np.nan_to_num(p.y))
    stats = cols[("/" + E.mask_statistics, "TextDocument:text")][0].as_py()[0]
    assert f"profile row: **{p.row}**" in stats and "| no ground truth |" in stats
    filled = cols[("/" + E.inconsistent, "SegmentationImage:buffer")][0].as_py()[0]
    assert len(filled) == frame.inconsistent.size and sum(filled) == int(frame.inconsistent.sum()) > 0
    assert "UNTRAINED" in cols[("/" + E.description, "TextDocument:text")][0].as_py()[0]
    c = frame.curves[0]
    census = next(k for k in c.curves if k.name == "census")
    bars = cols[("/" + E.curves(0) + "/census", "BarChart:values")].flatten()
    inside = np.asarray(bars.field("buffer")[0].value.values)
    outside = census.disparity_px > c.x  # the match would lie left of the right image: grey bars of their own
    assert outside.any(), "the test's pixel should be near the left border"
    np.testing.assert_array_equal(inside, np.where(outside, 0.0, census.values))
    grey = cols[("/" + E.curves(0) + "/census/out_of_view", "BarChart:values")].flatten()
    grey = np.asarray(grey.field("buffer")[0].value.values)
    np.testing.assert_array_equal(grey, np.where(outside, census.values, 0.0))
    x = cols[("/" + E.curves(0) + "/census", "BarChart:abscissa")].flatten()
    np.testing.assert_array_equal(np.asarray(x.field("buffer")[0].value.values), census.disparity_px)
    about = cols[("/" + E.curves(0) + "/about", "TextDocument:text")][0].as_py()[0]
    assert c.kind in about and f"predicted {c.predicted_disparity:.1f} px" in about
    errors = cols[("/" + E.error_map, "Image:buffer")][0].as_py()[0]  # raw RGB: exact
    np.testing.assert_array_equal(np.asarray(errors, np.uint8).reshape(frame.error_map.shape), frame.error_map)


def test_blueprint_tabs(frame):
    tabs = build_blueprint(frame).root_container
    assert isinstance(tabs, rrb.Tabs)
    assert [c.name for c in tabs.contents] == [
        "Overview",
        "Cost volumes",
        "Cost curves",
        "Features",
        "Mask",
        "Errors",
        "Why wrong",
        "3D",
    ]


def test_why_wrong_tab_has_the_class_map_and_its_legend(frame, tmp_path):
    """The causes as a segmentation over the left image, named by an annotation context, and the shares."""
    from mscv_viz.diagnostics.why_wrong import CAUSES

    assert frame.why is not None and frame.why.counts() and sum(frame.why.counts().values()) > 0
    path = log_to(tmp_path / "why.rrd", frame)
    schema = RrdReader(str(path)).store().schema()
    assert schema.column_for("/" + E.why_classes, "SegmentationImage:buffer") is not None
    assert schema.column_for("/" + E.why_classes, "AnnotationContext:context") is not None
    assert schema.column_for("/" + E.why_summary, "TextDocument:text") is not None
    from mscv_viz.sinks.rerun_sink import WHY_CLASSES

    assert [name for _, name, _ in WHY_CLASSES[1:]] == list(CAUSES)


def test_sgbm_frame_without_ground_truth(sample, tmp_path):
    s = replace(crop_sample(sample, 48, 256), disparity=None, disparity_noc=None, calib=None)
    frame = Pipeline(ViewerOptions(method="sgbm")).run(s)
    assert frame.calib_warning and "default" in frame.calib_warning and not frame.calib.is_metric
    path = log_to(tmp_path / "sgbm.rrd", frame)
    schema = RrdReader(str(path)).store().schema()
    entities = set(schema.entity_paths())
    assert {"/volumes/sad_s2", "/volumes/sgm_s2", "/wta/sgm_s2", "/" + E.cloud_prediction} <= entities
    assert schema.column_for("/" + E.ground_truth, "DepthImage:buffer") is None  # only a Clear


def test_a_full_kitti_pair_stays_under_60_mb(sample, tmp_path):
    """Worst case: full-size KITTI images and a dense cloud, with the five MSCVNet volumes at their
    full shapes filled with incompressible random codes (SGBM stands in for the slow network)."""
    frame = Pipeline(ViewerOptions(method="sgbm")).run(sample, "kitti2015")
    h2, w2, h4, w4 = 188, 621, 94, 311
    rng = np.random.default_rng(0)
    frame.volumes = [
        LoggedVolume(
            n,
            n,
            s,
            "cost",
            QuantizedVolume(rng.integers(0, 256, (d, h, w), dtype=np.uint8), 0.0, 1.0, (0, 255)),
        )
        for n, s, d, h, w in [
            ("census", 2, 96, h2, w2),
            ("ad_u", 2, 96, h2, w2),
            ("ad_v", 2, 96, h2, w2),
            ("corr_s2", 2, 96, h2, w2),
            ("corr_s4", 4, 48, h4, w4),
        ]
    ]
    frame.cloud = disparity_to_points(fill_prediction(frame.prediction), frame.calib, frame.left, 80.0)
    assert len(frame.cloud) > 400_000
    path = log_to(tmp_path / "kitti.rrd", frame)
    assert path.stat().st_size < 60e6


def test_right_view_is_what_the_check_compared_with(frame, tmp_path):
    # A consistent left pixel x with disparity d sees (about) d again in the right view at x - d,
    # in full-resolution pixels of the right image.
    H, W = frame.shape
    ys, xs = np.nonzero(~frame.inconsistent)
    d = frame.prediction[ys, xs]
    partner = np.clip(np.round(xs - d).astype(int), 0, W - 1)
    agree = np.abs(frame.right_view[ys, partner] - d) <= 3.0
    assert agree.mean() > 0.9
    cols = data_columns(log_to(tmp_path / "pair.rrd", frame))
    assert ("/" + E.right_view, "DepthImage:buffer") in cols


def test_cloud_leaves_out_the_filled_pixels_unless_asked(sample, frame):
    small = crop_sample(sample, 64, 192)
    filled = Pipeline(ViewerOptions(weights="untrained", num_pixels=1, cloud_filled=True)).run(small, "kitti2015")
    kept = set(frame.cloud.pixel_index.tolist())
    assert kept and not kept & set(np.flatnonzero(frame.inconsistent.ravel()).tolist())
    assert len(filled.cloud) > len(frame.cloud)


def test_curve_text_says_when_the_truth_is_beyond_the_volumes_and_which_bars_are_padding():
    from mscv_viz.diagnostics.cost_curves import CostCurve, PixelCurves
    from mscv_viz.sinks.rerun_sink import log_curves

    logged = {}

    class Recording:
        def log(self, path, archetype):
            logged[path] = archetype

    d = np.arange(0, 192, 2, dtype=np.float32)
    curve = CostCurve("census", "census", "cost", d, np.ones(len(d), np.float32))
    log_curves(Recording(), "c", PixelCurves(50, 10, (curve,), true_disparity=209.0, predicted_disparity=1.0))
    text = str(logged["c/about"].text.as_arrow_array()[0])
    assert "beyond the volumes' range (0-190 px)" in text and "d > x = 50" in text
    logged.clear()
    log_curves(Recording(), "c", PixelCurves(300, 10, (curve,), true_disparity=20.0, predicted_disparity=21.0))
    text = str(logged["c/about"].text.as_arrow_array()[0])
    assert "beyond" not in text and "d > x" not in text


def test_the_overviews_left_image_shows_no_overlays(frame):
    view = build_blueprint(frame).root_container.contents[0].contents[0]
    assert view.name.startswith("left")
    excluded = {line[2:] for line in view.contents if line.startswith("- ")}
    assert {
        f"{p}/**" for p in (E.mask, E.inconsistent, E.why_classes)
    } <= excluded  # the tabs that explain them show them


def test_the_first_3d_view_looks_at_the_scene_from_above_and_behind_the_camera(frame):
    from mscv_viz.sinks.rerun_sink import scene_view

    eye = scene_view("3D", frame).properties["EyeControls3D"]
    x, y, z = np.asarray(eye.position.as_arrow_array().to_pylist()[0])
    target = np.asarray(eye.look_target.as_arrow_array().to_pylist()[0])
    assert y < 0 and z < 0 and x != 0  # above (y down), behind and beside: the cloud reads as 3-D
    assert target[2] > 0 and target[0] == target[1] == 0  # the scene straight ahead


def test_plots_carry_their_key_in_the_title_not_a_legend_over_the_data(frame):
    mask_tab = build_blueprint(frame).root_container.contents[4]
    profiles = [v for v in mask_tab.contents[1].contents if isinstance(v, rrb.BarChartView)]
    assert len(profiles) == 2 and all("PlotLegend" in v.properties for v in profiles)
    assert "blue" in profiles[0].name and "eps" in profiles[1].name


def test_the_camera_marker_follows_the_scenes_size(frame, tmp_path):
    """The frustum's depth and the camera's axes are 5 % of the median depth: a scene ten times
    nearer gets a camera ten times smaller (a fixed 2 m frustum cut through a 4 m Middlebury scene)."""
    from dataclasses import replace

    near = replace(frame, cloud=replace(frame.cloud, xyz=frame.cloud.xyz * 0.1))
    sizes = []
    for name, f in (("far", frame), ("near", near)):
        columns = data_columns(log_to(tmp_path / f"{name}.rrd", f))
        plane = columns[("/" + E.pinhole, "Pinhole:image_plane_distance")].to_pylist()[-1][0]
        axes = columns[("/" + E.camera, "TransformAxes3D:axis_length")].to_pylist()[-1][0]
        assert plane == pytest.approx(axes, rel=1e-6)
        sizes.append(plane)
    median = float(np.median(frame.cloud.depth))
    assert sizes[0] == pytest.approx(0.05 * median, rel=1e-5)
    assert sizes[1] == pytest.approx(0.1 * sizes[0], rel=1e-5)


def test_wrong_pixels_are_dots_a_fixed_size_on_screen(frame, tmp_path):
    """KITTI's sparse truth leaves each cause a 1-pixel speck at fit-to-window: a dot per wrong
    pixel in its cause's colour, a fixed size on screen like the Mask tab's."""
    from mscv_viz.diagnostics.why_wrong import CAUSE_COLORS

    columns = data_columns(log_to(tmp_path / "why.rrd", frame))
    positions = np.asarray(columns[("/" + E.why_markers, "Points2D:positions")].to_pylist()[-1])
    colours = columns[("/" + E.why_markers, "Points2D:colors")].to_pylist()[-1]
    wrong = np.argwhere(frame.why.causes >= 0)
    assert len(positions) == len(wrong) > 0
    np.testing.assert_array_equal(positions[:, ::-1] - 0.5, wrong)  # (x, y) at the pixel centres
    y, x = wrong[0]
    r, g, b = CAUSE_COLORS[frame.why.causes[y, x]]
    assert colours[0] == (r << 24) | (g << 16) | (b << 8) | 255
    radii = columns[("/" + E.why_markers, "Points2D:radii")].to_pylist()[-1]
    assert radii[0] < 0  # negative: ui points, a fixed size on screen
    why_tab = next(t for t in build_blueprint(frame).root_container.contents if t.name == "Why wrong")
    assert f"+ {E.why_markers}" in why_tab.contents[0].contents


def test_the_refinement_stages_when_the_network_has_them(frame, tmp_path):
    """A refining network's disparity before the refinement (turbo, the frame's range) and its
    residual (diverging, +-2 px, with a key), on a tab of their own; none without."""
    H, W = frame.shape
    residual = np.linspace(-2.0, 2.0, H * W, dtype=np.float32).reshape(H, W)
    refined = replace(frame, unrefined_disparity=frame.prediction - residual, refinement_residual=residual)
    names = [t.name for t in build_blueprint(refined).root_container.contents]
    plain_names = [t.name for t in build_blueprint(frame).root_container.contents]
    assert "Refinement" in names and "Refinement" not in plain_names
    columns = data_columns(log_to(tmp_path / "refined.rrd", refined))
    assert ("/" + E.unrefined, "DepthImage:buffer") in columns
    rgb = columns[("/" + E.refinement_residual, "Image:buffer")].to_pylist()[-1]
    rgb = np.asarray(rgb, np.uint8).reshape(H, W, 3)
    assert rgb[0, 0, 2] > rgb[0, 0, 0] and rgb[-1, -1, 0] > rgb[-1, -1, 2]  # -2 px blue, +2 px red
    assert ("/" + E.key(E.refinement_residual), "Image:buffer") in columns
    assert ("/" + E.refined, "DepthImage:buffer") in columns  # after the refinement, before check and fill
    small = replace(frame, unrefined_disparity=frame.prediction, refinement_residual=0.1 * residual)
    rgb = data_columns(log_to(tmp_path / "small.rrd", small))[("/" + E.refinement_residual, "Image:buffer")]
    rgb = np.asarray(rgb.to_pylist()[-1], np.uint8).reshape(H, W, 3)
    assert rgb[0, 0, 0] < 120  # -0.2 px is deep blue: the range fits the residual (over +-2 it was near white)
    plain = data_columns(log_to(tmp_path / "plain.rrd", frame))
    assert ("/" + E.refinement_residual, "Image:buffer") not in plain


def test_the_mask_profile_keeps_its_last_tick(frame, tmp_path):
    columns = data_columns(log_to(tmp_path / "profile.rrd", frame))
    end = columns[("/" + f"{E.profile}/axis_end", "BarChart:abscissa")].to_pylist()[-1]
    assert end[0]["buffer"][0] > frame.shape[1]  # past the last column: "1000" is not cut to "100"


def test_an_empty_mask_is_said_on_the_mask_tab(frame, tmp_path):
    from mscv_viz.diagnostics.mask import mask_debug

    flat = np.full(frame.shape, 10.0, np.float32)  # a plane: nothing hidden, no discontinuity pixels
    empty = replace(frame, mask_debug=mask_debug(frame.prediction, flat))
    columns = data_columns(log_to(tmp_path / "empty.rrd", empty))
    label = columns[("/" + E.mask_row, "LineStrips2D:labels")].to_pylist()[-1]
    assert label == [f"profile row {empty.mask_debug.profile.row}: no discontinuity pixels on this pair"]
    text = columns[("/" + E.mask_statistics, "TextDocument:text")].to_pylist()[-1][0]
    assert "**No discontinuity pixels on this pair**" in text
    dense = fill_prediction(frame.prediction)  # a dense truth marks pixels
    marked = replace(frame, mask_debug=mask_debug(frame.prediction, dense))
    assert marked.mask_debug.mask.any()
    columns = data_columns(log_to(tmp_path / "marked.rrd", marked))
    assert columns[("/" + E.mask_row, "LineStrips2D:labels")].to_pylist()[-1] == [
        f"profile row {marked.mask_debug.profile.row}"
    ]


def test_a_grey_pairs_flat_colour_curves_say_so(frame, tmp_path):
    from mscv_viz.diagnostics.volumes import COLOUR_VOLUMES, NO_COLOUR

    def flat(c):
        return replace(c, label=f"{c.label}; {NO_COLOUR}") if c.name in COLOUR_VOLUMES else c

    grey = replace(frame, curves=[replace(p, curves=tuple(flat(c) for c in p.curves)) for p in frame.curves])
    about = data_columns(log_to(tmp_path / "grey.rrd", grey))[("/" + f"{E.curves(0)}/about", "TextDocument:text")]
    assert f" px; ad_u and ad_v: {NO_COLOUR}" in about.to_pylist()[-1][0]
    from mscv_viz.sinks.rerun_sink import _curves_tab

    charts = [view.name for column in _curves_tab(grey).contents for view in column.contents[1:]]
    assert f"ad_u ({NO_COLOUR}) (lower is better); x: disparity (px)" in charts
    assert "census (lower is better); x: disparity (px)" in charts
    colour = data_columns(log_to(tmp_path / "colour.rrd", frame))[("/" + f"{E.curves(0)}/about", "TextDocument:text")]
    assert NO_COLOUR not in colour.to_pylist()[-1][0]
