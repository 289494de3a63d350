"""The Viser 3D scene and its GUI (viser 1.1.1).

GUI callbacks only change `ViewState` (under a lock) and mark what is stale; `apply`, called by
the main loop, does the work inside `server.atomic()`. Scene nodes are named after the entity
table (`/world/points/prediction`, `/world/camera`, ...), so both sinks say the same things.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import viser

from mscv_viz.diagnostics.colors import (
    color_bar,
    colorize_disparity,
    diverging_key,
    diverging_rgb,
    error_legend,
    kitti_error_map,
    nice_step,
    scalar_to_rgb,
    swatch_key,
    symmetric_limit,
    tint,
    with_color_bar,
)
from mscv_viz.diagnostics.mask import (
    MaskDebug,
    dilate,
    loss_image,
    loss_range,
    marker_radius,
    mask_debug,
    row_profile,
)
from mscv_viz.diagnostics.why_wrong import CAUSES, pixel_story, why_key
from mscv_viz.errors import MscvError
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.entities import scene_name, stage_title
from mscv_viz.sinks.open3d_sink import CleanupOptions
from mscv_viz.sinks.rerun_sink import connect_host

if TYPE_CHECKING:
    from mscv_viz.diagnostics.frame import FrameDiagnostics, LoggedVolume

log = logging.getLogger(__name__)

COLOR_MODES = ("image", "disparity", "error", "why wrong")
# Viser's client moves the 3-D camera on arrow and WASD keys wherever they are pressed, so a key on
# a focused slider moved the camera too. This stops a key whose target is a GUI control at <body>,
# after the control (React listens at its root, inside <body>) and before the camera's listener
# on the document: an image that fails to load runs it once (a data: URL, no request).
KEY_GUARD_HTML = (
    '<img alt="" src="data:," style="display:none" onerror="if(!window.mscvKeyGuard){window.mscvKeyGuard=1;'
    "document.body.addEventListener('keydown',function(e){var t=e.target;"
    "if(t&&t.closest&&t.closest('input,textarea,select,button,[role=slider],[role=combobox],[role=option]'))"
    'e.stopPropagation();});}">'
)
NO_GT_GREY = (110, 110, 110)
PANEL_WIDTH_PX = 640  # stage images are shrunk to this width for the panel
# Keys are drawn this wide: the panel shows its images about this wide, so their text is ~1:1
# (drawn at 640 px, it was ~6 px text there); under a panel image the key is scaled to its width.
KEY_WIDTH_PX = 360
RESIDUAL_LIMIT_PX = (0.05, 2.0)  # the refinement residual's colour range, +- px: fitted within these (2: its bound)
INCONSISTENT_RGB = (0, 255, 255)  # cyan: pixels the left-right check filled
MASK_RGB = (255, 0, 255)
MASK_VIEWS = ("mask on the left image", "mask only", "mask over the error map", "per-pixel loss", "loss weight")


def mask_image(frame: FrameDiagnostics, debug: MaskDebug, view: str) -> np.ndarray:
    """(H, W, 3) uint8 image of one of MASK_VIEWS, the mask dilated so one pixel stays visible."""
    H, W = frame.shape
    r = marker_radius(W)
    if view == "per-pixel loss":
        return loss_image(debug.loss, r)[0]
    if view == "loss weight":
        weight = np.where(np.isfinite(frame.ground_truth), 1.0 - debug.loss_lambda * debug.mask, np.nan)
        rgb = scalar_to_rgb(weight, 1.0 - debug.loss_lambda, 1.0, "viridis")
        rgb[dilate(debug.mask, r)] = scalar_to_rgb(np.zeros((1, 1)), 0.0, 1.0, "viridis")[0, 0]
        return rgb
    if view == "mask over the error map":
        rgb = frame.error_map.copy() if frame.error_map is not None else np.zeros((H, W, 3), np.uint8)
        rgb[dilate(debug.classes == 1, r)] = (255, 255, 255)
        rgb[dilate(debug.classes == 2, r)] = MASK_RGB
        return rgb
    rgb = np.zeros((H, W, 3), np.uint8) if view == "mask only" else frame.left.copy()
    rgb[dilate(debug.mask, r)] = MASK_RGB
    row = debug.profile.row
    rgb[max(0, row - r // 2) : row + r // 2 + 1, :: 2 * r] = (255, 255, 0)  # the profile row, dotted
    return rgb


def mask_key(debug: MaskDebug, view: str, width: int) -> np.ndarray | None:
    """The colour key drawn under a mask view (None: the view has no colour scale)."""
    if view == "per-pixel loss":
        return color_bar(width, *loss_range(debug.loss), "inferno", "loss")
    if view == "loss weight":
        return color_bar(width, 1.0 - debug.loss_lambda, 1.0, "viridis", "1 - lambda M")
    if view == "mask over the error map":
        return error_legend(width)
    return None


MASK_CAPTIONS = {
    "mask on the left image": "marked pixels magenta (dilated to stay visible); the profile row dotted yellow",
    "mask only": "marked pixels magenta on black; the profile row dotted yellow",
    "mask over the error map": "KITTI error colours; marked and right white, marked and wrong magenta, by the "
    "dataset's rule (the statistics name it)",
    "per-pixel loss": "max(tau, |d_gt - d| (1 - lambda M))^(1/8): inferno, black 1 .. yellow at the labelled pixels' "
    "99th percentile (the key below); each labelled pixel spread over its unlabelled neighbours; slate where the "
    "loss skips the pixel (no ground truth)",
    "loss weight": "1 - lambda M: viridis, purple 1 - lambda (the mask, dilated) .. yellow 1",
}


def stage_images(frame: FrameDiagnostics) -> dict[str, np.ndarray]:
    """Entity path -> (h, w, 3) uint8 RGB of every image stage (volumes excluded: they need an index)."""
    lo, hi = frame.disparity_range
    out = {
        E.left: frame.left,
        E.right: frame.right,
        E.prediction: colorize_disparity(frame.prediction, lo, hi),
    }
    if frame.ground_truth is not None:
        out[E.ground_truth] = colorize_disparity(frame.ground_truth, lo, hi)
    if frame.mask is not None:  # dilated so that one-pixel edges survive the panel's down-scaling
        overlay = frame.left.copy()
        overlay[dilate(frame.mask, marker_radius(frame.shape[1]))] = MASK_RGB
        out[E.mask] = overlay
    if frame.right_view is not None:
        out[E.right_view] = colorize_disparity(frame.right_view, lo, hi)
    if frame.unrefined_disparity is not None and frame.refinement_residual is not None:
        out[E.unrefined] = colorize_disparity(frame.unrefined_disparity, lo, hi)
        limit = symmetric_limit(frame.refinement_residual, *RESIDUAL_LIMIT_PX)
        key = diverging_key(limit, "refinement residual (px): blue lowered, red raised", KEY_WIDTH_PX)
        out[E.refinement_residual] = with_color_bar(diverging_rgb(frame.refinement_residual, limit), key)
    if frame.inconsistent is not None:
        overlay = frame.left.copy()
        overlay[frame.inconsistent] = INCONSISTENT_RGB
        out[E.inconsistent] = overlay
    if frame.loss_weight is not None:
        out[E.loss_weight] = scalar_to_rgb(frame.loss_weight, 1 - frame.loss_lambda, 1.0, "viridis")
    if frame.error_map is not None:
        out[E.error_map] = frame.error_map
    for name, d in frame.wta.items():
        out[E.wta(name)] = colorize_disparity(d, lo, hi)
    for name, rgb in frame.epipolar.items():
        out[E.epipolar(name)] = rgb
    for name, rgb in frame.features.items():
        out[E.feature(name)] = rgb
    return out


@dataclass
class ViewState:
    """What the user asked for. Callbacks write it; only `ViserSink.apply` reads it to act."""

    pair: int = 0
    stage: str = E.left
    disparity_px: float = 0.0
    point_size: float = 0.04
    max_depth: float = 80.0
    color_by: str = "image"
    show_ground_truth: bool = False
    mask_view: str = MASK_VIEWS[0]
    mask_eps: float = 1.0
    mask_lambda: float = 0.5
    mask_row: int | None = None  # None: the row with most mask pixels
    curve_choice: str = ""  # label of the pixel whose curves are shown
    pick_text: str = ""  # "x,y" typed in the GUI
    pick_ray: tuple | None = None  # (origin, direction) of the last click in the 3D view
    save_requests: list = field(default_factory=list)  # clients (or None) that pressed "save PLY"
    # "pair", "frame", "cloud", "style", "frustum", "stage", "mask", "curves", "save"
    dirty: set = field(default_factory=set)


def _scales(data: tuple[np.ndarray, ...]) -> dict:
    """uPlot scales for `data`: a numeric x axis (uPlot's default is time: 0-190 px read
    '12:00am-12:03am') and both ranges explicit. With viser 1.1's client under this page's theme
    uPlot's automatic range stayed at its first data's (x from 0 to 1: two points drawn), so
    every data update sets the ranges again (`_set_plot`)."""
    x = data[0][np.isfinite(data[0])]
    ys = np.concatenate([d[np.isfinite(d)] for d in data[1:]] or [np.zeros(0)])
    x0, x1 = (float(x.min()), float(x.max())) if x.size else (0.0, 1.0)
    y0, y1 = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
    pad = 0.05 * (y1 - y0) if y1 > y0 else 1.0
    return {
        "x": viser.uplot.Scale(time=False, auto=False, range=(x0, x1 if x1 > x0 else x0 + 1.0)),
        "y": viser.uplot.Scale(auto=False, range=(y0 - pad, y1 + pad)),
    }


def _set_plot(handle, data: tuple[np.ndarray, ...]) -> None:
    """New data for a uPlot handle, with its scales' ranges (`_scales`)."""
    handle.data = data
    handle.scales = _scales(data)


def _empty_plot(names: Sequence[str]) -> tuple[tuple[np.ndarray, ...], tuple]:
    """uPlot data and series for an x axis in pixels and the named lines (no data yet)."""
    colours = ("#5aa0ff", "#c8c8c8", "#ff00ff", "#ffa028", "#40e040", "#ff4040")
    series = (viser.uplot.Series(label="x (px)"),) + tuple(
        viser.uplot.Series(label=n, stroke=colours[i % len(colours)], width=1.5) for i, n in enumerate(names)
    )
    return tuple(np.zeros(1) for _ in range(len(names) + 1)), series


def _curve_plot(pixel, curve) -> tuple[tuple[np.ndarray, ...], tuple]:
    """uPlot data and series of one volume's curve at one pixel, spikes from its minimum up to its
    maximum at the true disparity (when there is one), the prediction and the best match."""
    d = curve.disparity_px.astype(np.float64)
    v = curve.values.astype(np.float64)
    lo, hi = float(np.nanmin(v)), float(np.nanmax(v))

    def spike(at: float) -> np.ndarray:
        out = np.full_like(d, lo)
        if math.isfinite(at):
            out[int(np.argmin(np.abs(d - at)))] = hi
        return out

    better = "lower" if curve.polarity == "cost" else "higher"
    true = pixel.true_disparity
    outside = pixel.out_of_view(curve)
    padding = np.where(outside, v, np.nan)  # drawn grey over the curve, as Rerun's bars are
    series = (
        viser.uplot.Series(label="disparity (px)"),
        viser.uplot.Series(label=f"{curve.title} ({better} is better)", stroke="#5aa0ff", width=1.5),
        viser.uplot.Series(
            label=f"true {true:.1f} px" if math.isfinite(true) else "true: no ground truth here",
            stroke="#40e040",
            width=1.0,
        ),
        viser.uplot.Series(label=f"predicted {pixel.predicted_disparity:.1f} px", stroke="#ff4040", width=1.0),
        viser.uplot.Series(label=f"best {curve.best_disparity_px:g} px", stroke="#ffffff", width=1.0),
    )
    data = (d, v, spike(true), spike(pixel.predicted_disparity), spike(curve.best_disparity_px))
    if outside.any():
        label = f"d > x = {pixel.x}: outside the right image (padding)"
        series += (viser.uplot.Series(label=label, stroke="#6e6e6e", width=2.5),)
        data += (padding,)
    return data, series


def _shrink(rgb: np.ndarray, width: int = PANEL_WIDTH_PX) -> np.ndarray:
    if rgb.shape[1] <= width:
        return rgb
    height = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


class ViserSink:
    """A Viser server showing one `FrameDiagnostics` at a time.

    pair_names: the dataset's pairs for the pair selector (one entry in single-pair mode).
    ply_path: where "save PLY" writes, given the shown frame (the file is also sent to the browser).
    client, server: build the GUI and scene for this one browser tab of `server` (`ViserSessions`:
    every tab its own state); without them the sink starts its own server, whose GUI and scene
    every tab shares (tests, `share.py`'s page).
    """

    SHOW = "show"  # how ViserSessions shows a logged item in this view

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        pair_names: Sequence[str] = (),
        ply_path: Callable[[FrameDiagnostics], Path] | None = None,
        cleanup: CleanupOptions | None = None,
        point_size: float | None = None,
        camera_image: bool = False,
        view: str = "camera",
        client: viser.ClientHandle | None = None,
        server: viser.ViserServer | None = None,
    ):
        if (client is None) != (server is None):
            raise ValueError("ViserSink: give both client and server, or neither")
        self.owns_server = server is None
        self.server = server or viser.ViserServer(host=host, port=port, label="mscv_viz", verbose=False)
        self.api = client or self.server  # where the GUI and the scene live: one tab, or every tab
        self.client = client
        self.host, self.requested_port = host, port
        self.port = self.server.get_port()  # viser silently takes port + 1 when the port is busy
        self.pair_names = list(pair_names) or ["(single pair)"]
        self.ply_path = ply_path or (lambda f: Path("outputs") / (f.pair.replace("/", "-") + ".ply"))
        self.cleanup = cleanup or CleanupOptions()
        self.lock = threading.Lock()
        self.fixed_point_size = point_size  # None: each frame's fitted size
        self.camera_image = camera_image  # the left image in the frustum at first (it hides the camera's view)
        self.view = view  # initial view: "camera" (from the left camera) or "overview" (above and behind)
        self.state = ViewState(point_size=point_size or 0.04)
        self.frame: FrameDiagnostics | None = None
        self.pair_index: int | None = None
        self._stage_images: dict[str, np.ndarray] = {}
        self._colors: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        self.cloud_handle = self.gt_handle = self.frustum = self.pick_marker = None
        self.mask_debug: MaskDebug | None = None
        self.picked: dict = {}  # label -> PixelCurves of the pixels picked on this frame
        self.shown_curves = None
        self.stage_paths = {stage_title(E.left): E.left}  # selector title -> entity path
        self.shown_index = np.zeros(0, np.int64)  # cloud points the scene shows (indices into frame.cloud)
        self.api.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=True)
        self.api.scene.set_up_direction("-y")  # camera (RDF) coordinates: y points down
        self._build_gui()
        self.api.gui.add_html(KEY_GUARD_HTML)

    # --- GUI: callbacks only change state ---------------------------------------------------

    def _set(self, dirty: str, **changes) -> None:
        with self.lock:
            for key, value in changes.items():
                setattr(self.state, key, value)
            self.state.dirty.add(dirty)

    def _build_gui(self) -> None:
        gui = self.api.gui
        with gui.add_folder("Pair"):
            self.gui_pair = gui.add_dropdown(
                "pair",
                self.pair_names,
                initial_value=self.pair_names[0],
                disabled=len(self.pair_names) < 2,
                hint="pairs of the dataset",
            )
            self.gui_status = gui.add_markdown("starting...")
        with gui.add_folder("Stage"):
            self.gui_stage = gui.add_dropdown("stage", [stage_title(E.left)], hint="the stage to show")
            self.gui_disparity = gui.add_slider(
                "disparity (px)",
                0,
                190,
                2,
                0,
                disabled=True,
                hint="volumes only: full-resolution disparity, in steps of the volume's stride",
            )
            self.gui_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label=E.left)
            self.gui_caption = gui.add_markdown("")
        with gui.add_folder("Point cloud"):
            self.gui_color = gui.add_dropdown("colour by", COLOR_MODES, initial_value="image")
            self.gui_gt = gui.add_checkbox(
                "ground-truth cloud", False, hint="show the reprojected ground truth (tinted cyan)"
            )
            self.gui_frustum_image = gui.add_checkbox(
                "camera image",
                self.camera_image,
                hint="the left image on the camera's frustum (it hides the view from the camera)",
            )
            self.gui_point_size = gui.add_slider(
                "point size", 0.001, 0.4, 0.001, self.state.point_size, hint="side of a point, scene units (m)"
            )
            self.gui_depth = gui.add_slider("max depth", 1.0, 80.0, 0.5, 80.0, hint="scene units (m)")
            self.gui_legend_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="colour key")
            self.gui_legend = gui.add_markdown("")
            self.gui_save = gui.add_button(
                "save PLY", icon=viser.Icon.DOWNLOAD, hint="write the shown cloud as PLY and download it"
            )
        with gui.add_folder("Discontinuity mask"):
            self.gui_mask_view = gui.add_dropdown("show", MASK_VIEWS, initial_value=MASK_VIEWS[0])
            self.gui_eps = gui.add_slider(
                "eps (px)", 0.25, 8.0, 0.25, 1.0, hint="a pixel is hidden where Ymax - Y > eps (paper III)"
            )
            self.gui_lambda = gui.add_slider(
                "lambda", 0.0, 1.0, 0.05, 0.5, hint="the loss weighs marked pixels by 1 - lambda"
            )
            self.gui_row = gui.add_slider("profile row", 0, 1, 1, 0, hint="image row of the profile plots")
            self.gui_mask_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="mask")
            self.gui_mask_caption = gui.add_markdown("")
            self.gui_mask_stats = gui.add_markdown("(no ground truth)")
            empty_y, empty_m = _empty_plot(("Y = x - D", "Ymax")), _empty_plot(("M = Ymax - Y", "eps", "marked"))
            self.gui_profile_y = gui.add_uplot(*empty_y, title="profile", aspect=2.0, scales=_scales(empty_y[0]))
            self.gui_profile_m = gui.add_uplot(*empty_m, title="M", aspect=2.0, scales=_scales(empty_m[0]))
        with gui.add_folder("Cost curves") as self.gui_curves_folder:
            self.gui_curve_pixel = gui.add_dropdown("pixel", ["(none)"], hint="the default pixels and the picked ones")
            self.gui_pick = gui.add_text(
                "pick x,y", "", hint="type a full-resolution pixel, or click a point of the cloud in the 3D view"
            )
            self.gui_curve_summary = gui.add_markdown("")
        self.curve_plots: list = []
        with gui.add_folder("Metrics"):
            self.gui_metrics = gui.add_markdown("")

        self.gui_pair.on_update(lambda _: self._set("pair", pair=self.pair_names.index(self.gui_pair.value)))
        self.gui_stage.on_update(lambda _: self._set("stage", stage=self.stage_paths.get(self.gui_stage.value, E.left)))
        self.gui_disparity.on_update(lambda _: self._set("stage", disparity_px=float(self.gui_disparity.value)))
        self.gui_color.on_update(lambda _: self._set("cloud", color_by=self.gui_color.value))
        self.gui_gt.on_update(lambda _: self._set("cloud", show_ground_truth=bool(self.gui_gt.value)))
        self.gui_curve_pixel.on_update(lambda _: self._set("curves", curve_choice=self.gui_curve_pixel.value))
        self.gui_pick.on_update(lambda _: self._set("curves", pick_text=self.gui_pick.value))

        @self.api.scene.on_click()
        def _(event) -> None:
            self._set("curves", pick_ray=(tuple(event.ray_origin), tuple(event.ray_direction)))

        self.gui_point_size.on_update(lambda _: self._set("style", point_size=float(self.gui_point_size.value)))
        self.gui_depth.on_update(lambda _: self._set("cloud", max_depth=float(self.gui_depth.value)))
        self.gui_frustum_image.on_update(lambda _: self._set("frustum"))
        self.gui_mask_view.on_update(lambda _: self._set("mask", mask_view=self.gui_mask_view.value))
        self.gui_eps.on_update(lambda _: self._set("mask", mask_eps=float(self.gui_eps.value)))
        self.gui_lambda.on_update(lambda _: self._set("mask", mask_lambda=float(self.gui_lambda.value)))
        self.gui_row.on_update(lambda _: self._set("mask", mask_row=int(self.gui_row.value)))

        @self.gui_save.on_click
        def _(event) -> None:
            with self.lock:
                self.state.save_requests.append(event.client)
                self.state.dirty.add("save")

    # --- Main loop: apply state -------------------------------------------------------------

    def show(self, frame: FrameDiagnostics, pair_index: int = 0) -> None:
        """Make `frame` the shown pair (from the main loop)."""
        self.frame, self.pair_index = frame, pair_index
        self._stage_images = {k: _shrink(v) for k, v in stage_images(frame).items()}
        self._colors = {}
        with self.lock:
            self.state.dirty.add("frame")
        self.apply()

    def _take(self) -> tuple[ViewState, set, list]:
        with self.lock:
            s = self.state
            dirty, saves = set(s.dirty), list(s.save_requests)
            s.dirty.clear()
            s.save_requests.clear()
            return replace(s, dirty=set(), save_requests=[]), dirty, saves

    def apply(self, provider: Callable[[int], FrameDiagnostics] | None = None) -> bool:
        """Apply what changed since the last call; True if anything did. `provider(i)` computes
        pair i when the pair selector asks for one that is not shown."""
        state, dirty, saves = self._take()
        if not dirty and not saves:
            return False
        if "pair" in dirty and state.pair != self.pair_index and provider is not None:
            self.gui_status.content = f"computing **{self.pair_names[state.pair]}** ..."
            try:
                frame = provider(state.pair)
            except MscvError as e:
                self.gui_status.content = f"**error:** {e}"
                return True
            self.show(frame, state.pair)
            return True
        if self.frame is None:
            return True
        with self.api.atomic():
            if "frame" in dirty:
                self._apply_frame()
                state, _, _ = self._take()  # the frame may have reset some controls
            if "frustum" in dirty and "frame" not in dirty:
                self._apply_frustum()
            if dirty & {"frame", "cloud"}:
                self._apply_cloud(state)
            if dirty & {"frame", "style"}:
                for handle in (self.cloud_handle, self.gt_handle):
                    if handle is not None:
                        handle.point_size = state.point_size
            if dirty & {"frame", "stage"}:
                self._apply_stage(state)
            if dirty & {"frame", "mask"}:
                self._apply_mask(state, recompute="frame" not in dirty)
            if dirty & {"frame", "curves"}:
                self._apply_curves(state, new_frame="frame" in dirty)
        for client in saves:
            self._save_ply(client, state)
        return True

    def _apply_frame(self) -> None:
        f = self.frame
        H, W = f.shape
        self.gui_status.content = (
            f"**{f.name}** ({f.method}{', UNTRAINED' if f.untrained else ''})"
            + (f"\n\n{f.shown_scale.sentence()}" if f.shown_scale else "")
            + (f"\n\n{f.calib_warning}" if f.calib_warning else "")
        )
        if self.pair_index is not None and self.gui_pair.value != self.pair_names[self.pair_index]:
            self.gui_pair.value = self.pair_names[self.pair_index]
        stages = list(self._stage_images) + [E.volume(v.name) for v in f.volumes]
        self.stage_paths = {stage_title(p): p for p in stages}
        current = self.gui_stage.value
        self.gui_stage.options = list(self.stage_paths)
        self.gui_stage.value = current if current in self.stage_paths else stage_title(stages[0])
        self.gui_metrics.content = f.metrics_markdown()
        # Sliders fitted to the scene: depth 5 % .. 100 % of its limit, point size 1/10 .. 10x the fitted one.
        far = float(f.max_depth_m)
        step = nice_step(far / 200)
        self.gui_depth.step, self.gui_depth.min, self.gui_depth.max = step, step, far
        self.gui_depth.value = far
        size = self.fixed_point_size or f.point_size_m
        self.gui_point_size.step = nice_step(size / 10)
        self.gui_point_size.min, self.gui_point_size.max = self.gui_point_size.step, 10 * size
        self.gui_point_size.value = size
        self._take()  # those assignments ran the callbacks
        with self.lock:
            self.state.max_depth, self.state.point_size = far, size
        self.gui_gt.disabled = f.cloud_ground_truth is None
        self.gui_gt.label = (
            "ground-truth cloud" if f.cloud_ground_truth is not None else "ground truth: none for this pair"
        )
        self.gui_legend.content = f"{f.scene_summary()}" + (f"\n\n*{f.calib_warning}*" if f.calib_warning else "")
        z = f.cloud.depth
        typical = float(np.median(z)) if len(z) else 10.0
        centre = tuple(float(v) for v in np.median(f.cloud.xyz, axis=0)) if len(z) else (0.0, 0.0, typical)
        self.frustum_scale = max(0.03 * typical, 0.03)  # a marker of the camera, not a frame across the view
        self._apply_frustum()
        if self.view == "camera":  # behind the left camera and above, looking at the scene's middle; far
            # enough back and high enough that the camera's frustum is a small marker low in the view,
            # not a frame across the scene (from 6 x its size behind and 1 x above, it lay across KITTI's near cars)
            eye, target = (0.0, -4.0 * self.frustum_scale, -10.0 * self.frustum_scale), centre
        else:  # "overview": above and behind, the camera and its image in sight (share.py's page)
            eye, target = (0.0, -0.3 * typical, -0.6 * typical), (0.0, 0.0, typical)
        if self.client is None:  # a tab that connects later starts there too
            cam = self.server.initial_camera
            cam.position, cam.look_at, cam.up = eye, target, (0.0, -1.0, 0.0)
        for client in self.clients():
            client.camera.position, client.camera.look_at, client.camera.up_direction = eye, target, (0.0, -1.0, 0.0)

    def _apply_frustum(self) -> None:
        f = self.frame
        H, W = f.shape
        self.frustum = self.api.scene.add_camera_frustum(
            scene_name(E.camera),
            fov=2 * math.atan2(H / 2, f.calib.focal_px),
            aspect=W / H,
            scale=self.frustum_scale,
            image=_shrink(f.left) if self.gui_frustum_image.value else None,
            format="jpeg",
            color=(255, 200, 0),
            thickness=2.0,  # pixels: viser's default, 0.02 world units, is a thick bar on a 2 m scene
            thickness_units="screen",
        )

    def _cloud_colors(self, mode: str) -> tuple[np.ndarray, np.ndarray | None]:
        """Per-point colours of the prediction and ground-truth clouds in colour mode `mode`."""
        if mode in self._colors:
            return self._colors[mode]
        f = self.frame
        gt_cloud = f.cloud_ground_truth
        if mode == "disparity":
            lo, hi = f.disparity_range
            pred = f.cloud.colored_by(colorize_disparity(f.prediction, lo, hi))
            gt = gt_cloud.colored_by(colorize_disparity(f.ground_truth, lo, hi)) if gt_cloud is not None else None
        elif mode == "error" and f.ground_truth is not None:
            err = kitti_error_map(f.prediction, f.ground_truth)
            err[~(err.any(axis=2))] = NO_GT_GREY  # no ground truth near this pixel
            pred = f.cloud.colored_by(err)
            gt = gt_cloud.colored_by(err) if gt_cloud is not None else None
        elif mode == "error":
            pred, gt = np.full_like(f.cloud.rgb, NO_GT_GREY), None
        elif mode == "why wrong":  # each wrong pixel in its cause's colour, the rest dimmed
            classes = f.why.class_rgb(f.left) if f.why is not None else f.left // 3
            pred = f.cloud.colored_by(classes)
            gt = gt_cloud.colored_by(classes) if gt_cloud is not None else None
        else:
            pred, gt = f.cloud.rgb, gt_cloud.rgb if gt_cloud is not None else None
        if gt is not None:
            gt = tint(gt, amount=0.6 if mode == "image" else 0.3)
        self._colors[mode] = (pred, gt)
        return pred, gt

    def _legend_image(self, mode: str) -> np.ndarray:
        f = self.frame
        if mode == "disparity":
            return color_bar(KEY_WIDTH_PX, *f.disparity_range, "turbo", "disparity (px)")
        if mode == "error":
            return error_legend(KEY_WIDTH_PX)
        if mode == "why wrong":
            return why_key(KEY_WIDTH_PX, f.why.shown_causes() if f.why is not None else CAUSES)
        cyan = tuple(int(c) for c in tint(np.full((1, 3), 200, np.uint8))[0])
        return swatch_key([("image colours", (200, 200, 200)), ("ground truth: tinted cyan", cyan)], KEY_WIDTH_PX)

    def _apply_cloud(self, state: ViewState) -> None:
        f = self.frame
        pred_rgb, gt_rgb = self._cloud_colors(state.color_by)
        self.gui_legend_image.image = self._legend_image(state.color_by)
        self.gui_legend_image.label = {
            "image": "colour key",
            "disparity": "disparity colours (px)",
            "error": "KITTI error colours (grey: no ground truth near)",
            "why wrong": "why wrong: each wrong pixel's cause (dimmed: right or no ground truth)",
        }[state.color_by]
        keep = f.cloud.depth <= state.max_depth
        self.shown_index = np.flatnonzero(keep)
        self.cloud_handle = self.api.scene.add_point_cloud(
            scene_name(E.cloud_prediction),
            points=f.cloud.xyz[keep],
            colors=pred_rgb[keep],
            point_size=state.point_size,
            precision="float32",
        )  # float16 bands KITTI depths beyond 32 m
        g = f.cloud_ground_truth
        if g is not None:
            keep_gt = g.depth <= state.max_depth
            self.gt_handle = self.api.scene.add_point_cloud(
                scene_name(E.cloud_ground_truth),
                points=g.xyz[keep_gt],
                colors=gt_rgb[keep_gt],
                point_size=state.point_size,
                precision="float32",
                visible=state.show_ground_truth,
            )
        elif self.gt_handle is not None:
            self.gt_handle.remove()
            self.gt_handle = None

    def _pick_from_ray(self, origin, direction) -> tuple[int, int] | None:
        """Pixel of the shown cloud point nearest (in angle) to a click's ray, None if none is near."""
        handle = self.cloud_handle
        if handle is None or not len(self.shown_index):
            return None
        o, d = np.asarray(origin, np.float64), np.asarray(direction, np.float64)
        d /= np.linalg.norm(d)
        rel = self.frame.cloud.xyz[self.shown_index].astype(np.float64) - o
        t = rel @ d
        ahead = t > 1e-6
        if not ahead.any():
            return None
        sin2 = np.where(ahead, 1.0 - t**2 / np.maximum((rel**2).sum(1), 1e-12), np.inf)
        best = int(np.argmin(sin2))
        if sin2[best] > math.sin(math.radians(2.0)) ** 2:  # nothing within 2 degrees of the click
            return None
        v, u = divmod(int(self.frame.cloud.pixel_index[self.shown_index[best]]), self.frame.shape[1])
        return u, v

    def _apply_curves(self, state: ViewState, new_frame: bool) -> None:
        """The chosen pixel's curves, one uPlot per volume: its values over disparity (px) with
        spikes at the true disparity, the prediction and the volume's best match."""
        f = self.frame
        H, W = f.shape
        if new_frame:
            self.picked = {}
        message = ""
        picked, how = None, "clicked"
        if state.pick_ray is not None:
            picked = self._pick_from_ray(*state.pick_ray)
            message = "" if picked else "no cloud point near that click"
        elif state.pick_text.strip():
            try:
                x, y = (int(v) for v in state.pick_text.split(","))
                picked, how = ((x, y) if 0 <= x < W and 0 <= y < H else None), "typed"
                message = "" if picked else f"({x}, {y}) is outside the {W}x{H} image"
            except ValueError:
                message = f"{state.pick_text!r}: type x,y such as 600,300"
        if picked is not None and self.gui_pick.value != f"{picked[0]},{picked[1]}":
            self.gui_pick.value = f"{picked[0]},{picked[1]}"  # the box says which pixel is shown, not an old one
        with self.lock:
            self.state.pick_ray, self.state.pick_text = None, ""
        choices = {f"{i}: {c.label} {c.kind}": c for i, c in enumerate(f.curves)}
        if picked is not None:
            curves = f.curves_at(*picked, kind=how)
            if curves is None:
                message = "volumes not logged (--no-volumes): only the default pixels have curves"
            else:
                self.picked[f"{how}: {curves.label}"] = curves
        choices.update(self.picked)
        labels = list(choices) or ["(none)"]
        choice = state.curve_choice
        if picked is not None and message == "":
            choice = labels[-1]
        if choice not in choices:
            choice = labels[0]
        self.gui_curve_pixel.options = labels
        if self.gui_curve_pixel.value != choice:
            self.gui_curve_pixel.value = choice
        self._take()  # the assignments above ran the callbacks
        with self.lock:
            self.state.pick_text = ""
        shown = choices.get(choice)
        self.shown_curves = shown
        self._mark_pixel(shown)
        if shown is None:
            self.gui_curve_summary.content = message or "no cost curves for this pair"
            return
        story = self._story(shown) if f.why is not None else ""
        self.gui_curve_summary.content = (
            f"**{shown.summary()}**\n\n"
            + (f"*{message}*\n\n" if message else "")
            + (f"{story}\n\n" if story else "")
            + "spikes: green true, red predicted, white the volume's best match"
            + (
                f"; past d = x = {shown.x} px the match would lie outside the right image (padding)"
                if shown.reaches_out_of_view
                else ""
            )
        )
        for handle in self.curve_plots:
            handle.remove()
        self.curve_plots = []
        with self.gui_curves_folder:
            for c in shown.curves:
                data, series = _curve_plot(shown, c)
                self.curve_plots.append(self.api.gui.add_uplot(data, series, aspect=2.2, scales=_scales(data)))

    def _mark_pixel(self, shown) -> None:
        """A yellow sphere at the 3-D point of the pixel whose curves are shown (none without one)."""
        f = self.frame
        name = scene_name(E.picked)
        d = float(f.prediction[shown.y, shown.x]) if shown is not None else math.nan
        z = f.calib.focal_px * f.calib.baseline_m / (d + f.calib.doffs_px) if d + f.calib.doffs_px > 0 else math.nan
        if not math.isfinite(z):
            if self.pick_marker is not None:
                self.pick_marker.visible = False
            return
        xyz = ((shown.x - f.calib.cx_px) * z / f.calib.focal_px, (shown.y - f.calib.cy_px) * z / f.calib.focal_px, z)
        self.pick_marker = self.api.scene.add_icosphere(
            name, radius=3.0 * max(self.state.point_size, f.point_size_m), color=(255, 230, 0), position=xyz
        )

    def _story(self, shown) -> str:
        """Why the pixel of `shown` (PixelCurves) is wrong, stage by stage (`why_wrong.pixel_story`),
        less its first line: the summary above it says where, true and predicted."""
        f = self.frame
        at = lambda a: float(a[shown.y, shown.x]) if a is not None else math.nan  # noqa: E731
        story = pixel_story(
            f.why, shown, at(f.why_logits_wta), at(f.network_disparity), unrefined_px=at(f.unrefined_disparity)
        ).split("\n")
        return "  \n".join(story[1:])

    def _apply_mask(self, state: ViewState, recompute: bool) -> None:
        """The mask debugger: recompute mask, loss and statistics when eps or lambda changed (the
        frame's own when it was just shown), redraw the chosen view and the row profile."""
        f = self.frame
        if f.ground_truth is None or f.mask_debug is None:
            self.mask_debug = None
            self.gui_mask_stats.content = "(no ground truth: no discontinuity mask)"
            self.gui_mask_image.image = np.zeros((8, 8, 3), np.uint8)
            return
        debug = self.mask_debug if recompute and self.mask_debug is not None else f.mask_debug
        if not recompute:
            with self.lock:  # a new frame: its own eps, lambda and densest row
                self.state.mask_eps, self.state.mask_lambda, self.state.mask_row = (
                    debug.eps,
                    debug.loss_lambda,
                    debug.profile.row,
                )
                state = replace(state, mask_eps=debug.eps, mask_lambda=debug.loss_lambda, mask_row=debug.profile.row)
            self.gui_row.max = f.shape[0] - 1
            for handle, value in (
                (self.gui_eps, debug.eps),
                (self.gui_lambda, debug.loss_lambda),
                (self.gui_row, debug.profile.row),
            ):
                if handle.value != value:
                    handle.value = value
            self._take()  # those assignments ran the callbacks: nothing more to do
        elif (state.mask_eps, state.mask_lambda) != (debug.eps, debug.loss_lambda):
            debug = mask_debug(
                f.prediction, f.ground_truth, state.mask_eps, state.mask_lambda, state.mask_row, rule=debug.rule
            )
        elif state.mask_row is not None and state.mask_row != debug.profile.row:
            debug = replace(debug, profile=row_profile(f.ground_truth, state.mask_row, debug.eps, debug.mask))
        self.mask_debug = debug
        image = _shrink(mask_image(f, debug, state.mask_view))
        key = mask_key(debug, state.mask_view, KEY_WIDTH_PX)
        self.gui_mask_image.image = image if key is None else with_color_bar(image, key)
        self.gui_mask_image.label = state.mask_view
        self.gui_mask_caption.content = MASK_CAPTIONS[state.mask_view]
        p = debug.profile
        self.gui_mask_stats.content = (
            f"{debug.markdown()}\n\nprofile row **{p.row}**: {int(p.marked.sum())} marked, "
            f"{int(p.hidden.sum())} hidden pixels"
        )
        valid = np.isfinite(p.y)
        x = p.x[valid].astype(np.float64)
        diff = p.difference[valid].astype(np.float64)
        top = max(float(diff.max(initial=0.0)), 2.0 * p.eps)
        _set_plot(self.gui_profile_y, (x, p.y[valid].astype(np.float64), p.y_max[valid].astype(np.float64)))
        self.gui_profile_y.title = f"row {p.row}: Y = x - D and its running maximum Ymax (px)"
        _set_plot(self.gui_profile_m, (x, diff, np.full_like(x, p.eps), np.where(p.marked[valid], top, 0.0)))
        self.gui_profile_m.title = f"row {p.row}: M = Ymax - Y; hidden where M > eps; marked pixels (spikes)"

    def _volume(self, path: str) -> LoggedVolume | None:
        for v in self.frame.volumes:
            if E.volume(v.name) == path:
                return v
        return None

    def _apply_stage(self, state: ViewState) -> None:
        volume = self._volume(state.stage)
        self.gui_disparity.disabled = volume is None
        if volume is None:
            image = self._stage_images.get(state.stage, self._stage_images[E.left])
            caption = stage_title(state.stage)
        else:
            D, s = volume.quantized.data.shape[0], volume.stride
            if (self.gui_disparity.max, self.gui_disparity.step) != ((D - 1) * s, s):
                self.gui_disparity.step, self.gui_disparity.max = s, (D - 1) * s
            k = min(max(round(state.disparity_px / s), 0), D - 1)
            lo, hi = volume.quantized.real_range
            what = "cost, flipped" if volume.polarity == "cost" else "similarity"
            key = color_bar(KEY_WIDTH_PX, lo, hi, "viridis", f"{what}: bright = good match")
            image = with_color_bar(_shrink(volume.slice_rgb(k)), key)  # the same strip as Rerun's
            caption = f"{stage_title(state.stage)} at d = {k * s} px (index {k} of {D}); {volume.label}"
        self.gui_image.image = image
        self.gui_image.label = stage_title(state.stage)
        self.gui_caption.content = caption

    def _save_ply(self, client, state: ViewState) -> None:
        from mscv_viz.sinks.open3d_sink import export_cloud

        f = self.frame
        keep = f.cloud.depth <= state.max_depth
        rgb = self._cloud_colors(state.color_by)[0][keep]
        path = Path(self.ply_path(f))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path, n = export_cloud(path, f.cloud.subset(keep), self.cleanup, rgb=rgb)
        except (MscvError, OSError) as e:
            self.gui_status.content = f"**save PLY failed:** {e}"
            return
        self.last_saved = path
        self.gui_status.content = f"saved `{path}` ({n} points)"
        if client is not None:
            # save_immediately: the browser saves the file (without it Viser only shows a link to it)
            client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
            client.add_notification("PLY saved", f"{path} ({n} points)", auto_close_seconds=5.0)

    # --- Serving --------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"http://{connect_host(self.host)}:{self.port}"

    def clients(self) -> list:
        """The browser tabs this sink draws for: its own, or every tab of its server."""
        return [self.client] if self.client is not None else list(self.server.get_clients().values())

    def serve_forever(self, provider: Callable[[int], FrameDiagnostics] | None = None, poll_s: float = 0.05) -> None:
        """Apply state changes until interrupted (Ctrl-C raises KeyboardInterrupt)."""
        while True:
            if not self.apply(provider):
                time.sleep(poll_s)

    def stop(self) -> None:
        if self.owns_server:
            self.server.stop()


class ViserSessions:
    """One Viser server and one view (`view_type`: ViserSink or a subclass) per browser tab, so
    that each person looking has their own pair, stage, eps, colouring and camera: a tab that
    connects gets a view of its own showing what was shown last (`show`, `show_comparison`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, view_type: type = ViserSink, **view_kwargs):
        self.server = viser.ViserServer(host=host, port=port, label="mscv_viz", verbose=False)
        self.host, self.port = host, self.server.get_port()  # viser takes port + 1 when the port is busy
        self.view_type, self.view_kwargs = view_type, view_kwargs
        self.lock = threading.Lock()
        self.views: dict[int, ViserSink] = {}
        self.pending: list[ViserSink] = []  # connected, not yet shown anything (shown by `apply`)
        self.last: tuple[str, object, int] | None = None  # ("show" or "show_comparison", what, pair index)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def _connect(self, client) -> None:
        view = self.view_type(host=self.host, port=self.port, client=client, server=self.server, **self.view_kwargs)
        with self.lock:
            self.views[client.client_id] = view
            self.pending.append(view)

    def _disconnect(self, client) -> None:
        with self.lock:
            view = self.views.pop(client.client_id, None)
            if view in self.pending:
                self.pending.remove(view)

    url = ViserSink.url

    def _each(self, verb: str, what, pair_index: int) -> None:
        self.last = (verb, what, pair_index)
        with self.lock:
            views, self.pending = list(self.views.values()), []
        for view in views:
            getattr(view, verb)(what, pair_index)

    def show(self, frame: FrameDiagnostics, pair_index: int = 0) -> None:
        """Show `frame` in every tab now open and in each that opens later."""
        self._each("show", frame, pair_index)

    def show_comparison(self, comparison, pair_index: int = 0) -> None:
        self._each("show_comparison", comparison, pair_index)

    def log(self, index: int, item) -> None:
        """`Sink`: the first item logged is what every tab shows first (`view_type.SHOW`)."""
        if self.last is None:
            self._each(self.view_type.SHOW, item, index)

    def close(self) -> None:
        """`Sink`: nothing to finish; serving goes on until `stop`."""

    def apply(self, provider: Callable | None = None) -> bool:
        """Each tab's own changes (`ViserSink.apply`); new tabs first shown the last thing shown."""
        with self.lock:
            new, self.pending = self.pending, []
            views = list(self.views.values())
        if self.last is not None:
            verb, what, index = self.last
            for view in new:
                getattr(view, verb)(what, index)
        changed = bool(new)
        for view in views:
            changed |= view.apply(provider)
        return changed

    serve_forever = ViserSink.serve_forever  # the same loop over this `apply`: every tab's changes

    def stop(self) -> None:
        self.server.stop()
