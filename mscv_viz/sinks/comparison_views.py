"""Two methods' records of one pair side by side (`app.py --compare A,B`), in Rerun and Viser.

Rerun: each method's `FrameDiagnostics` is logged by `RerunSink.log_frame` itself, seen through
a `PrefixedStream`, so every entity of the table in `sinks.entities` appears once per method
under `methods/<name>/`; what compares them goes under `compare/`:

| path | Rerun archetype | what |
|---|---|---|
| `methods/<name>/...` | (as `sinks.entities`) | one method's every stage |
| `compare/difference` | Image (raw RGB, key below) | B - A disparity, blue - white - red |
| `compare/error_difference` | Image (raw RGB, key below) | abs(e_B) - abs(e_A): blue where B is closer |
| `compare/who_is_right` | Image (raw RGB, key below) | the who-is-right map in its five colours |
| `compare/who_is_right/classes` | SegmentationImage + AnnotationContext | its classes (WHO_CLASSES), named on hover |
| `compare/why_removed`, `compare/why_added` | Image (raw RGB, key below) | wrong pixels B fixed (in A's cause) |
|  |  | and broke (in B's), over the dimmed left image; white: a method without causes |
| `compare/metrics` | TextDocument (markdown) | both methods' metrics and B - A, the shares, cause changes, WTA |
| `compare/scores` | AnyValues; `/a`, `/b`, `/b_minus_a` Scalars | each pair's metrics on the `frame` timeline |
| `compare/pairs` | TextDocument (markdown) | over a dataset: the per-pair table, B's losses first |

Viser: `ComparisonViserSink` is the ViserSink with a method switch (it shows A's or B's frame,
keeping the camera) and a "difference" colouring of the cloud: the error difference where there
is ground truth, else the disparity difference, with its key in the Compare folder.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mscv_viz.comparison import PRIMARY_METRIC, WHO_CLASSES
from mscv_viz.diagnostics.colors import KEY_WIDTH_PX, swatch_key
from mscv_viz.diagnostics.frame_comparison import WHO_COLORS, FrameComparison
from mscv_viz.diagnostics.why_wrong import CAUSE_COLORS, CAUSES
from mscv_viz.metrics import metric_family
from mscv_viz.sinks import rerun_sink
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.rerun_sink import TIMELINE, RerunSink
from mscv_viz.sinks.viser_sink import COLOR_MODES, NO_GT_GREY, ViserSink

if TYPE_CHECKING:
    from mscv_viz.diagnostics.frame import FrameDiagnostics


@dataclass(frozen=True)
class ComparePaths:
    difference: str = "compare/difference"
    error_difference: str = "compare/error_difference"
    who: str = "compare/who_is_right"
    who_classes: str = "compare/who_is_right/classes"
    metrics: str = "compare/metrics"
    why_removed: str = "compare/why_removed"
    why_added: str = "compare/why_added"
    scores: str = "compare/scores"
    pairs: str = "compare/pairs"

    @staticmethod
    def method(name: str, path: str = "") -> str:
        return f"methods/{name}" + (f"/{path}" if path else "")


C = ComparePaths()


def method_names(label_a: str, label_b: str) -> tuple[str, str]:
    """Entity-path names of two method labels ('checkpoints/x.pt' -> 'checkpoints-x-pt'), distinct."""
    a, b = (re.sub(r"[^A-Za-z0-9_-]+", "-", s).strip("-") or "method" for s in (label_a, label_b))
    return (a, b) if a != b else (f"A-{a}", f"B-{b}")


class PrefixedStream:
    """A RecordingStream whose `log(path, ...)` logs at `prefix/path`; everything else is the stream's
    (`set_sinks` with `blueprint` as the default blueprint, when one is given)."""

    def __init__(self, rec: rr.RecordingStream, prefix: str, blueprint: rrb.Blueprint | None = None):
        self._rec, self.prefix, self.blueprint = rec, prefix.strip("/"), blueprint

    def log(self, path: str, *args, **kwargs) -> None:
        self._rec.log(f"{self.prefix}/{path.strip('/')}", *args, **kwargs)

    def set_sinks(self, *sinks, default_blueprint=None) -> None:
        """The stream's, with `blueprint` (when given) as the default one."""
        self._rec.set_sinks(*sinks, default_blueprint=self.blueprint or default_blueprint)

    def __getattr__(self, name: str):
        return getattr(self._rec, name)


def who_annotations(label_a: str, label_b: str) -> rr.AnnotationContext:
    names = dict(WHO_CLASSES)
    names.update({2: f"only A ({label_a}) right", 3: f"only B ({label_b}) right"})
    return rr.AnnotationContext(
        [(c, names[c], (*WHO_COLORS[c], 0 if c == 0 else 255)) for c in WHO_CLASSES]  # 0: no ground truth, clear
    )


def _scene(method: str, name: str, frame: FrameDiagnostics) -> rrb.Spatial3DView:
    """One method's 3-D scene as rerun_sink.scene_view starts it (above, behind and left of the
    left camera: from the camera itself the cloud is a flat photo), the ground-truth cloud and the
    camera's image plane (it would hide the scene) hidden at first."""
    hidden = (E.cloud_ground_truth, E.camera_image)
    return rrb.Spatial3DView(
        origin=C.method(method, E.world),
        name=name,
        eye_controls=rerun_sink.scene_eye(frame),
        overrides={C.method(method, p): rrb.EntityBehavior(visible=False) for p in hidden},
        line_grid=rrb.LineGrid3D(visible=False),
    )


def comparison_blueprint(
    c: FrameComparison, names: tuple[str, str], dataset: bool = False, active_tab: int = 0
) -> rrb.Blueprint:
    """Tabs: Compare, 3D, Winner-take-all (both MSCVNet), Cost curves, [Pairs], then A's and B's own."""
    image = rrb.Spatial2DView
    m = [lambda p, n=n: C.method(n, p) for n in names]
    title = [f"A ({c.label_a})", f"B ({c.label_b})"]
    compare = rrb.Grid(
        *(image(origin=m[i](E.prediction), name=f"{title[i]}: predicted disparity") for i in (0, 1)),
        image(origin=C.difference, name="B - A disparity"),
        *(image(origin=m[i](E.error_map), name=f"{title[i]}: KITTI error map") for i in (0, 1)),
        image(origin=C.error_difference, name="|e_B| - |e_A|: blue B better, red A better"),
        image(origin=m[0](E.left), contents=["+ $origin"], name="left image"),
        image(origin=C.who, name="who is right"),
        rrb.TextDocumentView(origin=C.metrics, name="metrics of both"),
        grid_columns=3,
        name="Compare",
    )
    world = rrb.Horizontal(
        *(_scene(names[i], f"{title[i]}: point cloud", f) for i, f in enumerate((c.a, c.b))), name="3D"
    )
    tabs = [compare, world]
    if c.removed is not None:
        tabs.append(
            rrb.Horizontal(
                rrb.Vertical(
                    image(origin=C.why_removed, name="errors B removed, in A's cause colours (key below)"),
                    image(
                        origin=C.why_added, name="errors B added, in B's cause colours (key below); white: no causes"
                    ),
                ),
                rrb.TextDocumentView(origin=C.metrics, name="metrics and cause changes"),
                column_shares=[3, 2],
                name="Causes",
            )
        )
    common = [n for n in c.a.wta if n in c.b.wta]
    if common:
        tabs.append(
            rrb.Grid(
                *(image(origin=m[i](E.wta(n)), name=f"{title[i]}: WTA of {n}") for n in common for i in (0, 1)),
                rrb.TextDocumentView(origin=C.metrics, name="metrics and WTA scores"),
                grid_columns=2,
                name="Winner-take-all",
            )
        )

    def curve_column(i: int, f: FrameDiagnostics, k: int) -> rrb.Vertical:
        return rrb.Vertical(
            rrb.TextDocumentView(origin=m[i](f"{E.curves(k)}/about"), name=title[i]),
            *(
                rrb.BarChartView(
                    origin=m[i](f"{E.curves(k)}/{cv.name}"),
                    name=f"{title[i]}: {cv.name} ({'lower' if cv.polarity == 'cost' else 'higher'} is better)",
                    plot_legend=rrb.PlotLegend(visible=False),
                )
                for cv in f.curves[k].curves
            ),
            row_shares=[0.7] + [1.0] * len(f.curves[k].curves),
        )

    pixels = [
        rrb.Horizontal(curve_column(0, c.a, k), curve_column(1, c.b, k), name=f"pixel {k} {c.a.curves[k].label}")
        for k in range(min(len(c.a.curves), len(c.b.curves)))
    ]
    if pixels:
        tabs.append(rrb.Tabs(*pixels, name="Cost curves"))
    if dataset:
        tabs.append(
            rrb.Horizontal(
                rrb.TextDocumentView(origin=C.pairs, name="pairs, B's losses first"),
                rrb.TimeSeriesView(origin=C.scores, name="primary metric per pair (frame timeline)"),
                column_shares=[3, 2],
                name="Pairs",
            )
        )
    for i in (0, 1):
        tabs.append(
            rrb.Grid(
                image(origin=m[i](E.left), contents=["+ $origin", f"+ {m[i](E.pixels)}"], name="left (+ curve pixels)"),
                image(origin=m[i](E.prediction), name="predicted disparity"),
                image(origin=m[i](E.error_map), name="KITTI error map"),
                image(origin=m[i](E.ground_truth), name="ground truth"),
                rrb.TextDocumentView(origin=m[i](E.description), name="about"),
                rrb.TextDocumentView(origin=m[i](E.metrics_table), name="metrics"),
                grid_columns=2,
                name=title[i],
            )
        )
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=active_tab),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


class ComparisonRerunSink(RerunSink):
    """A RerunSink for FrameComparisons: both frames under `methods/<name>/`, the comparison under
    `compare/`, and `comparison_blueprint` as the default blueprint."""

    def __init__(
        self,
        rrd_path: str | os.PathLike | None = None,
        grpc_url: str | None = None,
        labels: tuple[str, str] = ("A", "B"),
        dataset: bool = False,
        **kw,
    ):
        super().__init__(rrd_path, grpc_url, **kw)
        self.labels, self.names, self.dataset = labels, method_names(*labels), dataset

    def _start_comparison(self, c: FrameComparison) -> None:
        # RerunSink._start opens the sinks and logs its static context: run it through A's prefix,
        # with our blueprint in place of its own (one blueprint in the .rrd), then log B's context.
        rec, blueprint = self.rec, comparison_blueprint(c, self.names, self.dataset)
        self.rec = PrefixedStream(rec, C.method(self.names[0]), blueprint)
        try:
            super()._start(c.a)
        finally:
            self.rec = rec
        self.blueprint = blueprint  # finish_file re-sends it to a gRPC sink
        static = PrefixedStream(rec, C.method(self.names[1]))
        static.log(E.world, rr.ViewCoordinates.RDF, static=True)
        static.log(E.mask, rr.AnnotationContext(rerun_sink.MASK_CLASSES), static=True)
        static.log(E.inconsistent, rr.AnnotationContext(rerun_sink.INCONSISTENT_CLASSES), static=True)
        static.log(E.mask_classes, rr.AnnotationContext(rerun_sink.ERROR_CLASSES), static=True)
        static.log(E.camera, rr.Transform3D(translation=[0.0, 0.0, 0.0]), static=True)
        rec.log(C.who_classes, who_annotations(*self.labels), static=True)
        rec.log(f"{C.scores}/a", rr.SeriesLines(names=[f"A {self.labels[0]}"]), static=True)
        rec.log(f"{C.scores}/b", rr.SeriesLines(names=[f"B {self.labels[1]}"], colors=[(255, 150, 20)]), static=True)
        rec.log(f"{C.scores}/b_minus_a", rr.SeriesLines(names=["B - A"], colors=[(220, 30, 30)]), static=True)

    def log_comparison(self, index: int, c: FrameComparison) -> None:
        """Log both frames and their comparison at `frame` = index."""
        if self.blueprint is None:
            self._start_comparison(c)
        rec = self.rec
        for name, frame in zip(self.names, (c.a, c.b)):
            self.rec = PrefixedStream(rec, C.method(name))
            try:
                self.log_frame(index, frame)
            finally:
                self.rec = rec
        rec.set_time(TIMELINE, sequence=index)
        rec.log(C.difference, rr.Image(c.difference_rgb()))
        for path, rgb in ((C.error_difference, c.error_difference_rgb()), (C.who, c.who_rgb())):
            rec.log(path, rr.Image(rgb) if rgb is not None else rr.Clear(recursive=True))
        if c.who is not None:
            rec.log(C.who_classes, rr.SegmentationImage(c.who, opacity=1.0))
        for path, which in ((C.why_removed, "removed"), (C.why_added, "added")):
            rgb = c.cause_changes_rgb(which)
            rec.log(path, rr.Image(rgb) if rgb is not None else rr.Clear(recursive=True))
            if rgb is not None:  # the cause colours' key under each map (the pairs' own Why wrong tabs are A's and B's)
                rerun_sink.log_key(rec, path, rgb.shape[:2], cause_changes_key(c))
        wta = c.wta_markdown()
        text = c.metrics_markdown() + (f"\n\n#### Winner-take-all of each volume alone\n\n{wta}" if wta else "")
        rec.log(C.metrics, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))
        a, b = c.a.metrics, c.b.metrics
        values = {f"a_{k}": v for k, v in a.items()} | {f"b_{k}": v for k, v in b.items()}
        values |= {f"b_minus_a_{k}": b[k] - a[k] for k in a if k in b}
        rec.log(C.scores, rr.AnyValues(**values) if values else rr.AnyValues(has_ground_truth=False))
        key = PRIMARY_METRIC[metric_family(c.a.dataset)]
        if key in a and key in b:
            rec.log(f"{C.scores}/a", rr.Scalars(a[key]))
            rec.log(f"{C.scores}/b", rr.Scalars(b[key]))
            rec.log(f"{C.scores}/b_minus_a", rr.Scalars(b[key] - a[key]))

    def log(self, index: int, c: FrameComparison) -> None:
        """`Sink`: `log_comparison`."""
        self.log_comparison(index, c)

    def log_pairs(self, markdown: str) -> None:
        """The per-pair table over a dataset (static: it covers every frame)."""
        self.rec.log(C.pairs, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def cause_changes_key(c: FrameComparison) -> np.ndarray:
    """The key of the Causes tab's maps: the causes either method can have, and white for a method
    without causes."""
    shown = [cause for f in (c.a, c.b) if f.why is not None for cause in f.why.shown_causes()]
    entries = [(cause, CAUSE_COLORS[i]) for i, cause in enumerate(CAUSES) if cause in shown]
    return swatch_key([*entries, ("unknown (no stages)", (255, 255, 255))], KEY_WIDTH_PX)


def difference_colours(c: FrameComparison, frame: FrameDiagnostics) -> tuple[np.ndarray, np.ndarray, str]:
    """(H, W, 3) colours of the cloud's "difference" mode, their key (640 px wide) and what they
    show: the error difference where there is ground truth (grey without), else the disparity
    difference."""
    H = frame.shape[0]
    if c.error_difference is not None:
        rgb = c.error_difference_rgb()[:H].copy()
        rgb[~np.isfinite(c.error_difference)] = NO_GT_GREY
        return (
            rgb,
            c.error_difference_key(),
            "|e_B| - |e_A| (px): blue B closer to the truth, red A; grey no ground truth",
        )
    return (
        c.difference_rgb()[:H],
        c.difference_key(),
        "B - A disparity (px): blue B lower, red B higher (no ground truth)",
    )


class ComparisonViserSink(ViserSink):
    """ViserSink showing one FrameComparison: a method switch (A's or B's frame, the camera kept)
    and a "difference" colour mode of the cloud. `show_comparison` makes a comparison the shown
    one; `serve_forever(provider)` takes a provider of FrameComparisons."""

    SHOW = "show_comparison"

    def __init__(self, *args, labels: tuple[str, str] = ("A", "B"), **kwargs):
        super().__init__(*args, **kwargs)
        self.labels = labels
        self.comparison: FrameComparison | None = None
        self.method_index = 0
        self._keep_camera = False
        gui = self.api.gui
        with gui.add_folder("Compare", order=-1.0):
            self.gui_method = gui.add_dropdown(
                "method", [f"A: {labels[0]}", f"B: {labels[1]}"], hint="whose frame the scene and the panels show"
            )
            self.gui_difference_key = gui.add_image(
                np.zeros((8, 8, 3), np.uint8), label="difference colours", visible=False
            )
            self.gui_compare = gui.add_markdown("")
        with gui.add_folder("Causes B removed and added", order=-0.9, expand_by_default=False):
            self.gui_causes = gui.add_markdown("")
        self.gui_color.options = (*COLOR_MODES, "difference")
        self.method_choice = self.gui_method.value
        self.gui_method.on_update(lambda _: self._choose(self.gui_method.value))

    def _show_metrics(self, c: FrameComparison) -> None:
        self.gui_compare.content = c.metrics_markdown(causes=False)
        self.gui_causes.content = (
            c.cause_changes_markdown() or "(no causes: neither method has MSCVNet's stages, or no ground truth)"
        )

    def _choose(self, choice: str) -> None:
        with self.lock:
            self.method_choice = choice
            self.state.dirty.add("method")

    def shown_frame(self) -> FrameDiagnostics:
        c = self.comparison
        return c.a if self.method_index == 0 else c.b

    def show_comparison(self, c: FrameComparison, pair_index: int = 0) -> None:
        self.comparison = c
        self._show_metrics(c)
        self.show(self.shown_frame(), pair_index)

    def apply(self, provider: Callable[[int], FrameComparison] | None = None) -> bool:
        with self.lock:
            switch = "method" in self.state.dirty
            self.state.dirty.discard("method")
            choice = self.method_choice
        if switch and self.comparison is not None:
            index = list(self.gui_method.options).index(choice)
            if index != self.method_index:
                self.method_index, self._keep_camera = index, True
                try:
                    self.show(self.shown_frame(), self.pair_index)
                finally:
                    self._keep_camera = False
                return True

        def frame_of(i: int) -> FrameDiagnostics:  # the pair selector asks for a new comparison
            self.comparison = provider(i)
            self._show_metrics(self.comparison)
            return self.shown_frame()

        return super().apply(frame_of if provider is not None else None) or switch

    def _apply_frame(self) -> None:
        cameras = {}
        if self._keep_camera:  # flipping A / B compares them from the same viewpoint
            cameras = {
                cl.client_id: (cl.camera.position, cl.camera.look_at, cl.camera.up_direction) for cl in self.clients()
            }
        super()._apply_frame()
        self.gui_status.content = f"showing **{self.gui_method.value}**: {self.gui_status.content}"
        for client in self.clients():
            if client.client_id in cameras:
                client.camera.position, client.camera.look_at, client.camera.up_direction = cameras[client.client_id]

    def _cloud_colors(self, mode: str) -> tuple[np.ndarray, np.ndarray | None]:
        if mode != "difference" or self.comparison is None:
            return super()._cloud_colors(mode if mode != "difference" else "image")
        if mode not in self._colors:
            f = self.frame
            rgb, _, _ = difference_colours(self.comparison, f)
            g = f.cloud_ground_truth
            self._colors[mode] = (f.cloud.colored_by(rgb), g.colored_by(rgb) if g is not None else None)
        return self._colors[mode]

    def _apply_cloud(self, state) -> None:
        difference = state.color_by == "difference" and self.comparison is not None
        self.gui_difference_key.visible = difference
        super()._apply_cloud(replace(state, color_by="image") if state.color_by == "difference" else state)
        if not difference:
            return
        # The base drew the geometry in image colours; the difference colours replace them.
        pred, gt = self._cloud_colors("difference")
        self.cloud_handle.colors = pred[self.shown_index]
        g = self.frame.cloud_ground_truth
        if self.gt_handle is not None and g is not None and gt is not None:
            self.gt_handle.colors = gt[g.depth <= state.max_depth]
        _, key, label = difference_colours(self.comparison, self.frame)
        self.gui_difference_key.image = key
        self.gui_difference_key.label = label
        self.gui_legend_image.image = key  # the Scene folder's key names the colours shown, not image colours
        self.gui_legend_image.label = label
