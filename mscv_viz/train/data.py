"""Training data sources as map-style torch Datasets of augmented crops.

Every item is a pure function of (seed, index), so a resumed run and every DDP rank see
exactly the data an uninterrupted run would.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from mscv_viz.train.augment import augment

VIRTUAL_LENGTH = 10**9  # procedural data is unbounded; samplers need a length
log = logging.getLogger(__name__)


def _image_tensor(a: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).float() / 255.0


def _to_tensor_sample(sample) -> dict:
    img = _image_tensor

    def disp(a: np.ndarray | None) -> torch.Tensor | None:
        return None if a is None else torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None]

    out = {"left": img(sample.left), "right": img(sample.right), "disparity": disp(sample.disparity)}
    if sample.disparity_right is not None:
        out["disparity_right"] = disp(sample.disparity_right)
    return out


class RealStereoCrops(Dataset):
    """Augmented crops of one or more real datasets (Scene Flow, KITTI) read with `open_dataset`."""

    def __init__(self, datasets: list, crop: tuple[int, int], seed: int = 0):
        self.datasets = [d for d in datasets if len(d)]
        if not self.datasets:
            raise ValueError("no training pairs found")
        self.offsets = np.cumsum([0] + [len(d) for d in self.datasets])
        self.crop, self.seed = crop, seed

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> dict:
        k = int(np.searchsorted(self.offsets, index, side="right") - 1)
        sample = self.datasets[k][index - int(self.offsets[k])]
        if sample.disparity is None:
            raise ValueError(f"{sample.name}: no ground truth to train on")
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        out = augment(_to_tensor_sample(sample), self.crop, gen)
        out.pop("disparity_right", None)
        out["real"] = torch.tensor(0.0)  # labelled: the ground truth is the target
        return out


class ProceduralCrops(Dataset):
    """Procedural scenes (mscv_viz.train.procedural) of the crop size; index i uses seed + i."""

    def __init__(self, crop: tuple[int, int], seed: int = 0, config=None, device: str = "cpu"):
        from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

        self._generate = generate_batch
        self.config = config or ProceduralStereoConfig(height=crop[0], width=crop[1], occlusion=False)
        self.seed, self.device = seed, device  # device: where scenes are drawn (cuda: in the main process)

    def __len__(self) -> int:
        return VIRTUAL_LENGTH

    def __getitem__(self, index: int) -> dict:
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        batch = self._generate(1, int(torch.randint(0, 2**62, (1,), generator=gen)), self.config, self.device)
        # Items collate on the CPU with the real pairs' crops; the trainer moves the batch.
        out = {k: batch[k][0].cpu() for k in ("left", "right", "disparity", "disparity_right")}
        if float(torch.rand((), generator=gen)) < 0.5:  # vertical flip, as the paper augments
            out = {k: v.flip(-2) for k, v in out.items()}
        out.pop("disparity_right")
        out["real"] = torch.tensor(0.0)
        return out


class UnlabeledCrops(Dataset):
    """Augmented crops of real pairs without ground truth, for self-supervision.

    Each item's `disparity` is a proxy label: OpenCV SGBM kept only where it is left-right
    consistent (`baselines.sgbm.sgbm_confident_disparity`; NaN elsewhere), computed once per
    pair on the whole image and cached (in memory, and as .npy under `cache_dir` when given, so
    a resumed run does not recompute it). `real` = 1 marks the item for the photometric losses.
    Any reader of `datasets.open_dataset` works (a manifest of pairs, KITTI, Middlebury, Scene
    Flow layouts); ground truth a dataset may have is never read.
    """

    def __init__(self, datasets: list, crop: tuple[int, int], seed: int = 0, cache_dir: str | Path | None = None):
        self.datasets = [d for d in datasets if len(d)]
        if not self.datasets:
            raise ValueError("no unlabeled pairs found")
        self.offsets = np.cumsum([0] + [len(d) for d in self.datasets])
        self.crop, self.seed = crop, seed
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self._memory: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def pair(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(left, right, proxy) of pair `index`: uint8 RGB images and the float32 proxy label."""
        if index not in self._memory:
            k = int(np.searchsorted(self.offsets, index, side="right") - 1)
            sample = self.datasets[k][index - int(self.offsets[k])]
            self._memory[index] = (sample.left, sample.right, self._proxy(sample))
        return self._memory[index]

    def _proxy(self, sample) -> np.ndarray:
        from mscv_viz.baselines.sgbm import sgbm_confident_disparity

        path = None
        if self.cache_dir is not None:
            key = hashlib.sha1(sample.left.tobytes() + sample.right.tobytes()).hexdigest()[:16]
            path = self.cache_dir / f"proxy-{key}.npy"
            if path.is_file():
                return np.load(path)
        proxy = sgbm_confident_disparity(sample.left, sample.right)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, proxy)
            tmp.replace(path)
        return proxy

    def __getitem__(self, index: int) -> dict:
        """Item `index` crops pair index % len(self): indices past the end give new crops."""
        left, right, proxy = self.pair(index % len(self))
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        sample = {
            "left": _image_tensor(left),
            "right": _image_tensor(right),
            "disparity": torch.from_numpy(proxy)[None],
        }
        out = augment(sample, self.crop, gen, p_hflip=0.0)  # no right-view proxy to swap in
        out["real"] = torch.tensor(1.0)
        return out


class MixedCrops(Dataset):
    """Labelled crops (procedural or real ground truth) and unlabeled real crops, interleaved.

    Global item i is real when its hash falls under `real_fraction`, so the mix is a pure
    function of the index (resume and DDP see the same items); a real item i is the unlabeled
    set's item i (pair i mod its length, a crop of its own).
    """

    def __init__(self, labelled: Dataset, unlabeled: UnlabeledCrops, real_fraction: float):
        if not 0.0 < real_fraction <= 1.0:
            raise ValueError(f"real_fraction must be in (0, 1], got {real_fraction}")
        self.labelled, self.unlabeled, self.real_fraction = labelled, unlabeled, real_fraction

    def __len__(self) -> int:
        return max(len(self.labelled), len(self.unlabeled))

    def is_real(self, index: int) -> bool:
        h = int.from_bytes(hashlib.blake2b(index.to_bytes(8, "little"), digest_size=4).digest(), "little")
        return h / 2**32 < self.real_fraction

    def __getitem__(self, index: int) -> dict:
        if self.is_real(index):
            return self.unlabeled[index]
        return self.labelled[index % len(self.labelled)]
