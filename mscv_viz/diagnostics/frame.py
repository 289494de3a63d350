"""The per-pair record every sink reads: `FrameDiagnostics`, with its volumes as `LoggedVolume`,
and the small NumPy derivations that fill some of its fields (`pipeline.Pipeline` builds it).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from mscv_viz.datasets.sample import Calibration
from mscv_viz.diagnostics.colors import scalar_to_rgb
from mscv_viz.diagnostics.cost_curves import CostCurve, PixelCurves
from mscv_viz.diagnostics.mask import MaskDebug, error_rule
from mscv_viz.diagnostics.pointcloud import PointCloud
from mscv_viz.diagnostics.volumes import QuantizedVolume
from mscv_viz.diagnostics.why_wrong import WhyWrong


@dataclass(frozen=True)
class LoggedVolume:
    """A volume as the sinks see it: metadata plus its uint8 copy."""

    name: str
    label: str
    stride: int
    polarity: str
    quantized: QuantizedVolume

    def slice_rgb(self, index: int) -> np.ndarray:
        """(h, w, 3) uint8 colour image of disparity index `index` over the volume's value range."""
        q = self.quantized
        return scalar_to_rgb(q.data[index].astype(np.float32), *q.value_range, "viridis")


@dataclass(frozen=True)
class ShownScale:
    """Why a pair is shown, and scored, smaller than its own size: its disparity range passes the
    method's reach (`Pipeline.fit_range`), and where the picture looks enlarged, smaller still."""

    scale: float
    full_size: tuple[int, int]  # (H, W) of the pair as given
    shown_size: tuple[int, int]  # (H, W) it is shown and scored at
    range_px: float  # its disparity range (--max-disparity, else calib.txt's ndisp)
    reach_px: float  # the farthest the method finds at the size it runs at
    reach_of: str  # whose reach: "the network", or a method's name
    enlarged: float | None = None  # the picture's enlargement, where that set the scale

    def sentence(self) -> str:
        """'shown and scored at 0.25 scale (718 x 496 of 2872 x 1984): its range (292 px) passes ...'"""
        (h, w), (H, W) = self.shown_size, self.full_size
        why = f"its range ({self.range_px:g} px) passes {self.reach_of}'s {self.reach_px:g} px"
        if self.enlarged:
            why += f" and the picture looks enlarged about {self.enlarged:.2g}x"
        return f"shown and scored at {self.scale:.3g} scale ({w} x {h} of {W} x {H}): {why} (docs/range.md)"


@dataclass
class FrameDiagnostics:
    """Everything the sinks show for one pair."""

    name: str
    dataset: str
    method: str
    weights: str
    left: np.ndarray  # (H, W, 3) uint8
    right: np.ndarray
    calib: Calibration
    calib_warning: str | None
    prediction: np.ndarray  # (H, W) float32 pixels, NaN where the method gave none
    ground_truth: np.ndarray | None  # (H, W) float32, NaN = none
    disparity_range: tuple[float, float]  # colour range shared by prediction, truth and WTA images
    volumes: list[LoggedVolume]
    wta: dict[str, np.ndarray]  # volume name -> (h, w) full-resolution pixels
    wta_metrics: dict[str, dict]  # volume name -> {epe, bad_3} against the ground truth
    epipolar_row: int  # full-resolution row of the epipolar slices
    epipolar: dict[str, np.ndarray]  # volume name -> uint8 RGB figure of the slice (volumes.epipolar_figure)
    features: dict[str, np.ndarray]  # stage name -> (h, w, 3) uint8 PCA-to-RGB
    mask: np.ndarray | None  # (H, W) bool discontinuity mask of the ground truth
    loss_weight: np.ndarray | None  # (H, W) float32 1 - lambda * mask, NaN without ground truth
    loss_lambda: float
    error_map: np.ndarray | None  # (H, W, 3) uint8 KITTI devkit colours
    metrics: dict[str, float]
    cloud: PointCloud
    cloud_ground_truth: PointCloud | None
    curves: list[PixelCurves]
    max_depth_m: float  # the clouds' depth limit (fitted to the scene unless one was given)
    timings: dict[str, float] = field(default_factory=dict)
    # (H, W) bool: pixels that failed the model's left-right check and were filled (None: no check)
    inconsistent: np.ndarray | None = None
    # (H, W) float32: the right view's disparity that check compared with, full-res pixels of the right image
    right_view: np.ndarray | None = None
    pair: str = ""  # the pair's name in its dataset (file names of its outputs); default: `name`
    mask_debug: MaskDebug | None = None  # the mask debugger's loss, classes, statistics, row profile
    mask_eps: float = 1.0  # threshold the mask was computed with, pixels
    cloud_dropped: dict[str, int] = field(default_factory=dict)  # reason -> points left out of `cloud`
    point_size_m: float = 0.04  # Viser point size fitted to the scene (the median depth's pixel footprint x 2)
    voxel_m: float = 0.05  # down-sampling cube fitted the same way (the .rrd's clouds)
    why: WhyWrong | None = None  # the cause of each wrong pixel (MSCVNet with ground truth)
    why_logits_wta: np.ndarray | None = None  # (H, W) px: the head's logits' winner, full resolution
    network_disparity: np.ndarray | None = None  # (H, W) px: MSCVNet's own disparity before check and fill
    # config.refinement (`refinement_maps`): the read-out's disparity before the sub-pixel
    # refinement, and what the refinement added (px, bounded by its max_delta_px)
    unrefined_disparity: np.ndarray | None = None  # (H, W) px
    refinement_residual: np.ndarray | None = None  # (H, W) px
    shown_scale: ShownScale | None = None  # set where the pair is shown smaller than its own size

    def __post_init__(self) -> None:
        self.pair = self.pair or self.name
        if self.mask_debug is not None and self.ground_truth is not None:  # errors by the dataset's rule
            self.mask_debug = self.mask_debug.with_rule(error_rule(self.dataset), self.prediction, self.ground_truth)

    def shown_metrics(self) -> dict[str, float]:
        """The metrics a table lists: KITTI 2015's D1 only where it is the dataset's metric (a
        Middlebury or ETH3D table listed d1_all)."""
        kitti = self.dataset in ("kitti2015", "pairs")
        return {k: v for k, v in self.metrics.items() if kitti or not k.startswith("d1_")}

    @property
    def shape(self) -> tuple[int, int]:
        return self.prediction.shape

    def curves_at(self, x: int, y: int, kind: str = "clicked") -> PixelCurves | None:
        """Cost curves of full-resolution pixel (x, y) read from the logged (uint8) volumes: exact
        for census, within half a quantisation step elsewhere. None without logged volumes."""
        if not self.volumes:
            return None
        curves = []
        for v in self.volumes:
            q = v.quantized
            D, h, w = q.data.shape
            column = q.data[:, min(y // v.stride, h - 1), min(x // v.stride, w - 1)].astype(np.float32)
            disparities = np.arange(D, dtype=np.float32) * v.stride
            curves.append(CostCurve(v.name, v.label, v.polarity, disparities, q.offset + q.scale * column))

        def at(d: np.ndarray | None) -> float:
            return float(d[y, x]) if d is not None and np.isfinite(d[y, x]) else math.nan

        return PixelCurves(int(x), int(y), tuple(curves), at(self.ground_truth), at(self.prediction), kind)

    @property
    def untrained(self) -> bool:
        return self.weights == "untrained"

    def description_markdown(self) -> str:
        lines = [f"# {self.name}", "", f"- method: **{self.method}**"]
        if self.method == "mscvnet":
            lines.append(
                f"- weights: `{weights_label(self.weights)}`"
                + (" — **UNTRAINED: disparities are meaningless**" if self.untrained else "")
            )
        c = self.calib
        lines += [
            f"- image: {self.shape[1]} x {self.shape[0]} px"
            + (f", **{self.shown_scale.sentence()}**" if self.shown_scale else ""),
            f"- camera: f = {c.focal_px:.1f} px, c = ({c.cx_px:.1f}, {c.cy_px:.1f}), "
            f"baseline = {c.baseline_m:.4g}"
            f"{' m' if c.is_metric else ' (arbitrary unit)'}, doffs = {c.doffs_px:g} px",
            f"- calibration: {c.source}",
        ]
        if self.calib_warning:
            lines.append(f"- **warning: {self.calib_warning}**")
        lines.append(f"- point clouds clipped at {self.max_depth_m:g} {'m' if c.is_metric else 'units'} depth")
        lines.append(f"- 3-D scene: {self.scene_summary()}")
        return "\n".join(lines)

    def scene_summary(self) -> str:
        """What the cloud shows and what it leaves out, in one line."""
        parts = ", ".join(f"{n} {reason}" for reason, n in self.cloud_dropped.items() if n)
        return f"{len(self.cloud)} points shown; dropped: {parts or 'none'}"

    def metrics_markdown(self) -> str:
        rows = ["| metric | value |", "|---|---|"]
        for key, value in self.shown_metrics().items():
            unit = " px" if key.startswith(("epe", "avgerr", "rms", "avg_")) else ("" if key == "density" else " %")
            rows.append(f"| {key} | {value:.3f}{unit} |")
        if len(rows) == 2:
            rows.append("| (no ground truth) | |")
        if self.shown_scale is not None:
            rows.append(f"| scale | {self.shown_scale.sentence()} |")
        if self.mask is not None:
            rows.append(f"| discontinuity mask | {int(self.mask.sum())} px |")
        if self.inconsistent is not None:
            n = int(self.inconsistent.sum())
            rows.append(f"| left-right check: filled | {n} px ({100 * n / self.inconsistent.size:.1f} %) |")
        out = [f"### {self.name} ({self.method})", "", *rows]
        if self.wta_metrics:
            out += [
                "",
                "#### Winner-take-all of each volume alone",
                "",
                "| volume | EPE px | bad 3 px % |",
                "|---|---|---|",
            ]
            for name, m in self.wta_metrics.items():
                out.append(f"| {name} | {m['epe']:.2f} | {m['bad_3']:.1f} |")
        return "\n".join(out)


def weights_label(weights: str) -> str:
    """How pages and shared files name weights: a name as given ('mscvnet-lite-thin', 'untrained'), a
    file by its folder and name ('site/last.pt'), never by this machine's absolute path."""
    if "/" not in weights and "\\" not in weights:
        return weights
    parts = weights.replace("\\", "/").rstrip("/").split("/")
    return "/".join(parts[-2:])


_ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])(?:[A-Za-z]:)?[/\\](?:[^\s/\\:,;()`'\"]+[/\\])+[^\s/\\:,;()`'\"]*")


def without_absolute_paths(text: str) -> str:
    """`text` with every absolute file path in it shortened to its folder and name
    (`weights_label`): what a shared file may say about where its inputs lay."""
    return _ABSOLUTE_PATH.sub(lambda m: weights_label(m.group(0)), text)


def refinement_maps(stages, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """unrefined_disparity and refinement_residual, (H, W) float32 px, from a network's Stages
    (`disparity_unrefined`, `refinement_residual`: config.refinement); empty without them."""
    H, W = shape
    out = {}
    for field_name, stage in (
        ("unrefined_disparity", "disparity_unrefined"),
        ("refinement_residual", "refinement_residual"),
    ):
        t = getattr(stages, stage, None) if stages is not None else None
        if t is not None:
            out[field_name] = t[0, 0, :H, :W].float().cpu().numpy().astype(np.float32)
    return out


def usable_ground_truth(disparity: np.ndarray | None) -> np.ndarray | None:
    """The ground truth, or None where there is none or it has no finite pixel."""
    return disparity if disparity is not None and np.isfinite(disparity).any() else None


def disparity_range(prediction: np.ndarray, ground_truth: np.ndarray | None) -> tuple[float, float]:
    """(0, hi) colour range of every disparity image of a pair: the ground truth's maximum, else the
    prediction's 99.5th percentile (192 px for an empty prediction); at least 1 px."""
    hi = _finite_max(ground_truth)
    if not np.isfinite(hi):
        finite = prediction[np.isfinite(prediction)]
        hi = float(np.percentile(finite, 99.5)) if finite.size else 192.0
    return 0.0, max(hi, 1.0)


def loss_weight_map(ground_truth: np.ndarray, mask: np.ndarray, loss_lambda: float) -> np.ndarray:
    """(H, W) float32 weight of the training loss, 1 - lambda * mask, NaN without ground truth."""
    return np.where(np.isfinite(ground_truth), 1.0 - loss_lambda * mask, np.nan).astype(np.float32)


def _finite_max(a: np.ndarray | None) -> float:
    if a is None:
        return math.nan
    finite = a[np.isfinite(a)]
    return float(finite.max()) if finite.size else math.nan
