"""Dataset readers. Every dataset has `len()`, `ds[i] -> StereoSample`, `names` and `name`.

open_dataset('kitti2015', 'data/kitti2015')          # root or root/training
open_dataset('kitti2012', 'data/kitti2012', 'training')
open_dataset('sceneflow', 'data/sceneflow/FlyingThings3D', 'TEST')
open_dataset('middlebury2014', 'data/middlebury2003')  # older layouts (and MiddEval3's) are detected too
open_dataset('eth3d', 'data/ETH3D')                   # two_view_training/<scene>/
open_dataset('pairs', 'my_pairs.csv')
"""

from __future__ import annotations

import os
from pathlib import Path

from mscv_viz.datasets.kitti import KittiDataset
from mscv_viz.datasets.manifest import PairsManifest
from mscv_viz.datasets.middlebury import ETH3DDataset, MiddleburyDataset
from mscv_viz.datasets.sample import Calibration, StereoSample
from mscv_viz.datasets.sceneflow import SceneFlowDataset
from mscv_viz.errors import InputError

DATASET_NAMES = (
    "kitti2015",
    "kitti2012",
    "sceneflow",
    "middlebury2014",
    "eth3d",
    "pairs",
)  # the registry: open_dataset's names
# A folder of datasets (the validation set, `--validation-root`): sub-folder name -> its layout.
FOLDER_LAYOUTS = {
    "kitti2015": "kitti2015",
    "kitti2012": "kitti2012",
    "middlebury2003": "middlebury2014",
    "middlebury2006-opencv": "middlebury2014",
    "middlebury2014": "middlebury2014",
    "eth3d": "eth3d",
    "sceneflow": "sceneflow",
}
SAMPLE_ROOT = Path(__file__).resolve().parents[1] / "samples" / "kitti2015" / "training"  # the bundled KITTI pair

__all__ = [
    "DATASET_NAMES",
    "FOLDER_LAYOUTS",
    "Calibration",
    "ETH3DDataset",
    "KittiDataset",
    "MiddleburyDataset",
    "PairsManifest",
    "SAMPLE_ROOT",
    "SceneFlowDataset",
    "StereoSample",
    "open_dataset",
]


def open_dataset(name: str, root: str | os.PathLike, split: str | None = None):
    """Open dataset `name` (one of DATASET_NAMES) at `root` (for 'pairs': the CSV file).

    `split`: KITTI 'training' (default) or 'testing'; Scene Flow 'TRAIN', 'TEST' or None (both);
    Middlebury and pairs have none.
    """
    if name in ("kitti2015", "kitti2012"):
        return KittiDataset(root, version=int(name[-4:]), split=split or "training")
    if name == "sceneflow":
        return SceneFlowDataset(root, split=split)
    if split is not None and name in ("middlebury2014", "eth3d", "pairs"):
        raise InputError(f"dataset {name!r} has no splits (got split={split!r})")
    if name == "middlebury2014":
        return MiddleburyDataset(root)
    if name == "eth3d":
        return ETH3DDataset(root)
    if name == "pairs":
        return PairsManifest(root)
    raise InputError(f"unknown dataset {name!r} (expected one of {', '.join(DATASET_NAMES)})")
