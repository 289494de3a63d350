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


def _pair_domain(dataset, i: int) -> str:
    """Which domain pair i of a dataset belongs to: a manifest's first folder (`eth3d/...`), else
    the dataset's own name (`kitti2015`)."""
    names = getattr(dataset, "names", None)
    if names is not None and "/" in names[i]:
        return names[i].split("/")[0]
    return getattr(dataset, "name", type(dataset).__name__)


def _proxy_job(args) -> None:
    """Worker of `UnlabeledCrops.precompute`: one pair (two .npy images) to its proxy label's cache file."""
    left_path, right_path, teacher, path = args
    from mscv_viz.train.proxy import network_weights, proxy_labels

    if network_weights(teacher) is not None:  # a "self:" network in each worker: one thread apiece
        import torch

        torch.set_num_threads(1)

    _save(Path(path), proxy_labels(np.load(left_path), np.load(right_path), teacher))


def _save(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, array)
    tmp.replace(path)


class UnlabeledCrops(Dataset):
    """Augmented crops of real pairs without ground truth, for self-supervision.

    Each item's `disparity` is a proxy label (`train.proxy.proxy_labels` of `teacher`: NaN
    where the classical teacher is unsure), computed once per pair on the whole image and cached
    (in memory, and as .npy under `cache_dir` when given, so a resumed run does not recompute it).
    `real` = 1 marks the item for the photometric losses. Any reader of `datasets.open_dataset`
    works (a manifest of pairs, KITTI, Middlebury, Scene Flow layouts); ground truth a dataset may
    have is never read.

    sampling: "domain" draws item i's domain (a manifest's first folder, or a dataset) with
    probability proportional to the square root of its pair count, then a pair of it, so that
    the 43 frames of one driving clip do not drown a domain of 5 Middlebury scenes, and a
    1-pair domain is not repeated 40 times as often as under uniform domains; "pairs" takes
    pair i mod len (runs made before domains were weighted).
    """

    def __init__(
        self,
        datasets: list,
        crop: tuple[int, int],
        seed: int = 0,
        cache_dir: str | Path | None = None,
        teacher: str = "census-sgm",
        sampling: str = "domain",
    ):
        from mscv_viz.train.proxy import PROXY_TEACHERS, network_weights

        if sampling not in ("domain", "pairs"):
            raise ValueError(f"sampling must be 'domain' or 'pairs', got {sampling!r}")
        if teacher not in PROXY_TEACHERS and network_weights(teacher) is None:
            raise ValueError(f"unknown proxy teacher {teacher!r}; choose one of {', '.join(PROXY_TEACHERS)}")
        self.datasets = [d for d in datasets if len(d)]
        if not self.datasets:
            raise ValueError("no unlabeled pairs found")
        self.offsets = np.cumsum([0] + [len(d) for d in self.datasets])
        self.crop, self.seed, self.teacher, self.sampling = crop, seed, teacher, sampling
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self._memory: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.domains = [_pair_domain(d, i) for d in self.datasets for i in range(len(d))]
        names = sorted(set(self.domains))
        self._domain_pairs = [np.flatnonzero([dom == n for dom in self.domains]) for n in names]
        weights = np.sqrt([len(p) for p in self._domain_pairs])
        self.domain_weights = {n: float(w) for n, w in zip(names, weights / weights.sum(), strict=True)}
        self._domain_cdf = np.cumsum(weights / weights.sum())

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _sample(self, index: int):
        k = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return self.datasets[k][index - int(self.offsets[k])]

    def pair(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(left, right, proxy) of pair `index`: uint8 RGB images and the float32 proxy label."""
        if index not in self._memory:
            sample = self._sample(index)
            self._memory[index] = (sample.left, sample.right, self._proxy(sample))
        return self._memory[index]

    def _cache_path(self, sample) -> Path | None:
        if self.cache_dir is None:
            return None
        key = hashlib.sha1(sample.left.tobytes() + sample.right.tobytes()).hexdigest()[:16]
        from mscv_viz.train.proxy import teacher_key

        prefix = "proxy" if self.teacher == "sgbm" else f"proxy-{teacher_key(self.teacher)}"  # "sgbm": older runs
        return self.cache_dir / f"{prefix}-{key}.npy"

    def _proxy(self, sample) -> np.ndarray:
        from mscv_viz.train.proxy import proxy_labels

        path = self._cache_path(sample)
        if path is not None and path.is_file():
            return np.load(path)
        proxy = proxy_labels(sample.left, sample.right, self.teacher)
        if path is not None:
            _save(path, proxy)
        return proxy

    def precompute(self, workers: int = 1) -> dict[str, float]:
        """Compute and cache every pair's proxy label (`workers` processes, a progress bar; a
        network teacher in this process, on its threads) and return the labelled share of each
        domain's pixels. Needs `cache_dir`."""
        from tqdm import tqdm

        from mscv_viz.train.proxy import NETWORK_TEACHER

        if self.teacher.startswith(NETWORK_TEACHER):
            workers = 1  # the network alone, on this process's threads ("self:" is mostly census + SGM: pooled)

        if self.cache_dir is None:
            raise ValueError("precompute needs a cache_dir")
        paths = [self._cache_path(self._sample(i)) for i in range(len(self))]
        todo = [i for i, path in enumerate(paths) if not path.is_file()]
        bar = tqdm(total=len(todo), desc=f"{self.teacher} proxy labels", unit="pair", disable=not todo)
        if workers <= 1:
            for i in todo:
                self._proxy(self._sample(i))
                bar.update()
        else:
            import multiprocessing as mp

            staging = self.cache_dir / "staging"  # workers read each pair from .npy, whatever its layout
            jobs = []
            for i in todo:
                sample = self._sample(i)
                lp, rp = staging / f"{paths[i].stem}-left.npy", staging / f"{paths[i].stem}-right.npy"
                _save(lp, sample.left)
                _save(rp, sample.right)
                jobs.append((str(lp), str(rp), self.teacher, str(paths[i])))
            with mp.get_context("spawn").Pool(workers) as pool:
                for _ in pool.imap_unordered(_proxy_job, jobs):
                    bar.update()
            for lp, rp, _, _ in jobs:
                Path(lp).unlink(missing_ok=True)
                Path(rp).unlink(missing_ok=True)
        bar.close()
        shares: dict[str, list[float]] = {}
        for domain, path in zip(self.domains, paths, strict=True):
            shares.setdefault(domain, []).append(float(np.isfinite(np.load(path)).mean()))
        return {d: float(np.mean(v)) for d, v in sorted(shares.items())}

    def pair_of_item(self, index: int) -> int:
        """Which pair item `index` crops (see `sampling`)."""
        if self.sampling == "pairs":
            return index % len(self)
        gen = np.random.default_rng([self.seed, index, 7])
        domain = int(np.searchsorted(self._domain_cdf, gen.random() * self._domain_cdf[-1], side="right"))
        pairs = self._domain_pairs[min(domain, len(self._domain_pairs) - 1)]
        return int(pairs[gen.integers(len(pairs))])

    def __getitem__(self, index: int) -> dict:
        """Item `index` crops pair `pair_of_item(index)`: indices past the end give new crops."""
        left, right, proxy = self.pair(self.pair_of_item(index))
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
