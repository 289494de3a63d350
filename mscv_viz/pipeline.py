"""The pipeline behind `app.py`: run a method on a StereoSample and compute every diagnostic of
it, as one `FrameDiagnostics` for the sinks (Rerun, Viser, Open3D).

`Pipeline.run` reads like the record it fills: calibration, the method's outputs, what the ground
truth gives, the views of the cost volumes, the point clouds; each step returns the fields of
`FrameDiagnostics` it computes. This module imports no viewer package; the sinks do.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from mscv_viz.datasets.calibration import default_calibration
from mscv_viz.datasets.rescale import scale_sample
from mscv_viz.datasets.sample import Calibration, StereoSample, sample_range
from mscv_viz.diagnostics.colors import kitti_error_map, pca_rgb
from mscv_viz.diagnostics.cost_curves import PixelCurves, pick_pixels, pixel_cost_curves
from mscv_viz.diagnostics.frame import (
    FrameDiagnostics,
    LoggedVolume,
    ShownScale,
    disparity_range,
    loss_weight_map,
    refinement_maps,
    usable_ground_truth,
)
from mscv_viz.diagnostics.mask import MaskDebug, mask_debug
from mscv_viz.diagnostics.pointcloud import PointCloud, disparity_to_points, scene_cloud
from mscv_viz.diagnostics.volumes import (
    Volume,
    census_sgm_volumes,
    epipolar_figure,
    epipolar_rgb,
    logits_volume,
    note_colourless,
    quantize,
    sgbm_volumes,
    upsample_nearest,
    volumes_from_stages,
    wta_disparity,
)
from mscv_viz.errors import InputError
from mscv_viz.inference import RANGE_END_PX, detail_enlargement, detail_note, range_scale, reach_px, warn_range_end
from mscv_viz.methods import FIXED_RANGE_PX, METHODS, VIEWER_METHODS
from mscv_viz.metrics import METRIC_FAMILIES, evaluate_pair, metrics_line, pairs_metrics
from mscv_viz.model.stages import FEATURE_STAGES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewerOptions:
    """What the viewer computes for each pair. app.py maps its flags onto these fields."""

    method: str = "mscvnet"  # one of methods.VIEWER_METHODS
    weights: str | None = None  # checkpoint; None = inference.default_weights(device); "untrained" = random
    device: str = "cpu"  # torch device for MSCVNet
    precision: str = "auto"  # MSCVNet arithmetic: auto, bf16 or fp32
    pixels: tuple[tuple[int, int], ...] = ()  # cost-curve pixels (x, y); empty = the worst errors
    num_pixels: int = 3  # how many worst-error pixels when `pixels` is empty
    max_depth_m: float | None = None  # point clouds drop points farther; None: fitted (pointcloud.scene_cloud)
    drop_sky: bool = True  # the scene leaves out textureless pixels connected to the top (sky)
    cloud_filled: bool = False  # also reproject pixels MSCVNet's left-right check filled (guesses)
    log_volumes: bool = True  # keep (quantised) volumes for the sinks; False saves ~45 MB per KITTI pair
    loss_lambda: float = 0.5  # the loss weight map shows 1 - lambda * mask
    mask_eps: float = 1.0  # discontinuity mask threshold, pixels
    mask_row: int | None = None  # row of the mask's profile (figure 3); None = the row with most mask pixels
    # The pairs' disparity range, px (app.py --max-disparity); None: each pair's calib.txt ndisp.
    # A range past the method's reach shows the pair at the scale where it fits (docs/range.md).
    max_disparity: float | None = None


_WARNED: set[str] = set()  # calibration warnings given in this run (see `new_run`)


def new_run() -> None:
    """Forget which pairs were warned about: each app run warns once a pair."""
    _WARNED.clear()


@dataclass
class MethodResult:
    """What one method gives the pipeline for a pair."""

    prediction: np.ndarray  # (H, W) float32 pixels, NaN where the method gave none
    volumes: list[Volume]  # float32, as the method computed them (the record keeps uint8 copies)
    features: dict[str, np.ndarray] = field(default_factory=dict)  # stage name -> (h, w, 3) PCA RGB
    inconsistent: np.ndarray | None = None  # (H, W) bool: failed MSCVNet's left-right check, filled
    right_view: np.ndarray | None = None  # (H, W) right view's disparity that check compared with
    network: np.ndarray | None = None  # (H, W) MSCVNet's own disparity before its check and fill
    logits: Volume | None = None  # the soft-argmin head's matching logits (similarity)
    refinement: dict = field(default_factory=dict)  # frame.refinement_maps: unrefined_disparity, refinement_residual
    views_s: float = 0.0  # seconds spent turning the stages into volume slices and feature images


@dataclass
class GroundTruthFields:
    """The fields of FrameDiagnostics the ground truth gives (None or empty without it)."""

    ground_truth: np.ndarray | None
    metrics: dict[str, float]
    mask: np.ndarray | None
    loss_weight: np.ndarray | None
    error_map: np.ndarray | None
    mask_debug: MaskDebug | None = None


@dataclass
class VolumeFields:
    """The fields of FrameDiagnostics derived from the cost volumes."""

    disparity_range: tuple[float, float]
    volumes: list[LoggedVolume]
    wta: dict[str, np.ndarray]
    wta_metrics: dict[str, dict]
    epipolar_row: int
    epipolar: dict[str, np.ndarray]
    curves: list[PixelCurves]


@dataclass
class CloudFields:
    """The fields of FrameDiagnostics in 3-D."""

    cloud: PointCloud
    cloud_ground_truth: PointCloud | None
    cloud_dropped: dict[str, int]
    max_depth_m: float
    point_size_m: float
    voxel_m: float


@contextmanager
def _timed(timings: dict[str, float], key: str) -> Iterator[None]:
    t = time.perf_counter()
    yield
    timings[key] = time.perf_counter() - t


def check_pixels(pixels, shape: tuple[int, int]) -> None:
    """InputError for a cost-curve pixel (x, y) outside an image of `shape` (H, W)."""
    H, W = shape
    for x, y in pixels:
        if not (0 <= x < W and 0 <= y < H):
            raise InputError(f"--pixel {x},{y}: outside the {W}x{H} image (x in 0..{W - 1}, y in 0..{H - 1})")


class Pipeline:
    """Runs one method on samples and computes their diagnostics. The model is loaded once."""

    def __init__(self, options: ViewerOptions | None = None):
        self.options = opt = options or ViewerOptions()
        if opt.method not in VIEWER_METHODS:
            raise InputError(f"unknown method {opt.method!r}; choose one of {', '.join(VIEWER_METHODS)}")
        self.model = None
        self.weights = "-"
        if METHODS[opt.method].kind == "network":
            from mscv_viz.inference import UNTRAINED, load_model

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # load_model also logs its untrained warning
                self.model = load_model(opt.weights, opt.device)
            self.weights = str(getattr(self.model, "provenance", {}).get("weights", opt.weights or UNTRAINED))

    def run(self, sample: StereoSample, dataset: str = "pairs", log_volumes: bool | None = None) -> FrameDiagnostics:
        """The record of one pair; `log_volumes` overrides the option for this pair (app.py --volumes-for)."""
        opt = self.options if log_volumes is None else replace(self.options, log_volumes=log_volumes)
        timings: dict[str, float] = {}
        family = dataset if dataset in METRIC_FAMILIES or dataset.startswith("middlebury") else "pairs"
        with _timed(timings, "method"):
            sample, shown_scale = self.fit_range(sample)
            self.check_pixels(sample.shape)
            calib, calib_warning = self.calibration(sample, dataset)
            method = self.run_method(sample)
            warn_range_end(method.network if method.network is not None else method.prediction, self.reach, sample.name)
        timings["method"] -= method.views_s
        timings["views"] = method.views_s
        with _timed(timings, "metrics"):
            truth = self.ground_truth_fields(sample, method.prediction, family)
        if truth.metrics:  # the console's word on the pair (the viewer shows them all)
            log.info("%s (%s): %s", sample.name, opt.method, metrics_line(family, truth.metrics))
        with _timed(timings, "why"):
            why = self.why_fields(sample, method, truth, family)
        with _timed(timings, "volumes"):
            views = self.volume_fields(method, truth.ground_truth, truth.mask, opt.log_volumes)
        with _timed(timings, "clouds"):
            clouds = self.cloud_fields(sample, calib, method, truth.ground_truth)
        return FrameDiagnostics(
            name=sample.name,
            dataset=family,
            method=opt.method,
            weights=self.weights,
            left=sample.left,
            right=sample.right,
            calib=calib,
            calib_warning=calib_warning,
            prediction=method.prediction,
            features=method.features,
            inconsistent=method.inconsistent,
            right_view=method.right_view,
            **vars(truth),
            **vars(views),
            **vars(clouds),
            loss_lambda=opt.loss_lambda,
            mask_eps=opt.mask_eps,
            timings=timings,
            **why,
            **method.refinement,
            shown_scale=shown_scale,
        )

    @property
    def reach(self) -> float:
        """The largest disparity the method finds, px (the network's, or the 192 px others search)."""
        return reach_px(self.model) if self.model is not None else FIXED_RANGE_PX - RANGE_END_PX

    def fit_range(self, sample: StereoSample) -> tuple[StereoSample, ShownScale | None]:
        """`sample` at the scale where its disparity range (the option, else its calib.txt ndisp)
        fits the method's reach, said in a log line, and why it is shown so; `sample` itself and
        None where it fits or none is known."""
        max_disparity = self.options.max_disparity or sample_range(sample)
        scale = range_scale(max_disparity, self.reach, sample.left)
        if scale == 1:
            return sample, None
        scaled = scale_sample(sample, scale)
        H, W = scaled.shape
        log.info(
            "%s: its disparities reach %g px, past %s's %g px: shown at %.3g scale (%dx%d)%s, its ground truth "
            "and camera scaled with it (docs/range.md)",
            sample.name, max_disparity, self.options.method, self.reach, scale, W, H,
            detail_note(scale, max_disparity, self.reach),
        )  # fmt: skip
        enlarged = detail_enlargement(scale, max_disparity, self.reach)
        owner = "the network" if self.model is not None else self.options.method
        shown = ShownScale(scale, sample.shape, scaled.shape, float(max_disparity), self.reach, owner, enlarged)
        return scaled, shown

    def check_pixels(self, shape: tuple[int, int]) -> None:
        """InputError for a requested cost-curve pixel outside an image of `shape` (H, W)."""
        check_pixels(self.options.pixels, shape)

    def calibration(self, sample: StereoSample, dataset: str = "pairs") -> tuple[Calibration, str | None]:
        """calib, calib_warning: the sample's camera, else the dataset's typical one and why."""
        if sample.calib is not None:
            return sample.calib, None
        H, W = sample.shape
        calib = default_calibration(dataset, W, H)
        warning = f"{sample.name} has no calibration: using the {calib.source} (give --calib for exact depth)"
        if warning not in _WARNED:  # once a process: --compare runs each pair through two pipelines
            _WARNED.add(warning)
            log.warning(warning)
        return calib, warning

    def run_method(self, sample: StereoSample) -> MethodResult:
        """prediction, features, inconsistent, right_view, and the float32 volumes, by the
        method's kind in the registry (`methods.METHODS`): the network's stages, census + SGM's
        own volumes, or SGBM's (with the SAD + SGM volumes that stand in for its hidden ones)."""
        runner = {"network": self._run_network, "classical": self._run_census_sgm, "sgbm": self._run_sgbm}
        return runner[METHODS[self.options.method].kind](sample)

    def _run_network(self, sample: StereoSample) -> MethodResult:
        from mscv_viz.inference import disparity_to_numpy, run_model

        out = run_model(self.model, sample.left, sample.right, return_stages=True, precision=self.options.precision)
        stages = out.stages
        t0 = time.perf_counter()
        volumes = note_colourless(volumes_from_stages(stages), sample.left, sample.right)
        result = MethodResult(disparity_to_numpy(out, fill=True), volumes)
        result.network = out.disparity[0, 0].float().cpu().numpy()
        result.logits = logits_volume(stages)
        result.refinement = refinement_maps(stages, sample.shape)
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

    def _run_census_sgm(self, sample: StereoSample) -> MethodResult:
        from mscv_viz.baselines.census_sgm import census_sgm

        run = census_sgm(sample.left, sample.right)  # its left-right failures stay NaN, as SGBM's do
        return MethodResult(run.disparity, census_sgm_volumes(run.census_cost, run.aggregated))

    def _run_sgbm(self, sample: StereoSample) -> MethodResult:
        from mscv_viz.baselines.sgbm import sgbm_disparity

        prediction = sgbm_disparity(sample.left, sample.right, mode=self.options.method)
        return MethodResult(prediction, sgbm_volumes(sample.left, sample.right))

    def why_fields(self, sample: StereoSample, method: MethodResult, truth: GroundTruthFields, family: str) -> dict:
        """why, why_logits_wta, network_disparity: the cause of each wrong pixel (MSCVNet with
        ground truth only; `diagnostics.why_wrong`), the logits' winner and the network's own disparity."""
        if method.network is None or truth.ground_truth is None:
            return {}
        from mscv_viz.attribution import pair_causes

        why = pair_causes(
            sample,
            family,
            method.prediction,
            method.network,
            truth.ground_truth,
            method.volumes,
            method.logits,
            self.model.config.max_disp,
            truth.mask,
            method.refinement.get("unrefined_disparity"),
        )
        logits_wta = wta_disparity(method.logits, sample.shape) if method.logits is not None else None
        return {"why": why, "why_logits_wta": logits_wta, "network_disparity": method.network}

    def ground_truth_fields(self, sample: StereoSample, prediction: np.ndarray, family: str) -> GroundTruthFields:
        """ground_truth, metrics, mask, loss_weight, error_map (None or empty without ground truth)."""
        opt = self.options
        gt = usable_ground_truth(sample.disparity)
        if gt is None:
            return GroundTruthFields(None, {}, None, None, None)
        if opt.mask_row is not None and not 0 <= opt.mask_row < gt.shape[0]:
            raise InputError(f"--mask-row {opt.mask_row}: outside the image's rows 0..{gt.shape[0] - 1}")
        raw = {**pairs_metrics(prediction, gt), **evaluate_pair(family, prediction, sample)}
        metrics = {
            k: float(v)
            for k, v in raw.items()
            if v is not None and np.isfinite(v) and not k.endswith(("_outliers", "_valid"))
        }
        debug = mask_debug(prediction, gt, opt.mask_eps, opt.loss_lambda, opt.mask_row)
        return GroundTruthFields(
            ground_truth=gt,
            metrics=metrics,
            mask=debug.mask,
            loss_weight=loss_weight_map(gt, debug.mask, opt.loss_lambda),
            error_map=kitti_error_map(prediction, gt, sample.disparity_noc),
            mask_debug=debug,
        )

    def curve_pixels(
        self, prediction: np.ndarray, gt: np.ndarray | None, mask: np.ndarray | None
    ) -> list[tuple[int, int, str]]:
        """The cost-curve pixels (x, y, kind): those asked for, else `pick_pixels`'s defaults."""
        opt = self.options
        if opt.pixels:
            return [(x, y, "chosen") for x, y in opt.pixels]
        return pick_pixels(prediction, gt, mask, opt.num_pixels)

    def volume_fields(
        self, method: MethodResult, gt: np.ndarray | None, mask: np.ndarray | None = None, log_volumes: bool = True
    ) -> VolumeFields:
        """disparity_range, volumes (uint8 copies), wta, wta_metrics, epipolar_row, epipolar, curves."""
        prediction = method.prediction
        H, W = prediction.shape
        wta, wta_metrics, epipolar = {}, {}, {}
        pixels = self.curve_pixels(prediction, gt, mask)
        row = pixels[0][1] if pixels else H // 2  # the epipolar slices show the first curve pixel's row
        for v in method.volumes:
            wta[v.name] = wta_disparity(v)
            if gt is not None:
                m = pairs_metrics(upsample_nearest(wta[v.name], v.stride, (H, W)), gt)
                wta_metrics[v.name] = {"epe": m["epe"], "bad_3": m["bad_3"]}
            epipolar[v.name] = epipolar_figure(epipolar_rgb(v, row // v.stride, gt, prediction), v.stride)
        logged = (
            [LoggedVolume(v.name, v.label, v.stride, v.polarity, quantize(v)) for v in method.volumes]
            if log_volumes
            else []
        )
        return VolumeFields(
            disparity_range=disparity_range(prediction, gt),
            volumes=logged,
            wta=wta,
            wta_metrics=wta_metrics,
            epipolar_row=row,
            epipolar=epipolar,
            curves=[pixel_cost_curves(method.volumes, x, y, prediction, gt, kind) for x, y, kind in pixels],
        )

    def cloud_fields(
        self, sample: StereoSample, calib: Calibration, method: MethodResult, gt: np.ndarray | None
    ) -> CloudFields:
        """cloud (the prediction reprojected, sky, low-confidence and far points dropped),
        cloud_ground_truth, cloud_dropped (counts), the fitted max_depth_m, point_size_m, voxel_m."""
        opt = self.options
        # The filled pixels are extrapolations (occlusions, the left border, sky): streaks in 3-D.
        low = method.inconsistent if not opt.cloud_filled else None
        scene = scene_cloud(method.prediction, calib, sample.left, low, opt.max_depth_m, opt.drop_sky)
        cloud_gt = disparity_to_points(gt, calib, sample.left, scene.max_depth_m) if gt is not None else None
        return CloudFields(
            cloud=scene.cloud,
            cloud_ground_truth=cloud_gt,
            cloud_dropped=scene.dropped,
            max_depth_m=scene.max_depth_m,
            point_size_m=scene.point_size_m,
            voxel_m=scene.voxel_m,
        )
