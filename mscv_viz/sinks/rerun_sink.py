"""Every stage of a `FrameDiagnostics` to Rerun (SDK 0.41): a default blueprint, static context,
then per-pair data on the `frame` timeline. Entity paths come from `sinks.entities`.

The recording goes to an .rrd (streamed to a temporary file beside it, finalised and renamed
into place by `finish_file`) and/or to a gRPC server. `RerunServer` runs Rerun's own CLI as that
server plus its web viewer, because the CLI can bind both to 127.0.0.1 (the SDK's
`serve_web_viewer` always listens on all interfaces).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import socket
import subprocess
import tempfile
import time
import urllib.parse
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mscv_viz.diagnostics.colors import (
    KEY_WIDTH_PX,
    color_bar,
    diverging_key,
    diverging_rgb,
    error_legend,
    scalar_to_rgb,
    symmetric_limit,
    tint,
)
from mscv_viz.diagnostics.mask import MaskDebug, loss_image, marker_radius
from mscv_viz.diagnostics.pointcloud import PointCloud, voxel_downsample
from mscv_viz.diagnostics.volumes import NO_COLOUR
from mscv_viz.diagnostics.why_wrong import CAUSE_COLORS, CAUSES, why_key, why_markdown
from mscv_viz.errors import InputError, MscvError
from mscv_viz.sinks.entities import ENTITIES as E

if TYPE_CHECKING:
    from mscv_viz.diagnostics.cost_curves import PixelCurves
    from mscv_viz.diagnostics.frame import FrameDiagnostics

log = logging.getLogger(__name__)

APPLICATION_ID = "mscv_viz"
TIMELINE = "frame"
MASK_RGB = (255, 0, 255)
MASK_CLASSES = [(0, "smooth", (0, 0, 0, 0)), (1, "discontinuity", (*MASK_RGB, 255))]
ERROR_CLASSES = [
    (0, "not marked", (0, 0, 0, 0)),
    (1, "marked, correct", (255, 255, 255, 255)),
    (2, "marked, wrong by the dataset's rule (the statistics' header names it)", (*MASK_RGB, 255)),
]
MASK_LEGEND = """#### How to read this tab

- **mask**: marked pixels as magenta dots of a fixed size on screen (zoom in for the exact
  pixels); the yellow line is the profile row (`--mask-row Y`; default: the row with most marks).
- **mask over the error map**: KITTI devkit error colours (blue small .. red large); marked pixels
  white where the prediction is right, magenta where it is wrong, by the dataset's rule (the
  statistics' header names it: D1 on KITTI 2015, bad-2 on Middlebury, bad-1 on ETH3D, as Why wrong).
- **per-pixel loss**: max(tau, abs(d_gt - d) (1 - lambda M))^(1/8), inferno from 1 (black) to
  the labelled pixels' 99th percentile (yellow; the key under it); sparse ground truth spread over
  its unlabelled neighbours; slate where the loss skips a pixel (no truth, or d_gt >= 192).
- **loss weight**: 1 - lambda M, viridis from 1 - lambda (purple; dots on the mask) to 1 (yellow).
- **profile** (paper, figure 3): Y = x - D is where the pixel lands in the right image; its
  running maximum Ymax (grey, drawn only where above Y) is the nearest surface seen so far.
  M = Ymax - Y: a pixel is hidden (orange) where M > eps (the dark grey band is eps, so a
  bar that leaves it is hidden); the marked pixels (magenta, below the
  axis) are the edges of each hidden run: Ym and y1 always, yn and Yk where Y jumps up again
  by more than eps (a thin object such as a pole).
"""
RESIDUAL_LIMIT_PX = (0.05, 2.0)  # the refinement residual's colour range, +-: fitted within these (2: its bound)
KEY_SHARE = 0.1  # of the cost-volume page's height: the volume's key
MARKER_RADIUS = rr.Radius.ui_points(1.5)  # a marked pixel stays visible however far the view is zoomed out
PROFILE_COLORS = {
    "y": (90, 160, 255),
    "y_max": (200, 200, 200),
    "difference_continuous": (120, 120, 120),
    "eps": (70, 70, 70),
    "difference_hidden": (255, 160, 40),
    "marked": MASK_RGB,
}
WHY_UNAVAILABLE = "No causes here: they need MSCVNet's stages and ground truth (docs/why.md)."
WHY_CLASSES = [(0, "right, or no ground truth", (0, 0, 0, 0))] + [
    (i + 1, cause, (*colour, 255)) for i, (cause, colour) in enumerate(zip(CAUSES, CAUSE_COLORS, strict=True))
]
INCONSISTENT_CLASSES = [(0, "consistent", (0, 0, 0, 0)), (1, "filled: failed the left-right check", (0, 255, 255, 255))]
CURVE_COLORS = {
    "census": (255, 150, 30),
    "ad_u": (40, 200, 255),
    "ad_v": (70, 110, 255),
    "corr_s2": (230, 70, 230),
    "corr_s4": (170, 120, 255),
    "sad_s2": (255, 150, 30),
    "sgm_s2": (40, 200, 255),
    "census9x7_s2": (255, 150, 30),
    "sgm8_s2": (40, 200, 255),
}


def _slider_index(frame: FrameDiagnostics, stride: int) -> int:
    """Initial index of the volume sliders: the first curve pixel's true (else predicted) disparity."""
    d = frame.curves[0].true_disparity if frame.curves else float("nan")
    if not np.isfinite(d) and frame.curves:
        d = frame.curves[0].predicted_disparity
    return int(round(d / stride)) if np.isfinite(d) else 0


def keyed(view: rrb.View, key: str) -> rrb.Vertical:
    """`view` with the colour key logged at entity `key` in a strip under it (a tensor view cannot
    hold an image; 2-D images carry their key as a child entity, `log_key`)."""
    return rrb.Vertical(
        view, rrb.Spatial2DView(origin=key, name="colour key", titlebar=False), row_shares=[1 - KEY_SHARE, KEY_SHARE]
    )


def log_key(rec: rr.RecordingStream, image: str, shape: tuple[int, int], key: np.ndarray) -> None:
    """Draw colour key `key` under the (H, W) image at entity `image`, scaled to its width, so it
    zooms and pans with the image in any view that shows the image."""
    H, W = shape
    rec.log(E.key(image), rr.Transform3D(translation=[0.0, H + max(2.0, 0.02 * H), 0.0], scale=W / key.shape[1]))
    rec.log(E.key(image), rr.Image(key))


def build_blueprint(frame: FrameDiagnostics, active_tab: int = 0) -> rrb.Blueprint:
    """Tabs: Overview, Cost volumes, Cost curves, Features, Mask, Errors, Refinement, Why wrong, 3D
    (built from the first frame)."""
    # No empty Features tab for a method without features (SGBM), no Refinement tab without one.
    tabs = [_overview_tab(frame), _volume_tab(frame), _curves_tab(frame)]
    tabs += [_features_tab(frame)] if frame.features else []
    tabs += [_mask_tab(), _errors_tab(frame)]
    tabs += [_refinement_tab()] if frame.refinement_residual is not None else []
    tabs += [_why_tab(), _world_tab(frame)]
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=active_tab),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _overview_tab(frame: FrameDiagnostics) -> rrb.Container:
    """The pair, its disparity, its truth, its cloud and its figures."""
    image = rrb.Spatial2DView
    left_only = ["+ $origin/**", f"- {E.mask}/**", f"- {E.inconsistent}/**", f"- {E.why_classes}/**"]
    return rrb.Grid(
        image(origin=E.left, contents=left_only, name="left (+ curve pixels)"),
        image(origin=E.right, name="right"),
        image(origin=E.prediction, name="predicted disparity"),
        image(origin=E.ground_truth, name="ground truth"),
        scene_view("point cloud", frame),
        rrb.TextDocumentView(origin=E.description, name="about this pair"),
        rrb.TextDocumentView(origin=E.metrics_table, name="metrics"),
        grid_columns=2,
        name="Overview",
    )


def _volume_tab(frame: FrameDiagnostics) -> rrb.Container:
    """One page per logged cost volume: its slices, the epipolar slice and its winner-take-all."""
    image = rrb.Spatial2DView
    volume_pages = []
    for v in frame.volumes:
        stored = "costs stored flipped, " if v.polarity == "cost" else ""
        volume_pages.append(
            rrb.Vertical(
                keyed(
                    rrb.TensorView(
                        origin=E.volume(v.name),
                        name=f"{v.label}: slider index k is disparity {v.stride} k px; {stored}bright = good match",
                        slice_selection=rrb.TensorSliceSelection(
                            width=2,
                            height=1,
                            indices=[
                                rr.TensorDimensionIndexSelection(dimension=0, index=_slider_index(frame, v.stride))
                            ],
                            slider=[0],
                        ),
                        scalar_mapping=rrb.TensorScalarMapping(colormap="viridis"),
                    ),
                    E.key_volume(v.name),
                ),
                rrb.Horizontal(
                    image(origin=E.epipolar(v.name), name="epipolar slice at the first curve pixel's row"),
                    image(origin=E.wta(v.name), name="winner-take-all of this volume alone"),
                ),
                row_shares=[5, 4],
                name=v.name,
            )
        )
    if not volume_pages:  # --no-volumes: the slices and WTA images are still there
        volume_pages = [
            rrb.Vertical(
                image(origin=E.epipolar(n), name="epipolar slice"),
                image(origin=E.wta(n), name="winner-take-all"),
                name=n,
            )
            for n in frame.wta
        ]
    return rrb.Tabs(*volume_pages, name="Cost volumes")


def _curves_tab(frame: FrameDiagnostics) -> rrb.Container:
    """A column per curve pixel: its story and its cost curves."""
    curve_columns = [
        rrb.Vertical(
            rrb.TextDocumentView(origin=f"{E.curves(i)}/about", name=f"pixel {i}"),
            *(
                rrb.BarChartView(
                    origin=f"{E.curves(i)}/{c.name}",
                    name=f"{c.title} ({'lower' if c.polarity == 'cost' else 'higher'} is better); x: disparity (px)",
                    plot_legend=rrb.PlotLegend(visible=False),
                )
                for c in curves.curves
            ),
            row_shares=[0.7] + [1.0] * len(curves.curves),
        )
        for i, curves in enumerate(frame.curves)
    ]
    return rrb.Horizontal(
        *(curve_columns or [rrb.TextDocumentView(origin=E.metrics_table, name="no cost curves")]),
        name="Cost curves",
    )


def _features_tab(frame: FrameDiagnostics) -> rrb.Container:
    """The feature stages as images."""
    image = rrb.Spatial2DView
    features = [image(origin=E.feature(n), name=n) for n in frame.features]
    return rrb.Grid(*(features or [rrb.TextDocumentView(origin=E.description, name="no features")]), name="Features")


def _mask_tab() -> rrb.Container:
    """The discontinuity mask, its loss, its row profile and its statistics."""
    image = rrb.Spatial2DView
    return rrb.Horizontal(
        rrb.Grid(
            image(origin=E.left, contents=["+ $origin", f"+ {E.mask}/**"], name="mask on the left image"),
            image(origin=E.left, contents=[f"+ {E.mask}/**"], name="mask only"),
            image(origin=E.mask_over_error, name="mask over the error map"),
            image(origin=E.loss, name="per-pixel loss"),
            image(origin=E.loss_weight, name="loss weight 1 - lambda M"),
            grid_columns=2,
        ),
        rrb.Vertical(
            rrb.BarChartView(
                origin=E.profile,
                contents=[f"+ {E.profile}/y", f"+ {E.profile}/y_max", f"+ {E.profile}/axis_end"],
                name="profile row over x (px): Y = x - D blue; Ymax grey where above Y (hidden)",
                plot_legend=rrb.PlotLegend(visible=False),
            ),
            rrb.BarChartView(
                origin=E.profile,
                contents=[
                    f"+ {E.profile}/{n}"
                    for n in ("eps", "difference_continuous", "difference_hidden", "marked", "axis_end")
                ],
                name="M = Ymax - Y: orange > eps (grey band), hidden; magenta below 0: marked",
                plot_legend=rrb.PlotLegend(visible=False),
            ),
            rrb.TextDocumentView(origin=E.mask_statistics, name="statistics and how to read this tab"),
            row_shares=[1, 1, 1.2],
        ),
        column_shares=[1.2, 1],
        name="Mask",
    )


def _errors_tab(frame: FrameDiagnostics) -> rrb.Container:
    """The error map, the left-right check and the figures."""
    image = rrb.Spatial2DView
    lr_views = []
    if frame.inconsistent is not None:
        lr_views = [
            image(
                origin=E.left,
                contents=["+ $origin", f"+ {E.inconsistent}"],
                name="left-right check: filled pixels (cyan) on the left image",
            ),
            image(origin=E.right_view, name="right-view disparity the check compares with"),
        ]
    return rrb.Grid(
        image(origin=E.error_map, name="KITTI error map"),
        *lr_views,
        image(origin=E.prediction, name="predicted disparity"),
        image(origin=E.ground_truth, name="ground truth"),
        rrb.TextDocumentView(origin=E.metrics_table, name="metrics"),
        grid_columns=2,
        name="Errors",
    )


def _why_tab() -> rrb.Container:
    """Each wrong pixel's cause and their shares."""
    image = rrb.Spatial2DView
    return rrb.Horizontal(
        image(
            origin=E.left,
            contents=["+ $origin", f"+ {E.why_classes}", f"+ {E.why_markers}", f"+ {E.key(E.why_classes)}"],
            name="why wrong: each wrong pixel's cause, dots a fixed size at any zoom (hover for its name; key below)",
        ),
        rrb.TextDocumentView(origin=E.why_summary, name="causes: shares and rules"),
        column_shares=[3, 1],
        name="Why wrong",
    )


def _world_tab(frame: FrameDiagnostics) -> rrb.Container:
    """The 3D scene and its legend."""
    return rrb.Horizontal(
        scene_view("3D: prediction (image colours); ground truth (cyan tint) off: eye icon", frame),
        rrb.TextDocumentView(origin=E.scene_legend, name="legend"),
        column_shares=[4, 1],
        name="3D",
    )


def _refinement_tab() -> rrb.Container:
    """The sub-pixel refinement: its input, its residual, its output."""
    image = rrb.Spatial2DView
    return rrb.Grid(
        image(origin=E.unrefined, name="before the sub-pixel refinement"),
        image(origin=E.refinement_residual, name="refinement residual (px): blue lowered, red raised; key below"),
        image(origin=E.refined, name="after it (the network's, before its left-right check and fill)"),
        image(origin=E.error_map, name="KITTI error map"),
        grid_columns=2,
        name="Refinement",
    )


def _depth_image(d: np.ndarray, frame: FrameDiagnostics) -> rr.DepthImage:
    """Disparity as a turbo DepthImage over the frame's shared range (0 = no data). float16 (steps
    of 1/16 px at 100 px) halves the size; integer disparities up to 255 are stored as uint8."""
    d = np.where(np.isfinite(d), d, np.float32(0))
    stored = d.astype(np.uint8) if 0 <= d.min() and d.max() <= 255 else None
    if stored is None or not np.array_equal(stored, d):
        stored = d.astype(np.float16)
    return rr.DepthImage(
        stored,
        meter=1.0,
        colormap="turbo",
        depth_range=list(frame.disparity_range),
    )


SCENE_EYE = (-0.2, -0.3, -0.4)  # the first 3-D view's eye, in units of the median depth: left, up, back
CAMERA_SHARE = 0.05  # the camera's frustum and axes: this share of the median depth (a marker, not a wall)


def median_depth(frame: FrameDiagnostics) -> float:
    """The prediction cloud's median depth (10 units for an empty cloud)."""
    return float(np.median(frame.cloud.depth)) if len(frame.cloud) else 10.0


def camera_size(frame: FrameDiagnostics) -> float:
    """Frustum depth and axis length of the camera in the 3-D view, fitted to the scene: a 2 m
    fixed frustum cut through a 4 m Middlebury scene; 5 % of the median depth marks the camera
    at any scale (KITTI: 0.7 m)."""
    return CAMERA_SHARE * median_depth(frame)


def scene_eye(frame: FrameDiagnostics) -> rrb.EyeControls3D:
    """The first 3-D view's eye: SCENE_EYE from the camera, looking at the median depth ahead."""
    z = median_depth(frame)
    return rrb.EyeControls3D(
        position=tuple(float(v * z) for v in SCENE_EYE), look_target=(0.0, 0.0, z), eye_up=(0.0, -1.0, 0.0)
    )


def scene_view(name: str, frame: FrameDiagnostics) -> rrb.Spatial3DView:
    """The 3-D scene as a stakeholder first sees it: from above, behind and left of the left
    camera, looking at the scene's median depth straight ahead (y down), so the cloud reads as
    3-D at once (from the camera itself it is a flat photo) and the camera's frustum is in sight;
    the ground-truth cloud hidden (its eye icon shows it)."""
    return rrb.Spatial3DView(
        origin=E.world,
        name=name,
        eye_controls=scene_eye(frame),
        # The camera's image plane would cover the cloud in front of it: both start hidden (eye icons show them).
        overrides={
            E.cloud_ground_truth: rrb.EntityBehavior(visible=False),
            E.camera_image: rrb.EntityBehavior(visible=False),
        },
        line_grid=rrb.LineGrid3D(visible=False),
    )


LIVE_CLOUDS = "Viser and PLY keep every point"  # what the app keeps beside the .rrd's down-sampled clouds


def scene_legend(frame: FrameDiagnostics, voxel_m: float, kept: str = LIVE_CLOUDS) -> str:
    unit = "m" if frame.calib.is_metric else "units"
    dropped = "".join(f"\n- {reason}: {n} points" for reason, n in frame.cloud_dropped.items() if n)
    return (
        "#### 3-D scene\n\n"
        + (f"**{frame.shown_scale.sentence()}**\n\n" if frame.shown_scale else "")
        + "- **prediction**: the left image's colours\n"
        "- **ground truth**: image colours tinted cyan; hidden at first (eye icon in the view's entity list)\n"
        "- **camera**: the left camera at the origin, x right, y down, z forward (RDF)\n"
        f"- clouds voxel-down-sampled to {voxel_m:.3g} {unit} here ({kept})\n"
        f"- depth limit {frame.max_depth_m:.3g} {unit}\n\n"
        f"**left out of the prediction's cloud**:{dropped or ' nothing'}\n\n"
        f"calibration: {frame.calib.source}"
        + (f"\n\n**warning: {frame.calib_warning}**" if frame.calib_warning else "")
    )


def _points(cloud: PointCloud, voxel_m: float, rgb: np.ndarray | None = None) -> rr.Points3D:
    if rgb is not None:
        cloud = PointCloud(cloud.xyz, rgb, cloud.pixel_index, cloud.image_shape)
    c = voxel_downsample(cloud, voxel_m)
    return rr.Points3D(c.xyz, colors=c.rgb, radii=rr.Radius.ui_points(1.5))


CURVE_MARKERS = (  # (name, colour, height as a share of the curve's): shorter ones stay visible where they coincide
    ("true_disparity", (40, 230, 40), 1.0),
    ("predicted_disparity", (255, 50, 50), 0.85),
    ("best_match", (255, 255, 255), 0.7),
)


def log_curves(rec: rr.RecordingStream, path: str, pixel: PixelCurves) -> None:
    """One pixel's curves as bar charts over full-resolution disparity (px), one per volume, each
    with one-bar markers at the true disparity (green), the prediction (red) and the curve's own
    best match (white), named in the plot's legend; `path/about` says the values in words."""
    best = ", ".join(f"{c.name} {c.best_disparity_px:g}" for c in pixel.curves)
    key = "**green** true" if np.isfinite(pixel.true_disparity) else "(no green: no ground truth here)"
    text = f"**{pixel.summary()}**\n\n{key}, **red** predicted, **white** each volume's best match: {best} px"
    flat = [c.name for c in pixel.curves if c.title != c.name]
    if flat:
        text += f"; {' and '.join(flat)}: {NO_COLOUR}"
    top = max(float(c.disparity_px[-1]) for c in pixel.curves) if pixel.curves else math.inf
    if np.isfinite(pixel.true_disparity) and pixel.true_disparity > top:
        text += f"; the true disparity lies beyond the volumes' range (0-{top:g} px): no match can find it"
    if pixel.reaches_out_of_view:
        text += f"; **grey**: d > x = {pixel.x}, outside the right image (padding)"
    rec.log(f"{path}/about", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))
    for c in pixel.curves:
        base = f"{path}/{c.name}"
        outside = pixel.out_of_view(c)
        inside_values = np.where(outside, 0.0, c.values).astype(np.float32)
        colour = CURVE_COLORS.get(c.name, (220, 220, 220))
        rec.log(base, rr.BarChart(inside_values, abscissa=c.disparity_px, color=colour))
        if outside.any():
            outside_values = np.where(outside, c.values, 0.0).astype(np.float32)
            rec.log(f"{base}/out_of_view", rr.BarChart(outside_values, abscissa=c.disparity_px, color=(90, 90, 90)))
        else:
            rec.log(f"{base}/out_of_view", rr.Clear(recursive=False))
        hi, lo = float(np.nanmax(c.values)), float(np.nanmin(c.values))
        height = hi if hi > 0 else lo
        step = float(c.disparity_px[1] - c.disparity_px[0]) if len(c.disparity_px) > 1 else 1.0
        # An empty bar past the end widens the plot's x range, so its last tick label is not cut off.
        end = float(c.disparity_px[-1]) * 1.08 + 2 * step if len(c.disparity_px) else 1.0
        rec.log(f"{base}/axis_end", rr.BarChart([0.0], abscissa=[end]))
        where = {"true_disparity": pixel.true_disparity, "predicted_disparity": pixel.predicted_disparity}
        where["best_match"] = c.best_disparity_px
        for key, colour, share in CURVE_MARKERS:
            d = where[key]
            if np.isfinite(d):
                bar = rr.BarChart([share * height], abscissa=[d], widths=[0.6 * step], color=colour)
                rec.log(f"{base}/{key}", bar)
            else:
                rec.log(f"{base}/{key}", rr.Clear(recursive=False))


def volume_dim_names(stride: int) -> tuple[str, str, str]:
    """A volume's dimension names as the tensor view's slider and badges show them."""
    return (f"disparity (x {stride} = px)", f"rows (1/{stride})", f"columns (1/{stride})")


def _markers(mask: np.ndarray, colors) -> rr.Points2D:
    """One dot per marked pixel at its centre, a fixed size on screen."""
    ys, xs = np.nonzero(mask)
    return rr.Points2D(np.stack([xs + 0.5, ys + 0.5], 1), colors=colors, radii=MARKER_RADIUS)


def log_mask_debug(rec: rr.RecordingStream, debug: MaskDebug, error_map: np.ndarray | None) -> None:
    """The mask debugger: dots over the mask, the mask's classes over the error map, the per-pixel
    loss, the statistics and the row profile (the paper's figure 3) as bar charts over x."""
    rec.log(E.mask_markers, _markers(debug.mask, [MASK_RGB]))
    p = debug.profile
    W = len(p.x)
    rec.log(
        E.mask_row,
        rr.LineStrips2D(
            [[(0, p.row + 0.5), (W, p.row + 0.5)]],
            colors=[(255, 255, 0)],
            labels=[f"profile row {p.row}" + ("" if debug.mask.any() else ": no discontinuity pixels on this pair")],
            show_labels=True,
            radii=rr.Radius.ui_points(0.75),
        ),
    )
    if error_map is not None:
        rec.log(E.mask_over_error, rr.Image(error_map))
        log_key(rec, E.mask_over_error, error_map.shape[:2], error_legend(KEY_WIDTH_PX))
    rec.log(E.mask_classes, rr.SegmentationImage(debug.classes, opacity=1.0))
    palette = np.array([c for _, _, c in ERROR_CLASSES], np.uint8)[:, :3]
    rec.log(E.mask_class_markers, _markers(debug.classes > 0, palette[debug.classes[debug.classes > 0]]))
    rec.log(E.loss_weight_markers, _markers(debug.mask, [scalar_to_rgb(np.zeros((1, 1)), 0, 1, "viridis")[0, 0]]))
    loss_rgb, loss_span = loss_image(debug.loss, marker_radius(debug.loss.shape[1]))
    rec.log(E.loss, rr.Image(loss_rgb))
    log_key(rec, E.loss, debug.loss.shape, color_bar(KEY_WIDTH_PX, *loss_span, "inferno", "loss"))
    rec.log(
        E.mask_statistics,
        rr.TextDocument(
            f"{debug.markdown()}\n\nprofile row: **{p.row}** ({int(p.marked.sum())} marked, "
            f"{int(p.hidden.sum())} hidden pixels in it)\n\n{MASK_LEGEND}",
            media_type=rr.MediaType.MARKDOWN,
        ),
    )
    y = np.nan_to_num(p.y)
    diff = np.nan_to_num(p.difference)
    marked_height = -max(2.0 * p.eps, 0.1 * float(diff.max(initial=0.0)))
    series = {
        "y": (y, None),
        "y_max": (np.where(p.hidden, np.nan_to_num(p.y_max), 0.0), None),  # full width: Y's bar blends over it
        "eps": (np.full(W, p.eps, np.float32), None),
        "difference_continuous": (np.where(p.hidden, 0.0, diff), None),
        "difference_hidden": (np.where(p.hidden, diff, 0.0), None),
        "marked": (np.where(p.marked, marked_height, 0.0), None),
    }
    for name, (values, widths) in series.items():
        rec.log(
            f"{E.profile}/{name}",
            rr.BarChart(values.astype(np.float32), abscissa=p.x, widths=widths, color=PROFILE_COLORS[name]),
        )
    # An empty bar past the last column widens the x range: the last tick ("1000") is not cut to "100".
    rec.log(f"{E.profile}/axis_end", rr.BarChart([0.0], abscissa=[float(W) * 1.08 + 2.0]))


class RerunSink:
    """Logs frames to one RecordingStream, teed to an .rrd file and/or a gRPC server URL.

    The blueprint is built from the first frame (its volumes, features and curve pixels). Compact
    encodings keep a KITTI pair under 60 MB: volumes uint8, inputs and diagnostic maps raw RGB (the
    .rrd compresses them about as well as PNG would, without the encoding time), PCA features JPEG,
    disparities float16, clouds voxel-down-sampled to `cloud_voxel_m` (None: the frame's fitted
    `voxel_m`; 0: every point; the legend says what is kept beside them: `kept_clouds`).
    """

    def __init__(
        self,
        rrd_path: str | os.PathLike | None = None,
        grpc_url: str | None = None,
        recording_id: str | None = None,
        application_id: str = APPLICATION_ID,
        cloud_voxel_m: float | None = None,
        kept_clouds: str = LIVE_CLOUDS,
    ):
        if rrd_path is None and grpc_url is None:
            raise ValueError("RerunSink needs an .rrd path, a gRPC url or both")
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        self.grpc_url = grpc_url
        self.cloud_voxel_m = cloud_voxel_m
        self.kept_clouds = kept_clouds
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
        self.tmp: Path | None = None
        self.blueprint: rrb.Blueprint | None = None

    def _start(self, frame: FrameDiagnostics) -> None:
        self.blueprint = build_blueprint(frame)
        sinks = []
        if self.rrd_path is not None:
            folder = self.rrd_path.parent
            try:
                folder.mkdir(parents=True, exist_ok=True)
                fd, name = tempfile.mkstemp(prefix=f".{self.rrd_path.stem}.", suffix=".tmp.rrd", dir=folder)
            except OSError as e:
                raise InputError(f"{self.rrd_path}: cannot write here ({e.strerror or e})") from None
            os.close(fd)
            self.tmp = Path(name)
            sinks.append(rr.FileSink(str(self.tmp)))
        if self.grpc_url is not None:
            sinks.append(rr.GrpcSink(self.grpc_url))
        self.rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        self.rec.log(E.world, rr.ViewCoordinates.RDF, static=True)
        self.rec.log(E.mask, rr.AnnotationContext(MASK_CLASSES), static=True)
        self.rec.log(E.inconsistent, rr.AnnotationContext(INCONSISTENT_CLASSES), static=True)
        self.rec.log(E.mask_classes, rr.AnnotationContext(ERROR_CLASSES), static=True)
        self.rec.log(E.why_classes, rr.AnnotationContext(WHY_CLASSES), static=True)
        self.rec.log(
            E.camera, rr.Transform3D(translation=[0.0, 0.0, 0.0]), static=True
        )  # the cloud lives in the camera's frame

    def log_frame(self, index: int, frame: FrameDiagnostics) -> None:
        """Log every stage of one pair at `frame` = index."""
        if self.blueprint is None:
            self._start(frame)
        rec = self.rec
        rec.set_time(TIMELINE, sequence=index)
        H, W = frame.shape
        md = rr.MediaType.MARKDOWN
        rec.log(E.description, rr.TextDocument(frame.description_markdown(), media_type=md))
        rec.log(E.left, rr.Image(frame.left))  # raw: lossless, and encoding a photo as PNG is slow
        rec.log(E.right, rr.Image(frame.right))
        rec.log(
            E.pinhole,
            rr.Pinhole(
                image_from_camera=frame.calib.K,
                resolution=[W, H],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=camera_size(frame),
            ),
        )
        rec.log(E.camera, rr.TransformAxes3D(axis_length=camera_size(frame)))
        rec.log(E.camera_image, rr.Image(frame.left).compress(jpeg_quality=90))
        voxel = frame.voxel_m if self.cloud_voxel_m is None else self.cloud_voxel_m
        rec.log(E.cloud_prediction, _points(frame.cloud, voxel))
        rec.log(E.scene_legend, rr.TextDocument(scene_legend(frame, voxel, self.kept_clouds), media_type=md))
        rec.log(E.prediction, _depth_image(frame.prediction, frame))
        disparity_key = color_bar(KEY_WIDTH_PX, *frame.disparity_range, "turbo", "disparity (px)")
        log_key(rec, E.prediction, frame.shape, disparity_key)
        if frame.ground_truth is not None:
            rec.log(E.ground_truth, _depth_image(frame.ground_truth, frame))
            log_key(rec, E.ground_truth, frame.shape, disparity_key)
            g = frame.cloud_ground_truth
            rec.log(E.cloud_ground_truth, _points(g, voxel, tint(g.rgb)))
        else:
            for path in (E.ground_truth, E.cloud_ground_truth, E.error_map):
                rec.log(path, rr.Clear(recursive=False))
            for path in (E.mask, E.loss_weight, E.mask_over_error, E.loss, E.mask_statistics, E.profile):
                rec.log(path, rr.Clear(recursive=True))
        _log_volumes(rec, frame, disparity_key)
        _log_mask_and_errors(rec, frame, disparity_key)
        _log_refinement(rec, frame, disparity_key)
        _log_why(rec, frame)
        extra = {"mask_pixels": int(frame.mask.sum())} if frame.mask is not None else {"has_ground_truth": False}
        rec.log(E.metrics, rr.AnyValues(**frame.metrics, **extra))
        rec.log(E.metrics_table, rr.TextDocument(frame.metrics_markdown(), media_type=md))
        _log_curves(rec, frame)

    def log(self, index: int, frame: FrameDiagnostics) -> None:
        """`Sink`: `log_frame`."""
        self.log_frame(index, frame)

    def close(self) -> Path | None:
        """`Sink`: `finish_file`."""
        return self.finish_file()

    def finish_file(self) -> Path | None:
        """Finalise the .rrd and rename it into place; a gRPC sink keeps streaming."""
        if self.tmp is None or self.rrd_path is None:
            return None
        self.rec.flush()
        if self.grpc_url is not None:
            self.rec.set_sinks(rr.GrpcSink(self.grpc_url), default_blueprint=self.blueprint)  # drops the file sink
        else:
            self.rec.disconnect()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp made it 0600; give it an ordinary file's mode
        os.replace(self.tmp, self.rrd_path)
        self.tmp = None
        return self.rrd_path

    def abort(self) -> None:
        """Stop logging and remove an unfinished temporary .rrd."""
        try:
            self.rec.disconnect()
        finally:
            if self.tmp is not None:
                self.tmp.unlink(missing_ok=True)
                self.tmp = None


class RerunFiles:
    """The app's Rerun `Sink`: pairs logged to one recording, or one recording per pair
    (`path_of(index)` gives each file; a new file starts with each pair), all teed to `grpc_url`.
    Each pair is logged once (`logged`): a pair picked again in Viser is not logged twice."""

    def __init__(self, path_of, grpc_url: str | None, per_pair: bool = False, cloud_voxel_m: float | None = None):
        self.path_of, self.grpc_url, self.per_pair, self.cloud_voxel_m = path_of, grpc_url, per_pair, cloud_voxel_m
        self.sink: RerunSink | None = None
        self.logged: set[int] = set()
        self.written: list[Path] = []

    def log(self, index: int, frame: FrameDiagnostics) -> None:
        if index in self.logged:
            return
        if self.sink is None or (self.per_pair and self.logged):
            if self.sink is not None:
                self.written.append(self.sink.finish_file())
                self.sink.abort()  # (its file is done; this ends its gRPC stream)
            self.sink = RerunSink(self.path_of(index), self.grpc_url, cloud_voxel_m=self.cloud_voxel_m)
        self.sink.log_frame(index, frame)
        self.logged.add(index)

    def close(self) -> list[Path]:
        """Finalise the current file (a gRPC stream goes on); every file written so far."""
        if self.sink is not None and self.sink.tmp is not None:
            self.written.append(self.sink.finish_file())
        return list(self.written)

    def abort(self) -> None:
        if self.sink is not None:
            self.sink.abort()


# --- Serving ---------------------------------------------------------------------------------


def port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def pick_port(host: str, port: int, what: str, tries: int = 50) -> int:
    """`port` if free on `host`, else the next free one (saying which); 0 = any free port."""
    if port == 0:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((host, 0))
            return s.getsockname()[1]
    for candidate in range(port, port + tries):
        if port_is_free(host, candidate):
            if candidate != port:
                print(f"app: port {port} is in use: {what} uses port {candidate} instead", flush=True)
            return candidate
    raise MscvError(f"ports {port}..{port + tries - 1} on {host} are all in use: pass another port for {what}")


def stop_process(process: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """Terminate a child process, killing it if it has not ended after `timeout_s`."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def connect_host(host: str) -> str:
    """The address a local client uses to reach a server bound to `host`."""
    return "127.0.0.1" if host in ("0.0.0.0", "", "::") else host


def rerun_cli() -> str:
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise MscvError(
            "the Rerun CLI (package rerun_cli, part of rerun-sdk) is missing: pip install rerun-sdk==0.41.0"
        )
    return str(Path(spec.origin).parent / "rerun")


class RerunServer:
    """Rerun's gRPC server and web viewer, as a child process bound to `host`."""

    def __init__(
        self, host: str = "127.0.0.1", grpc_port: int = 9876, web_port: int = 9090, memory_limit: str = "2GiB"
    ):
        self.host = host
        self.grpc_port = pick_port(host, grpc_port, "the Rerun gRPC server")
        self.web_port = pick_port(host, web_port, "the Rerun web viewer")
        if self.web_port == self.grpc_port:
            self.web_port = pick_port(host, self.web_port + 1, "the Rerun web viewer")
        self.log_file = tempfile.TemporaryFile()
        cmd = [
            rerun_cli(),
            "--serve-web",
            "--bind",
            host,
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--server-memory-limit",
            memory_limit,
        ]
        self.process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log_file, stderr=subprocess.STDOUT)
        self._wait_ready()

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{connect_host(self.host)}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        url = urllib.parse.quote(self.grpc_url, safe="")
        return f"http://{connect_host(self.host)}:{self.web_port}/?url={url}"

    def _wait_ready(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        pending = {self.grpc_port, self.web_port}
        while pending and time.monotonic() < deadline:
            if self.process.poll() is not None:
                break
            for port in list(pending):
                with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                    s.settimeout(0.2)
                    if s.connect_ex((connect_host(self.host), port)) == 0:
                        pending.discard(port)
            time.sleep(0.1)
        if pending:
            self.log_file.seek(0)
            tail = self.log_file.read().decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
            self.stop()
            raise MscvError(
                f"the Rerun server did not start on {self.host} ports {self.grpc_port}/{self.web_port}: {tail[0]}"
            )

    def stop(self) -> None:
        stop_process(self.process)
        self.log_file.close()


def _log_volumes(rec, frame: FrameDiagnostics, disparity_key: np.ndarray) -> None:
    """The cost volumes as tensors with their keys, their WTA images, epipolar slices and features."""
    for v in frame.volumes:
        q = v.quantized
        rec.log(
            E.volume(v.name),
            rr.Tensor(q.data, dim_names=volume_dim_names(v.stride), value_range=list(q.value_range)),
        )
        lo, hi = q.real_range
        what = "cost, flipped" if v.polarity == "cost" else "similarity"
        rec.log(E.key_volume(v.name), rr.Image(color_bar(KEY_WIDTH_PX, lo, hi, "viridis", f"{what}: bright = good")))
        rec.log(
            E.volume(v.name),
            rr.AnyValues(
                value_offset=q.offset,
                value_scale=q.scale,
                real_min=lo,
                real_max=hi,
                stride=v.stride,
                polarity=v.polarity,
            ),
        )
    for name, d in frame.wta.items():
        rec.log(E.wta(name), _depth_image(d, frame))
        log_key(rec, E.wta(name), d.shape, disparity_key)
    for name, rgb in frame.epipolar.items():
        rec.log(E.epipolar(name), rr.Image(rgb))  # raw: the .rrd compresses flat maps (+0.1 MB a pair vs PNG)
    for name, rgb in frame.features.items():
        rec.log(E.feature(name), rr.Image(rgb).compress(jpeg_quality=90))


def _log_mask_and_errors(rec, frame: FrameDiagnostics, disparity_key: np.ndarray) -> None:
    """The discontinuity mask and its loss weight, the error map, the left-right check."""
    if frame.mask is not None:
        rec.log(E.mask, rr.SegmentationImage(frame.mask.astype(np.uint8), opacity=0.7))
        rec.log(E.loss_weight, rr.Image(scalar_to_rgb(frame.loss_weight, 1 - frame.loss_lambda, 1.0, "viridis")))
        weight_key = color_bar(KEY_WIDTH_PX, 1 - frame.loss_lambda, 1.0, "viridis", "1 - lambda M")
        log_key(rec, E.loss_weight, frame.shape, weight_key)
    if frame.mask_debug is not None:
        log_mask_debug(rec, frame.mask_debug, frame.error_map)
    if frame.error_map is not None:
        rec.log(E.error_map, rr.Image(frame.error_map))
        log_key(rec, E.error_map, frame.shape, error_legend(KEY_WIDTH_PX))
    if frame.inconsistent is not None:
        rec.log(E.inconsistent, rr.SegmentationImage(frame.inconsistent.astype(np.uint8), opacity=0.6))
        rec.log(E.right_view, _depth_image(frame.right_view, frame))
        log_key(rec, E.right_view, frame.shape, disparity_key)
    else:
        for path in (E.inconsistent, E.right_view):
            rec.log(path, rr.Clear(recursive=False))


def _log_refinement(rec, frame: FrameDiagnostics, disparity_key: np.ndarray) -> None:
    """The sub-pixel refinement's input, output and residual (cleared for a network without one)."""
    if frame.unrefined_disparity is not None and frame.refinement_residual is not None:
        rec.log(E.unrefined, _depth_image(frame.unrefined_disparity, frame))
        log_key(rec, E.unrefined, frame.shape, disparity_key)
        refined = frame.unrefined_disparity + frame.refinement_residual
        rec.log(E.refined, _depth_image(refined, frame))
        log_key(rec, E.refined, frame.shape, disparity_key)
        limit = symmetric_limit(frame.refinement_residual, *RESIDUAL_LIMIT_PX)
        rec.log(E.refinement_residual, rr.Image(diverging_rgb(frame.refinement_residual, limit)))
        residual_key = diverging_key(limit, "refinement residual (px): blue lowered, red raised")
        log_key(rec, E.refinement_residual, frame.shape, residual_key)
    else:
        for path in (E.unrefined, E.refined, E.refinement_residual):
            rec.log(path, rr.Clear(recursive=True))


def _log_why(rec, frame: FrameDiagnostics) -> None:
    """Why wrong: each wrong pixel's cause, as a segmentation and fixed-size dots, and the shares."""
    md = rr.MediaType.MARKDOWN
    if frame.why is not None:
        rec.log(E.why_classes, rr.SegmentationImage((frame.why.causes + 1).astype(np.uint8), opacity=0.8))
        # Dots a fixed size on screen: KITTI's sparse truth leaves each cause a 1-pixel speck at fit-to-window.
        wrong = frame.why.causes >= 0
        palette = np.array(CAUSE_COLORS, np.uint8)
        rec.log(E.why_markers, _markers(wrong, palette[frame.why.causes[wrong]]))
        # Three columns, 1.5 keys wide: under a wide image the key stays a strip, not a second image.
        key = why_key(3 * KEY_WIDTH_PX // 2, frame.why.shown_causes(), columns=3)
        log_key(rec, E.why_classes, frame.shape, key)
        rec.log(E.why_summary, rr.TextDocument(why_markdown(frame.why, frame.dataset), media_type=md))
    else:
        rec.log(E.why_classes, rr.Clear(recursive=True))
        rec.log(E.why_summary, rr.TextDocument(WHY_UNAVAILABLE, media_type=md))


def _log_curves(rec, frame: FrameDiagnostics) -> None:
    """The curve pixels on the left image and each one's cost curves."""
    if frame.curves:
        rec.log(
            E.pixels,
            rr.Points2D(
                [(c.x, c.y) for c in frame.curves],
                # short, so neighbours do not collide; the Cost curves tab says why each was picked
                labels=[f"pixel {i}" for i in range(len(frame.curves))],
                colors=[(255, 255, 0)],
                radii=rr.Radius.ui_points(5.0),
                show_labels=True,
            ),
        )
    for i, c in enumerate(frame.curves):
        log_curves(rec, E.curves(i), c)
