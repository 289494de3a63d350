"""The one table of entity paths. The Rerun sink logs under these paths, its blueprint shows
them, the Viser sink names its scene nodes and stage selector after them, and tests read them.

| path | Rerun archetype | what |
|---|---|---|
| `description` | TextDocument (markdown) | pair, method, weights, calibration, warnings |
| `input/left`, `input/right` | Image (raw RGB, lossless) | the rectified pair |
| `input/left/discontinuity` | SegmentationImage + AnnotationContext | the mask over the left image, 0 clear |
| `input/left/inconsistent` | SegmentationImage + AnnotationContext | pixels failing MSCVNet's left-right |
|  |  | check (occluded, out of view, mismatched), filled from their neighbours; 0 clear |
| `input/left/pixels` | Points2D | the pixels of the cost curves |
| `world` | ViewCoordinates RDF (static) | camera frame: x right, y down, z forward |
| `world/camera` | Transform3D (static) | the left camera (identity: clouds are in its frame) |
| `world/camera/image` | Pinhole | intrinsics from the calibration |
| `world/camera/image/left` | EncodedImage (JPEG) | the left image in the frustum |
| `world/points/prediction` | Points3D | reprojected prediction, coloured from the left image |
| `world/points/ground_truth` | Points3D | reprojected ground truth, tinted cyan, hidden by the blueprint |
| `world/picked` | (Viser only) icosphere | the 3-D point of the pixel whose cost curves are shown |
| `world_legend` | TextDocument (markdown) | the 3-D scene's colours, what was dropped (sky, far, ...) |
| `disparity/prediction`, `.../ground_truth` | DepthImage (float16) | full-resolution pixels, turbo |
| `disparity/right_view` | DepthImage (float16) | MSCVNet's right-view disparity that the left-right |
|  |  | check compares with (in right-image coordinates, full-res pixels) |
| `volumes/<name>` | Tensor (uint8) + AnyValues | (disparity, rows, columns) with value range; AnyValues: |
|  |  | offset, scale (value = offset + scale * q), stride, polarity |
| `wta/<name>` | DepthImage | winner-take-all disparity of one volume alone, full-res pixels |
| `epipolar/<name>` | Image (raw RGB) | one row, disparity down x width, with a disparity axis and a |
|  |  | legend: WTA white, truth green, prediction red |
| `features/<name>` | EncodedImage (JPEG) | PCA-to-RGB of model.stages.FEATURE_STAGES |
| `input/left/discontinuity/markers` | Points2D | one dot per mask pixel, a fixed size on screen at any zoom |
| `input/left/discontinuity/row` | LineStrips2D | the row of the mask's profile |
| `mask/over_error` | Image (raw RGB) | the KITTI error map under the mask's classes |
| `mask/over_error/classes` | SegmentationImage + AnnotationContext (+ `/markers` Points2D) | |
|  |  | 1 marked and correct (white), 2 marked and an error > 3 px (magenta) |
| `mask/loss` | Image (raw RGB) | per-pixel loss max(tau, abs(e) (1 - lambda M))^(1/8), inferno 1..1.93 |
| `mask/loss_weight` | Image (raw RGB) (+ `/markers` Points2D) | 1 - lambda * mask over pixels with ground truth |
| `mask/statistics` | TextDocument (markdown) | pixels, share, errors, mean error and loss per class |
| `mask/profile/<series>` | BarChart (abscissa x) | figure 3 for one row: y, y_max, difference (continuous |
|  |  | / hidden), marked (drawn below the axis), eps (the threshold, a band) |
| `errors/kitti` | Image (raw RGB) | KITTI devkit error map |
| `input/left/why` | SegmentationImage + AnnotationContext | each wrong pixel's cause (diagnostics.why_wrong), 0 clear |
| `input/left/why/markers` | Points2D | one dot per wrong pixel in its cause's colour, a fixed size on screen |
| `disparity/unrefined` | DepthImage (float16) | config.refinement: the read-out's disparity before the refinement |
| `disparity/refined` | DepthImage (float16) | and after it: the network's, before its left-right check and fill |
| `disparity/refinement_residual` | Image (raw RGB) | what the refinement added, px: blue - white - red, range fitted |
| `why/summary` | TextDocument (markdown) | the share of wrong pixels per cause and on the mask, the rules |
| `<image>/key` | Transform3D + Image (raw RGB) | the colour key of a colour-mapped image, drawn under |
|  |  | it at its width: disparities, WTA maps, error maps, loss, loss weight |
| `keys/volumes/<name>` | Image (raw RGB) | colour key of a volume's slices (viridis, real values; bright = good) |
| `metrics` | AnyValues | epe, d1_all, bad_1/2/3, the dataset's own metrics, mask_pixels |
| `metrics/table` | TextDocument (markdown) | the same, with each volume's WTA scores |
| `curves/pixel_<i>/about` | TextDocument (markdown) | where, why (largest error, on the mask, correct, no |
|  |  | ground truth here), true and predicted disparity |
| `curves/pixel_<i>/<name>` | BarChart (abscissa: full-res disparity px) | one volume's values at pixel i |
| `curves/pixel_<i>/<name>/<marker>` | BarChart (one bar) | true_disparity, predicted_disparity, best_match |
|  |  | (heights 1, 0.85, 0.7 of the curve's, so coinciding ones stay visible); `axis_end`: |
|  |  | an empty bar past the end that keeps the last tick label inside the plot |

Volume names: census, ad_u, ad_v, corr_s2, corr_s4 (MSCVNet); sad_s2, sgm_s2 (SGBM); census9x7_s2, sgm8_s2 (census-sgm).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EntityPaths:
    description: str = "description"
    left: str = "input/left"
    right: str = "input/right"
    mask: str = "input/left/discontinuity"
    inconsistent: str = "input/left/inconsistent"
    pixels: str = "input/left/pixels"
    world: str = "world"
    camera: str = "world/camera"
    pinhole: str = "world/camera/image"
    camera_image: str = "world/camera/image/left"
    cloud_prediction: str = "world/points/prediction"
    cloud_ground_truth: str = "world/points/ground_truth"
    picked: str = "world/picked"  # Viser: a sphere at the pixel whose cost curves are shown
    prediction: str = "disparity/prediction"
    ground_truth: str = "disparity/ground_truth"
    right_view: str = "disparity/right_view"
    unrefined: str = "disparity/unrefined"
    refined: str = "disparity/refined"
    refinement_residual: str = "disparity/refinement_residual"
    loss_weight: str = "mask/loss_weight"
    mask_markers: str = "input/left/discontinuity/markers"
    mask_row: str = "input/left/discontinuity/row"
    mask_over_error: str = "mask/over_error"
    mask_classes: str = "mask/over_error/classes"
    mask_class_markers: str = "mask/over_error/classes/markers"
    loss_weight_markers: str = "mask/loss_weight/markers"
    loss: str = "mask/loss"
    mask_statistics: str = "mask/statistics"
    profile: str = "mask/profile"
    scene_legend: str = "world_legend"
    error_map: str = "errors/kitti"
    metrics: str = "metrics"
    metrics_table: str = "metrics/table"
    why_classes: str = "input/left/why"
    why_markers: str = "input/left/why/markers"
    why_summary: str = "why/summary"

    @staticmethod
    def volume(name: str) -> str:
        return f"volumes/{name}"

    @staticmethod
    def wta(name: str) -> str:
        return f"wta/{name}"

    @staticmethod
    def epipolar(name: str) -> str:
        return f"epipolar/{name}"

    @staticmethod
    def key(image: str) -> str:
        """The colour key drawn under the colour-mapped image at entity `image`."""
        return f"{image}/key"

    @staticmethod
    def key_volume(name: str) -> str:
        return f"keys/volumes/{name}"

    @staticmethod
    def feature(name: str) -> str:
        return f"features/{name}"

    @staticmethod
    def curves(index: int) -> str:
        return f"curves/pixel_{index}"


ENTITIES = EntityPaths()

_TITLES = {
    ENTITIES.left: "left image",
    ENTITIES.right: "right image",
    ENTITIES.prediction: "predicted disparity",
    ENTITIES.ground_truth: "ground truth disparity",
    ENTITIES.mask: "discontinuity mask on the left image",
    ENTITIES.inconsistent: "left-right check: filled pixels (cyan)",
    ENTITIES.right_view: "right-view disparity (left-right check)",
    ENTITIES.loss_weight: "loss weight 1 - lambda M",
    ENTITIES.error_map: "KITTI error map",
    ENTITIES.unrefined: "disparity before the sub-pixel refinement",
    ENTITIES.refinement_residual: "refinement residual (px): blue lowered, red raised",
}
_PREFIXES = {
    "volumes/": "cost volume",
    "wta/": "winner-take-all of",
    "epipolar/": "epipolar slice of",
    "features/": "features",
}


def stage_title(path: str) -> str:
    """What a person reads for an entity path in a stage selector ('wta/census' -> 'winner-take-all of census')."""
    if path in _TITLES:
        return _TITLES[path]
    for prefix, title in _PREFIXES.items():
        if path.startswith(prefix):
            return f"{title} {path[len(prefix) :]}" if title != "features" else f"features: {path[len(prefix) :]}"
    return path


def scene_name(path: str) -> str:
    """Viser scene node name of an entity path (Viser names start with '/')."""
    return "/" + path.strip("/")
