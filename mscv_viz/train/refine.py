"""Training the sub-pixel refinement (model.refinement) over a trained network's frozen weights.

The refinement corrects what the network reads out at inference, so it trains on exactly that:
the base network runs once per pair in eval mode (mode read-out, left-right check, edge-aware
up-sampling, fp32) and its full-resolution disparity and verdicts are kept; each step then crops
pairs with their base disparity and trains the refinement alone (a few GFLOP per crop), fast
enough for thousands of steps on two cores. Two kinds of items, over the pixels that pass the
base's left-right check (the others are filled after the network at inference):

- procedural scenes (train.procedural), drawn once: smooth-L1 to their exact sub-pixel truth;
- real pairs without ground truth (`unlabeled`): SSIM + L1 of the right view warped by the
  refined disparity (ops.photometric), where the match lies inside the right image, plus
  edge-aware smoothness of the residual (a correction that is smooth where the image is; the
  base's slant is not penalised).

No classical matcher's output is read: the teacher of this stage is the pair itself and exact
truth. The result is the base's weights with the trained refinement, its config's `refinement`
on: a checkpoint every loader of weights reads.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from mscv_viz.train.recipe import doc

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefinementConfig:
    """One refinement run. `mscv train-refinement` maps its flags onto these fields."""

    weights: str = doc(
        "mscvnet-lite-thin",
        "the trained network the refinement corrects (a name or a .pt); one with a stage is read out without it, "
        "its stage going on where --grid and --channels are its own",
    )
    grid: int = doc(2, "the stage's grid (config.refinement_grid): 2, or 4 for a fifth of its multiply-adds")
    channels: int = doc(16, "the width of the stage's convolutions (config.refinement_channels): 8-48")
    unlabeled: tuple[str, ...] = ()  # real pairs without truth, as TrainConfig.unlabeled
    steps: int = doc(6000, "optimizer steps")
    batch_size: int = doc(8, "crops per step (half procedural, half real when both are given)")
    crop: tuple[int, int] = doc((192, 384), "training crop (height, width), even")
    lr: float = doc(1e-3, "peak learning rate (Adam, cosine to lr / 100)")
    lr_warmup_steps: int = 50
    procedural_scenes: int = doc(600, "procedural scenes drawn once (0 = real pairs only)")
    procedural_size: tuple[int, int] = (256, 640)
    procedural_fraction: float = doc(0.5, "share of the crops from procedural scenes (with unlabeled pairs)")
    photometric_weight: float = doc(1.0, "real crops: SSIM + L1 of the right view warped by the refined disparity")
    smoothness_weight: float = doc(0.05, "real crops: edge-aware smoothness of the residual")
    photometric_edge_px: float = doc(
        0.0, "real crops: the photometric term skips pixels within 2 px of a step larger than this in the "
        "network's disparity, where a match is partly occluded (0 = it counts everywhere)",
    )  # fmt: skip
    max_pair_pixels: int = doc(1_400_000, "real pairs larger than this are area-resized to it first")
    init_from: str = doc(
        "", "a network with a trained refinement whose stage starts this one (with --steps 0: put on as it is)"
    )
    seed: int = 0
    checkpoint_every: int = doc(250, "steps")
    threads: int = doc(0, "torch threads; 0 = all cores")
    procedural: dict = field(default_factory=lambda: {"low_texture_prob": 0.3, "wide_prob": 0.1})

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> RefinementConfig:
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return RefinementConfig(**kw)


@dataclass
class BasePair:
    """A pair with the base network's read-out: (H, W, 3) uint8 RGB images, (H, W) float32
    disparity, (H, W) bool verdicts, and the truth (procedural scenes only)."""

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    consistent: np.ndarray
    truth: np.ndarray | None = None


def base_read_out(model, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The base network's full-resolution disparity and verdicts for one uint8 RGB pair, as
    inference computes them (inference.run_model, fp32 on every CPU), before hole filling."""
    from mscv_viz.inference import run_model

    out = run_model(model, left, right, precision="fp32")
    disparity = out.disparity[0, 0].float().numpy()
    consistent = np.ones_like(disparity, bool) if out.consistent is None else out.consistent[0, 0].numpy()
    return disparity, consistent


def real_base_pairs(model, unlabeled: tuple[str, ...], max_pixels: int, progress: bool = True) -> list[BasePair]:
    """Every unlabeled pair with the base's read-out (pairs above `max_pixels` area-resized)."""
    import cv2
    from tqdm import tqdm

    from mscv_viz.train.trainer import open_unlabeled

    datasets = [open_unlabeled(spec) for spec in unlabeled]
    pairs = []
    todo = [(d, i) for d in datasets for i in range(len(d))]
    for d, i in tqdm(todo, desc="base read-out, real pairs", unit="pair", disable=not progress):
        sample = d[i]
        left, right = sample.left, sample.right
        H, W = left.shape[:2]
        if H * W > max_pixels:
            f = math.sqrt(max_pixels / (H * W))
            size = (max(16, round(W * f)), max(16, round(H * f)))
            left, right = (cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in (left, right))
        disparity, consistent = base_read_out(model, left, right)
        pairs.append(BasePair(left, right, disparity, consistent))
    return pairs


def procedural_base_pairs(model, cfg: RefinementConfig, progress: bool = True) -> list[BasePair]:
    """cfg.procedural_scenes procedural scenes (seeded by cfg.seed) with the base's read-out."""
    from tqdm import tqdm

    from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

    h, w = cfg.procedural_size
    scene_cfg = replace(ProceduralStereoConfig(height=h, width=w, occlusion=False), **cfg.procedural)
    pairs = []
    for i in tqdm(range(cfg.procedural_scenes), desc="base read-out, procedural", unit="scene", disable=not progress):
        batch = generate_batch(1, cfg.seed * 1_000_003 + i, scene_cfg, "cpu")
        # quantised as a camera's images are (the truth stays exact)
        left, right = ((batch[k][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for k in ("left", "right"))
        disparity, consistent = base_read_out(model, left, right)
        pairs.append(BasePair(left, right, disparity, consistent, batch["disparity"][0, 0].float().numpy()))
    return pairs


def sample_crops(pairs: list[BasePair], n: int, crop: tuple[int, int], gen: np.random.Generator) -> dict:
    """n random crops (pairs drawn uniformly, vertical flips at random) as a batch of tensors:
    left, right (n, 3, h, w); disparity, consistent, truth (n, 1, h, w; truth NaN if none)."""
    h, w = crop
    items = {k: [] for k in ("left", "right", "disparity", "consistent", "truth")}
    for _ in range(n):
        p = pairs[int(gen.integers(len(pairs)))]
        H, W = p.disparity.shape
        ch, cw = min(h, H // 2 * 2), min(w, W // 2 * 2)
        y, x = int(gen.integers(H - ch + 1)), int(gen.integers(W - cw + 1))
        window = (slice(y, y + ch), slice(x, x + cw))
        truth = p.truth[window] if p.truth is not None else np.full((ch, cw), np.nan, np.float32)
        maps = [p.left[window], p.right[window], p.disparity[window], p.consistent[window], truth]
        if gen.random() < 0.5:
            maps = [m[::-1] for m in maps]
        if (ch, cw) != (h, w):  # a pair smaller than the crop: replicate-pad (the pad is masked out)
            pad = ((0, h - ch), (0, w - cw))
            maps = [np.pad(m, pad + ((0, 0),) * (m.ndim - 2), mode="edge") for m in maps[:3]] + [
                np.pad(maps[3], pad), np.pad(maps[4], pad, constant_values=np.nan)]  # fmt: skip
        for key, m in zip(items, maps, strict=True):
            m = np.ascontiguousarray(m)
            items[key].append(torch.from_numpy(m.transpose(2, 0, 1) if m.ndim == 3 else m[None]))
    batch = {k: torch.stack(v) for k, v in items.items()}
    for key in ("left", "right"):
        batch[key] = batch[key].float() / 255.0
    return batch


def refinement_loss(refine, batch: dict, real: torch.Tensor, cfg: RefinementConfig) -> tuple[torch.Tensor, dict]:
    """The objective of one batch (`real` (n,) bool marks the crops without truth) and its terms."""
    from mscv_viz.ops.loss import smooth_l1_loss
    from mscv_viz.ops.photometric import edge_aware_smoothness, photometric_loss, visible_in_right

    left, right, base = batch["left"], batch["right"], batch["disparity"]
    refined, residual = refine(base, left, right)
    consistent = batch["consistent"]
    total, terms = refined.sum() * 0.0, {}
    n = refined.shape[0]
    if (~real).any():
        lab = ~real
        truth = batch["truth"][lab].masked_fill(~consistent[lab], float("nan"))
        loss = smooth_l1_loss(refined[lab], truth)
        total = total + lab.sum() / n * loss
        terms["loss/truth"] = float(loss.detach())
        terms["base_epe"] = float(_epe(base[lab], truth))
        terms["refined_epe"] = float(_epe(refined[lab].detach(), truth))
    if real.any():
        r = real
        valid = consistent[r] & visible_in_right(refined[r].detach())
        if cfg.photometric_edge_px > 0:
            valid &= ~near_disparity_steps(base[r], cfg.photometric_edge_px)
        photometric = photometric_loss(left[r], right[r], refined[r], valid)
        smooth = edge_aware_smoothness(residual[r], left[r], scale_free=False)
        total = total + r.sum() / n * (cfg.photometric_weight * photometric + cfg.smoothness_weight * smooth)
        terms.update({"loss/photometric": float(photometric.detach()), "loss/smoothness": float(smooth.detach())})
    return total, terms


def near_disparity_steps(disparity: torch.Tensor, step_px: float, reach: int = 2) -> torch.Tensor:
    """(B, 1, H, W) bool: pixels within `reach` px of a jump of more than `step_px` between two
    neighbours of `disparity` (a depth edge, where one view sees what the other does not)."""
    import torch.nn.functional as F

    dx = (disparity[..., :, 1:] - disparity[..., :, :-1]).abs() > step_px
    dy = (disparity[..., 1:, :] - disparity[..., :-1, :]).abs() > step_px
    steps = F.pad(dx, (0, 1)) | F.pad(dx, (1, 0)) | F.pad(dy, (0, 0, 0, 1)) | F.pad(dy, (0, 0, 1, 0))
    return F.max_pool2d(steps.float(), 2 * reach + 1, 1, reach) > 0


def _epe(pred: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    valid = torch.isfinite(truth)
    return (pred - truth).abs()[valid].mean() if valid.any() else torch.tensor(float("nan"))


def _lr(cfg: RefinementConfig, step: int) -> float:
    t = min(1.0, step / max(1, cfg.steps))
    lr = cfg.lr / 100 + 0.5 * (cfg.lr - cfg.lr / 100) * (1 + math.cos(math.pi * t))
    return lr * min(1.0, (step + 1) / max(1, cfg.lr_warmup_steps))


def refined_network(weights: str, grid: int | None = None, channels: int | None = None):
    """Plain MSCVNet with the refinement on and `weights` loaded: the refinement starts fresh (its
    last convolution zero: the base's output exactly), or continues where `weights` already has
    one of that grid and width. `grid` / `channels` None keep the base's
    config.refinement_grid / refinement_channels."""
    from mscv_viz.inference import weights_path
    from mscv_viz.model.checkpoint import model_from_checkpoint
    from mscv_viz.model.mscvnet import MSCVNet, without_refinement

    base, _ = model_from_checkpoint(weights_path(weights), "cpu")
    grid = base.config.refinement_grid if grid is None else grid
    channels = base.config.refinement_channels if channels is None else channels
    net = MSCVNet(
        replace(base.config, refinement=True, refinement_grid=grid, refinement_channels=channels), base.normalisation
    )
    state = base.state_dict()
    if (grid, channels) != (base.config.refinement_grid, base.config.refinement_channels):
        state = without_refinement(state)  # another stage: a fresh one
    missing, unexpected = net.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith("refine.") for k in missing):
        raise RuntimeError(f"{weights}: does not fit its own config ({unexpected or missing})")
    return net.eval()


def unrefined_network(net):
    """`net` (an MSCVNet) without its refinement stage, prepared as inference runs it
    (`accelerate`): what the stage corrects."""
    from mscv_viz.accel import accelerate
    from mscv_viz.model.mscvnet import MSCVNet, without_refinement

    base = MSCVNet(replace(net.config, refinement=False), net.normalisation)
    base.load_state_dict(without_refinement(net.state_dict()))
    return accelerate(base.eval())


def _start_refinement_from(net, path: str) -> None:
    """Load the refinement stage of the network at `path` into `net` (the rest stays `net`'s)."""
    from mscv_viz.inference import weights_path
    from mscv_viz.model.checkpoint import read_checkpoint

    state = read_checkpoint(weights_path(path))["state_dict"]
    stage = {k.removeprefix("refine."): v.float() for k, v in state.items() if k.startswith("refine.")}
    if not stage:
        raise ValueError(f"{path}: has no refinement stage to start from")
    net.refine.load_state_dict(stage)


def train_refinement(cfg: RefinementConfig, out_dir: str | Path, resume: bool = False, progress: bool = True) -> Path:
    """Train per `cfg`; writes `out_dir/last.pt` (a loadable MSCVNet checkpoint with the
    refinement, and the run's state to resume from) and returns it."""
    from tqdm import tqdm

    from mscv_viz.model.checkpoint import read_checkpoint, save_checkpoint
    from mscv_viz.sinks.rerun_training import TrainingRecorder

    out_dir = Path(out_dir)
    last = out_dir / "last.pt"
    payload = read_checkpoint(last) if resume and last.is_file() else None
    if payload is not None:
        cfg = RefinementConfig.from_dict(payload["training"]["refinement_config"])
    torch.set_num_threads(cfg.threads or (os.cpu_count() or 1))
    torch.manual_seed(cfg.seed)
    net = refined_network(cfg.weights, cfg.grid, cfg.channels)  # a refined network's stage trains on
    if payload is None and cfg.init_from:
        _start_refinement_from(net, cfg.init_from)
    out_dir.mkdir(parents=True, exist_ok=True)
    optimizer = torch.optim.Adam(net.refine.parameters(), lr=cfg.lr)
    step, wall = 0, 0.0
    if payload is not None:
        net.load_state_dict(payload["state_dict"])
        optimizer.load_state_dict(payload["training"]["optimizer"])
        step, wall = payload["training"]["step"], payload["training"]["wall_s"]

    def save() -> None:
        training = {"optimizer": optimizer.state_dict(), "step": step, "wall_s": wall,
                    "refinement_config": cfg.to_dict()}  # fmt: skip
        provenance = {"made_by": "mscv train-refinement", "base_weights": str(cfg.weights), "steps": step,
                      "wall_s": round(wall, 1), "refinement_config": cfg.to_dict()}  # fmt: skip
        save_checkpoint(last, net, provenance=provenance, training=training)

    if step >= cfg.steps:  # nothing to train (--steps 0 with init_from: the stage put on as it is)
        save()
        return last
    base = unrefined_network(net)  # the file's own weights: net's but its stage
    pairs_real = real_base_pairs(base, cfg.unlabeled, cfg.max_pair_pixels, progress) if cfg.unlabeled else []
    pairs_proc = procedural_base_pairs(base, cfg, progress) if cfg.procedural_scenes else []
    if not pairs_real and not pairs_proc:
        raise ValueError("nothing to train on: give unlabeled pairs or procedural_scenes > 0")
    del base
    refine = net.refine.train()
    recorder = TrainingRecorder(out_dir / f"refine-from-{step:07d}.rrd")
    if pairs_proc and pairs_real:  # crops per step from procedural scenes, the rest real
        n_proc = min(cfg.batch_size, round(cfg.batch_size * cfg.procedural_fraction))
    else:
        n_proc = cfg.batch_size if pairs_proc else 0
    bar = tqdm(total=cfg.steps, initial=step, desc="refinement", unit="step", disable=not progress)
    while step < cfg.steps:
        t0 = time.perf_counter()
        gen = np.random.default_rng([cfg.seed, step])  # a pure function of the step: resumes exactly
        parts = [sample_crops(pairs_proc, n_proc, cfg.crop, gen)] if n_proc else []
        if cfg.batch_size - n_proc:
            parts.append(sample_crops(pairs_real, cfg.batch_size - n_proc, cfg.crop, gen))
        batch = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        real = torch.arange(cfg.batch_size) >= n_proc
        for group in optimizer.param_groups:
            group["lr"] = _lr(cfg, step)
        loss, terms = refinement_loss(refine, batch, real, cfg)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(refine.parameters(), 1.0)
        optimizer.step()
        step += 1
        wall += time.perf_counter() - t0
        bar.update(1)
        bar.set_postfix({k.split("/")[-1]: f"{v:.3f}" for k, v in terms.items()}, refresh=False)
        if step % 10 == 0:
            recorder.log_scalars(step, {"loss/total": float(loss.detach()), **terms, "lr": _lr(cfg, step)})
        if not progress and (step % 100 == 0 or step == cfg.steps):
            figures = " ".join(f"{k} {v:.4f}" for k, v in terms.items())
            print(f"refinement: step {step}/{cfg.steps} {figures}", flush=True)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            save()
    bar.close()
    recorder.close()
    return last
