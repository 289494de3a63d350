"""The one table of entity paths. The Rerun sink logs under these paths, its blueprint shows
them, the Viser sink names its scene nodes and stage selector after them, and tests read them.

| path | Rerun archetype | what |
|---|---|---|
| `description` | TextDocument (static) | pair, method, weights, calibration |
| `input/left`, `input/right` | Image | the rectified pair |
| `input/left/discontinuity` | SegmentationImage | mask overlaid on the left image |
| `input/left/pixels` | Points2D | the pixels of the cost curves |
| `world` | ViewCoordinates RDF (static) | camera frame: x right, y down, z forward |
| `world/camera` | Transform3D | the left camera (identity: the cloud is in its frame) |
| `world/camera/image` | Pinhole | intrinsics from the calibration |
| `world/camera/image/left` | Image | the left image in the frustum |
| `world/points/prediction` | Points3D | reprojected prediction, coloured from the left image |
| `world/points/ground_truth` | Points3D | reprojected ground truth |
| `disparity/prediction`, `disparity/ground_truth` | DepthImage | full-resolution pixels |
| `volumes/<name>` | Tensor (disparity, height, width) | census, ad_u, ad_v, corr_s2, corr_s4 (sgbm: sad_s2, sgm_s2) |
| `wta/<name>` | DepthImage | winner-take-all disparity of one volume alone |
| `epipolar/<name>` | Image | one row: disparity x width, best path white, truth green, prediction red |
| `features/<name>` | Image | PCA-to-RGB of traditional_s2, features, guidance_s2..s16, hourglasses |
| `mask/loss_weight` | Image | 1 - lambda * mask |
| `errors/kitti` | Image | KITTI devkit error map |
| `metrics` | AnyValues | epe, d1_all, bad_1/2/3, ... |
| `metrics/table` | TextDocument (markdown) | the same as a table, with each volume's WTA scores |
| `curves/pixel_<i>/<name>` | LineStrips2D | normalised curve of one volume at pixel i |
| `curves/pixel_<i>/true`, `.../predicted` | LineStrips2D | vertical markers |
"""

from __future__ import annotations

from dataclasses import dataclass

FEATURE_STAGES = (
    "traditional_s2",
    "features_s2_left",
    "features_s4_left",
    "guidance_s2",
    "guidance_s4",
    "guidance_s8",
    "guidance_s16",
    "hourglass1_s4",
    "hourglass2_s2",
)


@dataclass(frozen=True)
class EntityPaths:
    description: str = "description"
    left: str = "input/left"
    right: str = "input/right"
    mask: str = "input/left/discontinuity"
    pixels: str = "input/left/pixels"
    world: str = "world"
    camera: str = "world/camera"
    pinhole: str = "world/camera/image"
    camera_image: str = "world/camera/image/left"
    cloud_prediction: str = "world/points/prediction"
    cloud_ground_truth: str = "world/points/ground_truth"
    prediction: str = "disparity/prediction"
    ground_truth: str = "disparity/ground_truth"
    loss_weight: str = "mask/loss_weight"
    error_map: str = "errors/kitti"
    metrics: str = "metrics"
    metrics_table: str = "metrics/table"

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
    def feature(name: str) -> str:
        return f"features/{name}"

    @staticmethod
    def curves(index: int) -> str:
        return f"curves/pixel_{index}"


ENTITIES = EntityPaths()


def scene_name(path: str) -> str:
    """Viser scene node name of an entity path (Viser names start with '/')."""
    return "/" + path.strip("/")
