"""Training data sources as map-style torch Datasets of augmented crops.

Every item is a pure function of (seed, index), so a resumed run and every DDP rank see
exactly the data an uninterrupted run would.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from mscv_viz.train.augment import augment

VIRTUAL_LENGTH = 10**9  # procedural data is unbounded; samplers need a length


def _to_tensor_sample(sample) -> dict:
    def img(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).float() / 255.0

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
        return out


class ProceduralCrops(Dataset):
    """Procedural scenes (mscv_viz.train.procedural) of the crop size; index i uses seed + i."""

    def __init__(self, crop: tuple[int, int], seed: int = 0, config=None):
        from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

        self._generate = generate_batch
        self.config = config or ProceduralStereoConfig(height=crop[0], width=crop[1], occlusion=False)
        self.seed = seed

    def __len__(self) -> int:
        return VIRTUAL_LENGTH

    def __getitem__(self, index: int) -> dict:
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        batch = self._generate(1, gen, self.config)
        out = {k: batch[k][0] for k in ("left", "right", "disparity", "disparity_right")}
        if float(torch.rand((), generator=gen)) < 0.5:  # vertical flip, as the paper augments
            out = {k: v.flip(-2) for k, v in out.items()}
        out.pop("disparity_right")
        return out
