"""The pipeline behind `app.py`: run a method on a StereoSample, compute every diagnostic, and hand
the result (a `FrameDiagnostics`) to the sinks (Rerun, Viser, Open3D).

This module imports no viewer package itself; the sinks do, when the app asks for them.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from mscv_viz.datasets.sample import Calibration, StereoSample
from mscv_viz.diagnostics.colors import colorize_disparity, kitti_error_map, pca_rgb, scalar_to_rgb
from mscv_viz.diagnostics.cost_curves import PixelCurves, default_pixels, pixel_cost_curves, worst_pixels
from mscv_viz.diagnostics.pointcloud import PointCloud, disparity_to_points
from mscv_viz.diagnostics.volumes import (
    QuantizedVolume,
    Volume,
    epipolar_rgb,
    quantize,
    sgbm_volumes,
    upsample_nearest,
    volumes_from_stages,
    wta_disparity,
)
from mscv_viz.errors import InputError
from mscv_viz.metrics import METRIC_FAMILIES, evaluate_pair, pairs_metrics
from mscv_viz.ops.discontinuity import discontinuity_mask
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.entities import FEATURE_STAGES

log = logging.getLogger(__name__)

VIEWER_METHODS = ("mscvnet", "sgbm", "sgbm3way", "sgbm-filtered")


@dataclass(frozen=True)
class ViewerOptions:
    """What the viewer computes for each pair. app.py maps its flags onto these fields."""

    method: str = "mscvnet"  # mscvnet, sgbm, sgbm3way or sgbm-filtered
    weights: str | None = None  # checkpoint; None = shipped weights; "untrained" = random
    device: str = "cpu"  # torch device for MSCVNet
    precision: str = "auto"  # MSCVNet arithmetic: auto, bf16 or fp32
    pixels: tuple[tuple[int, int], ...] = ()  # cost-curve pixels (x, y); empty = the worst errors
    num_pixels: int = 3  # how many worst-error pixels when `pixels` is empty
    max_depth_m: float = 80.0  # point clouds drop points farther than this
    cloud_filled: bool = False  # also reproject pixels MSCVNet's left-right check filled (guesses)
    log_volumes: bool = True  # keep (quantised) volumes for the sinks; False saves ~45 MB per KITTI pair
    loss_lambda: float = 0.5  # the loss weight map shows 1 - lambda * mask
    mask_eps: float = 1.0  # discontinuity mask threshold, pixels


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
    epipolar: dict[str, np.ndarray]  # volume name -> (D, w, 3) uint8
    features: dict[str, np.ndarray]  # stage name -> (h, w, 3) uint8 PCA-to-RGB
    mask: np.ndarray | None  # (H, W) bool discontinuity mask of the ground truth
    loss_weight: np.ndarray | None  # (H, W) float32 1 - lambda * mask, NaN without ground truth
    loss_lambda: float
    error_map: np.ndarray | None  # (H, W, 3) uint8 KITTI devkit colours
    metrics: dict[str, float]
    cloud: PointCloud
    cloud_ground_truth: PointCloud | None
    curves: list[PixelCurves]
    max_depth_m: float
    timings: dict[str, float] = field(default_factory=dict)
    # (H, W) bool: pixels that failed the model's left-right check and were filled (None: no check)
    inconsistent: np.ndarray | None = None
    # (H, W) float32: the right view's disparity that check compared with, full-res pixels of the right image
    right_view: np.ndarray | None = None
    pair: str = ""  # the pair's name in its dataset (file names of its outputs); default: `name`

    def __post_init__(self) -> None:
        self.pair = self.pair or self.name

    @property
    def shape(self) -> tuple[int, int]:
        return self.prediction.shape

    @property
    def untrained(self) -> bool:
        return self.weights == "untrained"

    def description_markdown(self) -> str:
        lines = [f"# {self.name}", "", f"- method: **{self.method}**"]
        if self.method == "mscvnet":
            lines.append(
                f"- weights: `{self.weights}`"
                + (" — **UNTRAINED: disparities are meaningless**" if self.untrained else "")
            )
        c = self.calib
        lines += [
            f"- image: {self.shape[1]} x {self.shape[0]} px",
            f"- camera: f = {c.focal_px:.1f} px, c = ({c.cx_px:.1f}, {c.cy_px:.1f}), "
            f"baseline = {c.baseline_m:.4g}"
            f"{' m' if c.is_metric else ' (arbitrary unit)'}, doffs = {c.doffs_px:g} px",
            f"- calibration: {c.source}",
        ]
        if self.calib_warning:
            lines.append(f"- **warning: {self.calib_warning}**")
        lines.append(
            f"- point clouds clipped at {self.max_depth_m:g} {'m' if c.is_metric else 'units'} depth"
        )
        return "\n".join(lines)

    def metrics_markdown(self) -> str:
        rows = ["| metric | value |", "|---|---|"]
        for key, value in self.metrics.items():
            unit = (
                " px"
                if key.startswith(("epe", "avgerr", "rms", "avg_"))
                else ("" if key == "density" else " %")
            )
            rows.append(f"| {key} | {value:.3f}{unit} |")
        if len(rows) == 2:
            rows.append("| (no ground truth) | |")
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

    def stage_images(self) -> dict[str, np.ndarray]:
        """Entity path -> (h, w, 3) uint8 RGB of every image stage (volumes excluded: they need an index)."""
        lo, hi = self.disparity_range
        out = {
            E.left: self.left,
            E.right: self.right,
            E.prediction: colorize_disparity(self.prediction, lo, hi),
        }
        if self.ground_truth is not None:
            out[E.ground_truth] = colorize_disparity(self.ground_truth, lo, hi)
        if self.mask is not None:  # dilated 3x3 so that one-pixel edges survive the panel's down-scaling
            overlay = self.left.copy()
            overlay[cv2.dilate(self.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0] = (255, 0, 255)
            out[E.mask] = overlay
        if self.right_view is not None:
            out[E.right_view] = colorize_disparity(self.right_view, lo, hi)
        if self.inconsistent is not None:
            overlay = self.left.copy()
            overlay[self.inconsistent] = INCONSISTENT_RGB
            out[E.inconsistent] = overlay
        if self.loss_weight is not None:
            out[E.loss_weight] = scalar_to_rgb(self.loss_weight, 1 - self.loss_lambda, 1.0, "viridis")
        if self.error_map is not None:
            out[E.error_map] = self.error_map
        for name, d in self.wta.items():
            out[E.wta(name)] = colorize_disparity(d, lo, hi)
        for name, rgb in self.epipolar.items():
            out[E.epipolar(name)] = rgb
        for name, rgb in self.features.items():
            out[E.feature(name)] = rgb
        return out


INCONSISTENT_RGB = (0, 255, 255)  # cyan: pixels the left-right check filled


def parse_pixel(text: str) -> tuple[int, int]:
    """'X,Y' -> (x, y) integers; InputError otherwise."""
    try:
        x, y = (int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--pixel {text!r}: expected X,Y integers such as 600,300") from None
    return x, y


def _finite_max(a: np.ndarray | None) -> float:
    if a is None:
        return math.nan
    finite = a[np.isfinite(a)]
    return float(finite.max()) if finite.size else math.nan


@dataclass
class MethodResult:
    """What one method gives the pipeline for a pair."""

    prediction: np.ndarray  # (H, W) float32 pixels, NaN where the method gave none
    volumes: list[Volume]
    features: dict[str, np.ndarray] = field(default_factory=dict)  # stage name -> (h, w, 3) PCA RGB
    inconsistent: np.ndarray | None = None  # (H, W) bool: failed MSCVNet's left-right check, filled
    right_view: np.ndarray | None = None  # (H, W) right view's disparity that check compared with
    views_s: float = 0.0  # seconds spent turning the stages into volume slices and feature images


class Pipeline:
    """Runs one method on samples and computes their diagnostics. The model is loaded once."""

    def __init__(self, options: ViewerOptions | None = None):
        self.options = opt = options or ViewerOptions()
        if opt.method not in VIEWER_METHODS:
            raise InputError(f"unknown method {opt.method!r}; choose one of {', '.join(VIEWER_METHODS)}")
        self.model = None
        self.weights = "-"
        if opt.method == "mscvnet":
            from mscv_viz.inference import UNTRAINED, load_model

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # load_model also logs its untrained warning
                self.model = load_model(opt.weights, opt.device)
            self.weights = str(getattr(self.model, "provenance", {}).get("weights", opt.weights or UNTRAINED))

    def _run_method(self, sample: StereoSample) -> MethodResult:
        opt = self.options
        if opt.method == "mscvnet":
            from mscv_viz.inference import disparity_to_numpy, run_model

            out = run_model(
                self.model, sample.left, sample.right, return_stages=True, precision=opt.precision
            )
            stages = out.stages
            t0 = time.perf_counter()
            result = MethodResult(disparity_to_numpy(out, fill=True), volumes_from_stages(stages))
            if out.consistent is not None:
                H, W = result.prediction.shape
                right = stages.disparity_right_s2[0, 0].float().cpu().numpy()
                result.inconsistent = ~out.consistent[0, 0].cpu().numpy()
                result.right_view = 2.0 * np.repeat(np.repeat(right, 2, 0), 2, 1)[:H, :W]
            for name in FEATURE_STAGES:
                t = getattr(stages, name)
                if t is not None:
                    result.features[name] = pca_rgb(t[0].float().cpu().numpy())
            result.views_s = time.perf_counter() - t0
            return result
        from mscv_viz.baselines.sgbm import sgbm_disparity

        prediction = sgbm_disparity(sample.left, sample.right, mode=opt.method)
        return MethodResult(prediction, sgbm_volumes(sample.left, sample.right))

    def check_pixels(self, shape: tuple[int, int]) -> None:
        """InputError for a requested cost-curve pixel outside an image of `shape` (H, W)."""
        H, W = shape
        for x, y in self.options.pixels:
            if not (0 <= x < W and 0 <= y < H):
                raise InputError(
                    f"--pixel {x},{y}: outside the {W}x{H} image (x in 0..{W - 1}, y in 0..{H - 1})"
                )

    def _pixels(self, prediction: np.ndarray, gt: np.ndarray | None) -> list[tuple[int, int]]:
        opt = self.options
        H, W = prediction.shape
        if opt.pixels:
            return list(opt.pixels)
        if gt is not None:
            chosen = worst_pixels(prediction, gt, opt.num_pixels)
            if chosen:
                return chosen
        return default_pixels((H, W), opt.num_pixels)

    def run(self, sample: StereoSample, dataset: str = "pairs") -> FrameDiagnostics:
        opt = self.options
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        H, W = sample.shape
        self.check_pixels((H, W))
        calib, calib_warning = sample.calib, None
        if calib is None:
            calib = Calibration.default(W, H)
            calib_warning = f"{sample.name} has no calibration: using the {calib.source}"
            log.warning(calib_warning)

        result = self._run_method(sample)
        prediction, volumes = result.prediction, result.volumes
        timings["method"] = time.perf_counter() - t0 - result.views_s
        timings["views"] = result.views_s

        t = time.perf_counter()
        gt = sample.disparity
        if gt is not None and not np.isfinite(gt).any():
            gt = None
        family = dataset if dataset in METRIC_FAMILIES or dataset.startswith("middlebury") else "pairs"
        metrics: dict[str, float] = {}
        mask = loss_weight = error_map = None
        if gt is not None:
            raw = {**pairs_metrics(prediction, gt), **evaluate_pair(family, prediction, sample)}
            metrics = {
                k: float(v)
                for k, v in raw.items()
                if v is not None and np.isfinite(v) and not k.endswith(("_outliers", "_valid"))
            }
            mask = discontinuity_mask(torch.from_numpy(np.ascontiguousarray(gt)), opt.mask_eps).numpy()
            loss_weight = np.where(np.isfinite(gt), 1.0 - opt.loss_lambda * mask, np.nan).astype(np.float32)
            error_map = kitti_error_map(prediction, gt, sample.disparity_noc)
        timings["metrics"] = time.perf_counter() - t

        t = time.perf_counter()
        hi = _finite_max(gt)
        if not np.isfinite(hi):
            finite = prediction[np.isfinite(prediction)]
            hi = float(np.percentile(finite, 99.5)) if finite.size else 192.0
        disparity_range = (0.0, max(hi, 1.0))
        wta, wta_metrics, epipolar = {}, {}, {}
        pixels = self._pixels(prediction, gt)
        row = pixels[0][1] if pixels else H // 2  # the epipolar slices show the first curve pixel's row
        for v in volumes:
            wta[v.name] = wta_disparity(v)
            if gt is not None:
                m = pairs_metrics(upsample_nearest(wta[v.name], v.stride, (H, W)), gt)
                wta_metrics[v.name] = {"epe": m["epe"], "bad_3": m["bad_3"]}
            epipolar[v.name] = epipolar_rgb(v, row // v.stride, gt, prediction)
        curves = [pixel_cost_curves(volumes, x, y, prediction, gt) for x, y in pixels]
        logged = (
            [LoggedVolume(v.name, v.label, v.stride, v.polarity, quantize(v)) for v in volumes]
            if opt.log_volumes
            else []
        )
        del volumes
        timings["volumes"] = time.perf_counter() - t

        t = time.perf_counter()
        # The filled pixels are extrapolations (occlusions, the left border, sky): streaks in 3-D.
        reprojected = prediction
        if result.inconsistent is not None and not opt.cloud_filled:
            reprojected = np.where(result.inconsistent, np.nan, prediction)
        cloud = disparity_to_points(reprojected, calib, sample.left, opt.max_depth_m)
        cloud_gt = disparity_to_points(gt, calib, sample.left, opt.max_depth_m) if gt is not None else None
        timings["clouds"] = time.perf_counter() - t
        return FrameDiagnostics(
            name=sample.name,
            dataset=family,
            method=opt.method,
            weights=self.weights,
            left=sample.left,
            right=sample.right,
            calib=calib,
            calib_warning=calib_warning,
            prediction=prediction,
            ground_truth=gt,
            disparity_range=disparity_range,
            volumes=logged,
            wta=wta,
            wta_metrics=wta_metrics,
            epipolar_row=row,
            epipolar=epipolar,
            features=result.features,
            mask=mask,
            loss_weight=loss_weight,
            loss_lambda=opt.loss_lambda,
            error_map=error_map,
            metrics=metrics,
            cloud=cloud,
            cloud_ground_truth=cloud_gt,
            curves=curves,
            max_depth_m=opt.max_depth_m,
            timings=timings,
            inconsistent=result.inconsistent,
            right_view=result.right_view,
        )


def crop_sample(sample: StereoSample, height: int, width: int) -> StereoSample:
    """The bottom-centre height x width window of a sample (calibration's principal point moved
    with it), for fast previews: KITTI's ground truth lies in the lower part of the image."""
    H, W = sample.shape
    if not (16 <= height <= H and 16 <= width <= W):
        raise InputError(
            f"--crop {height}x{width}: must lie within the {H}x{W} image (and be at least 16x16)"
        )
    y0, x0 = H - height, (W - width) // 2

    def cut(a):
        return None if a is None else np.ascontiguousarray(a[y0 : y0 + height, x0 : x0 + width])

    calib = sample.calib
    if calib is not None:
        calib = replace(calib, cx_px=calib.cx_px - x0, cy_px=calib.cy_px - y0)
    return replace(
        sample,
        left=cut(sample.left),
        right=cut(sample.right),
        disparity=cut(sample.disparity),
        disparity_noc=cut(sample.disparity_noc),
        disparity_right=cut(sample.disparity_right),
        obj_map=cut(sample.obj_map),
        calib=calib,
        meta={**sample.meta, "crop": (y0, x0, height, width)},
    )


# --- The app: inputs, sinks, serving ----------------------------------------------------------

SAMPLE_ROOT = Path(__file__).resolve().parent / "samples" / "kitti2015" / "training"


def file_stem(name: str) -> str:
    """A sample name as a file name: 'kitti2015/training/000000_10' -> 'kitti2015-training-000000_10'."""
    return "".join(c if c.isalnum() or c in "._-" else "-" for c in name.strip("/")).strip("-") or "pair"


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 128x320, got {text!r}") from None
    return h, w


def _pixel(text: str) -> tuple[int, int]:
    try:
        return parse_pixel(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


class _OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line on stderr and exit code 2 (argparse prints the whole usage)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser(prog: str = "app.py") -> argparse.ArgumentParser:
    from mscv_viz.datasets import DATASET_NAMES

    p = _OneLineParser(
        prog=prog,
        description="Show every stage of MSCVNet (or SGBM) on a stereo pair in Rerun and Viser, with Open3D "
        "point clouds. No arguments: the bundled KITTI 2015 sample with the shipped weights, served on "
        "127.0.0.1 until Ctrl-C.",
    )
    g = p.add_argument_group("input: one pair")
    g.add_argument("--left", type=Path, help="left image of a rectified pair (PNG, JPEG, ...)")
    g.add_argument("--right", type=Path, help="right image, same size as the left")
    g.add_argument("--gt", type=Path, help="ground-truth disparity of the left image (KITTI PNG, PFM, NPY)")
    g.add_argument(
        "--gt-scale",
        type=float,
        default=None,
        help="divisor of an 8-bit ground-truth PNG (Middlebury 2003: 4); 16-bit PNGs use 256",
    )
    g.add_argument(
        "--calib",
        type=Path,
        help="calibration file (KITTI calib_cam_to_cam / calib, Middlebury calib.txt); default: "
        "a stated default camera, with a warning",
    )
    g = p.add_argument_group("input: a dataset")
    g.add_argument("--dataset", choices=DATASET_NAMES, help="dataset layout of --root")
    g.add_argument("--root", type=Path, help="dataset folder (for 'pairs': the CSV manifest)")
    g.add_argument("--split", default=None, help="KITTI training/testing, Scene Flow TRAIN/TEST")
    g.add_argument("--index", type=int, default=0, help="pair to show (default 0)")
    g.add_argument("--all", action="store_true", help="every pair of the dataset, on the 'frame' timeline")
    g.add_argument(
        "--crop",
        type=_size,
        default=None,
        metavar="HxW",
        help="use the bottom-centre HxW window of each pair (fast previews)",
    )
    g = p.add_argument_group("method")
    g.add_argument(
        "--method",
        choices=VIEWER_METHODS,
        default="mscvnet",
        help="mscvnet (default: every stage) or OpenCV SGBM (sgbm, sgbm3way, sgbm-filtered: its own SAD / SGM cost)",
    )
    from mscv_viz.cli import add_model_arguments

    add_model_arguments(g)
    g = p.add_argument_group("diagnostics")
    g.add_argument(
        "--pixel",
        type=_pixel,
        action="append",
        default=[],
        metavar="X,Y",
        help="full-resolution pixel whose cost curves to show (repeatable); default: the worst errors",
    )
    g.add_argument(
        "--worst", type=int, default=3, help="how many worst-error pixels when no --pixel (default 3)"
    )
    g.add_argument(
        "--max-depth", type=float, default=80.0, help="clip point clouds at this depth, m (default 80)"
    )
    g.add_argument(
        "--cloud-filled",
        action="store_true",
        help="point clouds also show the pixels MSCVNet's left-right check filled (default: only checked ones)",
    )
    g.add_argument(
        "--no-volumes",
        action="store_true",
        help="do not log the cost volumes as tensors (saves ~45 MB per KITTI pair)",
    )
    g = p.add_argument_group("outputs")
    g.add_argument(
        "--rrd",
        type=Path,
        default=None,
        help="Rerun recording to write (default outputs/<pair>.rrd; with --all outputs/<dataset>.rrd)",
    )
    g.add_argument(
        "--ply",
        type=Path,
        default=None,
        help="also write the predicted cloud as PLY here (with --all: a folder, one <pair>.ply each)",
    )
    g.add_argument("--voxel-size", type=float, default=0.0, help="voxel down-sampling of the PLY, m (0: off)")
    g.add_argument(
        "--remove-outliers",
        action="store_true",
        help="statistical outlier removal (20 neighbours, 2 std) before writing the PLY",
    )
    g.add_argument(
        "--rerun-voxel",
        type=float,
        default=0.05,
        help="voxel size of the clouds in the .rrd, m (default 0.05; 0 = every point)",
    )
    g = p.add_argument_group("serving")
    g.add_argument("--no-serve", action="store_true", help="log, write the files and exit (no servers)")
    g.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the servers bind (default 127.0.0.1; 0.0.0.0 exposes them to the network)",
    )
    g.add_argument(
        "--viser-port", type=int, default=8080, help="Viser port (default 8080; a busy one: the next)"
    )
    g.add_argument("--grpc-port", type=int, default=9876, help="Rerun gRPC server port (default 9876)")
    g.add_argument("--web-port", type=int, default=9090, help="Rerun web viewer port (default 9090)")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    return p


def _one_pair(args) -> StereoSample:
    from mscv_viz.datasets.calibration import read_calib
    from mscv_viz.io.disparity import read_disparity
    from mscv_viz.io.images import read_pair

    if args.left is None or args.right is None:
        raise InputError("--left and --right go together: give both images of the pair")
    left, right = read_pair(args.left, args.right)
    gt = None
    if args.gt is not None:
        gt = read_disparity(args.gt, scale=args.gt_scale)
        if gt.shape != left.shape[:2]:
            raise InputError(
                f"{args.gt}: ground truth is {gt.shape[1]}x{gt.shape[0]}, the images are "
                f"{left.shape[1]}x{left.shape[0]}"
            )
    calib = read_calib(args.calib) if args.calib is not None else None
    return StereoSample(
        name=args.left.stem,
        left=left,
        right=right,
        disparity=gt,
        calib=calib,
        left_path=args.left,
        right_path=args.right,
    )


class Inputs:
    """The pairs the app shows: `names`, `len()`, `sample(i)`, and the metric family `dataset`."""

    def __init__(self, args):
        from mscv_viz.datasets import open_dataset

        self.crop = args.crop
        if args.left is not None or args.right is not None:
            if args.dataset or args.root:
                raise InputError("give either --left/--right or --dataset/--root, not both")
            self._single = _one_pair(args)
            self.ds, self.dataset, self.names = None, "pairs", [self._single.name]
            self.selected = [0]
            return
        if args.gt is not None or args.calib is not None:
            raise InputError("--gt and --calib go with --left/--right (datasets bring their own)")
        if (args.dataset is None) != (args.root is None):
            raise InputError("--dataset and --root go together")
        name, root = (args.dataset, args.root) if args.dataset else ("kitti2015", SAMPLE_ROOT)
        self.ds = open_dataset(name, root, args.split)
        self.dataset = name
        self.names = list(self.ds.names)
        if args.all:
            self.selected = list(range(len(self.ds)))
        elif not 0 <= args.index < len(self.ds):
            raise InputError(f"--index {args.index}: {root} has {len(self.ds)} pairs (0..{len(self.ds) - 1})")
        else:
            self.selected = [args.index]

    def __len__(self) -> int:
        return len(self.names)

    def sample(self, i: int) -> StereoSample:
        s = self._single if self.ds is None else self.ds[i]
        return crop_sample(s, *self.crop) if self.crop else s


def _ssh_hint(host: str, ports: Sequence[int]) -> str:
    forwards = " ".join(f"-L {p}:127.0.0.1:{p}" for p in ports)
    return (
        "remote box? tunnel the ports, then open the URLs on your laptop:\n"
        f"  ssh -N {forwards} <user>@<this machine>"
    )


def run_app(args) -> int:
    """What `python app.py` does with parsed arguments."""
    from mscv_viz.sinks.open3d_sink import CleanupOptions, export_cloud
    from mscv_viz.sinks.rerun_sink import RerunServer, RerunSink

    if args.worst < 1 and not args.pixel:
        raise InputError(f"--worst {args.worst}: must be at least 1")
    if args.max_depth <= 0:
        raise InputError(f"--max-depth {args.max_depth}: must be positive")
    inputs = Inputs(args)
    options = ViewerOptions(
        method=args.method,
        weights=args.weights,
        device=args.device,
        precision=args.precision,
        pixels=tuple(args.pixel),
        num_pixels=args.worst,
        max_depth_m=args.max_depth,
        cloud_filled=args.cloud_filled,
        log_volumes=not args.no_volumes,
    )
    cleanup = CleanupOptions(voxel_m=args.voxel_size, outlier_neighbors=20 if args.remove_outliers else 0)
    multi = len(inputs.selected) > 1
    first_name = inputs.names[inputs.selected[0]]
    rrd = args.rrd or Path("outputs") / (
        f"{file_stem(inputs.dataset)}.rrd" if multi else f"{file_stem(first_name)}.rrd"
    )
    if rrd.suffix != ".rrd":
        raise InputError(f"--rrd {rrd}: a Rerun recording must end in .rrd")
    if args.ply is not None and not multi and args.ply.suffix.lower() != ".ply":
        raise InputError(f"--ply {args.ply}: must end in .ply")

    def ply_path(frame: FrameDiagnostics) -> Path:
        if args.ply is None:
            return Path("outputs") / f"{file_stem(frame.pair)}.ply"
        return args.ply / f"{file_stem(frame.pair)}.ply" if multi else args.ply

    pipeline = Pipeline(options)
    rerun_server = viser_sink = sink = None
    try:
        if not args.no_serve:
            from mscv_viz.sinks.viser_sink import ViserSink

            rerun_server = RerunServer(args.host, args.grpc_port, args.web_port)
            viser_sink = ViserSink(
                args.host, args.viser_port, inputs.names, ply_path=ply_path, cleanup=cleanup
            )
            if viser_sink.port != args.viser_port:
                print(f"app: port {args.viser_port} is in use: Viser uses port {viser_sink.port} instead")
            print(f"Rerun web viewer: {rerun_server.web_url}")
            print(f"Viser 3D scene:   {viser_sink.url}")
            print(_ssh_hint(args.host, (viser_sink.port, rerun_server.web_port, rerun_server.grpc_port)))
            if args.host not in ("127.0.0.1", "localhost", "::1"):
                print(
                    f"app: warning: the servers listen on {args.host}: anyone who can reach it sees the data"
                )
        sink = RerunSink(rrd, rerun_server.grpc_url if rerun_server else None, cloud_voxel_m=args.rerun_voxel)
        logged: set[int] = set()

        def compute(i: int, log_it: bool = True) -> FrameDiagnostics:
            frame = pipeline.run(inputs.sample(i), inputs.dataset)
            frame.pair = inputs.names[i]
            t = time.perf_counter()
            if log_it:
                sink.log_frame(i, frame)
                logged.add(i)
            frame.timings["log"] = time.perf_counter() - t
            return frame

        t0 = time.perf_counter()
        iterator = inputs.selected
        if multi:
            from tqdm import tqdm

            iterator = tqdm(inputs.selected, desc=f"{inputs.dataset} pairs", unit="pair")
        timings: dict[str, float] = {}
        for i in iterator:
            frame = compute(i)
            for k, v in frame.timings.items():
                timings[k] = timings.get(k, 0.0) + v
            if args.ply is not None:
                path = ply_path(frame)
                path.parent.mkdir(parents=True, exist_ok=True)
                path, n = export_cloud(path, frame.cloud, cleanup)
                log.info("wrote %s (%d points)", path, n)
            if viser_sink is not None and i == inputs.selected[0]:
                viser_sink.show(frame, i)
        path = sink.finish_file()
        elapsed = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        steps = ", ".join(f"{k} {v:.1f} s" for k, v in timings.items())
        print(f"wrote {path} ({size_mb:.1f} MB): {len(inputs.selected)} pair(s) in {elapsed:.1f} s ({steps})")
        if viser_sink is None:
            return 0

        def provider(i: int) -> FrameDiagnostics:
            return compute(i, log_it=i not in logged)

        print("serving: Ctrl-C to stop")
        viser_sink.serve_forever(provider)
    except KeyboardInterrupt:
        print("app: stopped")
        return 0
    finally:
        if sink is not None:
            sink.abort()  # disconnects; removes the temporary .rrd if it was not finished
        if viser_sink is not None:
            viser_sink.stop()
        if rerun_server is not None:
            rerun_server.stop()
    return 0
