"""`mscv train`: one loop for the CPU synthetic run, Scene Flow and KITTI, single process or DDP.

Under `torchrun --nproc_per_node N` the same command runs DistributedDataParallel (gloo on CPU,
nccl on GPU) with a distributed sampler; logging, validation and checkpoints happen on rank 0.
Checkpoints hold model, optimizer, step, RNG states and both configs, and are written
atomically; `--resume` continues exactly (data items are pure functions of their index).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import os
import random
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler

from mscv_viz.accel import accelerate
from mscv_viz.config import preset
from mscv_viz.errors import CheckpointError, InputError
from mscv_viz.model.checkpoint import model_from_checkpoint, read_checkpoint, save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet, without_refinement
from mscv_viz.ops.discontinuity import discontinuity_mask
from mscv_viz.ops.loss import mscv_loss, smooth_l1_loss, valid_disparity
from mscv_viz.train.recipe import TrainConfig, learning_rate

log = logging.getLogger(__name__)


class StepSampler(Sampler[int]):
    """Indices for this rank from global position `start` on; shuffled per epoch for finite data.

    Global sample k of the run goes to rank k % world, so a resumed or distributed run reads the
    same items as one uninterrupted process would (the role of DistributedSampler, plus resume).
    """

    def __init__(self, length: int, rank: int, world: int, start: int, seed: int, shuffle: bool):
        self.length, self.rank, self.world, self.start, self.seed, self.shuffle = (
            length,
            rank,
            world,
            start,
            seed,
            shuffle,
        )

    def __iter__(self):
        k = self.start * self.world + self.rank
        perm, epoch = None, -1
        while True:
            e, i = divmod(k, self.length)
            if self.shuffle:
                if e != epoch:
                    perm, epoch = (
                        torch.randperm(self.length, generator=torch.Generator().manual_seed(self.seed + e)),
                        e,
                    )
                yield int(perm[i])
            else:
                yield i
            k += self.world

    def __len__(self) -> int:
        return self.length


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)


def build_training_data(cfg: TrainConfig, cache_dir: Path | None = None):
    """The map-style dataset a config trains on, and whether it is finite (shuffled per epoch).

    With cfg.unlabeled, real pairs without ground truth are mixed in (MixedCrops); their proxy
    labels are cached under `cache_dir`."""
    from mscv_viz.train.data import MixedCrops, UnlabeledCrops

    if cfg.data == "none" and not cfg.unlabeled:
        raise InputError("data 'none' trains on real pairs without ground truth only: give unlabeled pairs")
    unlabeled = None
    if cfg.unlabeled:
        unlabeled = UnlabeledCrops(
            [open_unlabeled(spec) for spec in cfg.unlabeled],
            cfg.crop,
            cfg.seed,
            cache_dir,
            teacher=cfg.proxy_teacher,
            sampling=cfg.real_sampling,
        )
    if cfg.data == "none":  # adaptation: the real pairs alone, shuffled per epoch
        return unlabeled, True
    labelled, finite = _labelled_data(cfg)
    if unlabeled is None:
        return labelled, finite
    return MixedCrops(labelled, unlabeled, cfg.real_fraction), finite


def open_unlabeled(spec: str):
    """A dataset of pairs from "LAYOUT:ROOT" (LAYOUT one of datasets.DATASET_NAMES) or a manifest path."""
    from mscv_viz.datasets import DATASET_NAMES, open_dataset

    layout, sep, root = spec.partition(":")
    if sep and layout in DATASET_NAMES:
        return open_dataset(layout, root)
    path = Path(spec)
    if path.is_dir() and (path / "pairs.csv").is_file():
        path = path / "pairs.csv"
    return open_dataset("pairs", path)


def _procedural_value(name: str, default, value):
    """A procedural field's value with its default's type: numbers from the command line (and
    ranges from a checkpoint's JSON, as lists) arrive as floats."""
    if isinstance(default, tuple):
        if not isinstance(value, (tuple, list)) or len(value) != len(default):
            example = ",".join(map(str, default))
            raise ValueError(f"procedural data: {name} takes {len(default)} numbers ({name}={example})")
        return tuple(type(d)(v) for d, v in zip(default, value))
    if isinstance(value, (tuple, list)):
        raise ValueError(f"procedural data: {name} takes one number, got {value}")
    return type(default)(value)


def _labelled_data(cfg: TrainConfig):
    from mscv_viz.train.data import ProceduralCrops, RealStereoCrops

    if cfg.data == "procedural":
        from mscv_viz.train.procedural import ProceduralStereoConfig

        known = {f.name: f for f in dataclasses.fields(ProceduralStereoConfig)}
        unknown = sorted(set(cfg.procedural) - set(known))
        if unknown:
            raise ValueError(f"procedural data has no field {', '.join(unknown)}; fields: {', '.join(known)}")
        fields = {k: _procedural_value(k, known[k].default, v) for k, v in cfg.procedural.items()}
        config = ProceduralStereoConfig(**{"height": cfg.crop[0], "width": cfg.crop[1], "occlusion": False, **fields})
        if cfg.procedural_device != "cpu" and cfg.num_workers:
            raise InputError(f"procedural_device {cfg.procedural_device!r} draws in the main process: num_workers 0")
        return ProceduralCrops(cfg.crop, cfg.seed, config, cfg.procedural_device), False
    from mscv_viz.datasets import open_dataset

    names = {
        "sceneflow": ["sceneflow"],
        "kitti": ["kitti2012", "kitti2015"],
        "kitti2015": ["kitti2015"],
        "kitti2012": ["kitti2012"],
    }.get(cfg.data)
    if names is None:
        raise ValueError(f"unknown training data {cfg.data!r}")
    if len(cfg.data_roots) != len(names):
        raise ValueError(
            f"--data {cfg.data} needs {len(names)} root folder(s) ({', '.join(names)}), got {len(cfg.data_roots)}"
        )
    split = {"sceneflow": "TRAIN"}.get(cfg.data, "training")
    return RealStereoCrops([open_dataset(n, r, split) for n, r in zip(names, cfg.data_roots)], cfg.crop, cfg.seed), True


def _setup_distributed() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = dist.get_rank() if dist.is_initialized() else 0
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def out_of_view_as_invalid(gt: torch.Tensor) -> torch.Tensor:
    """gt with NaN where x - d < 0: those left pixels see past the right image's left edge, so
    nothing there can be matched (in a 320-px crop with d up to 190, over half of a wide scene)."""
    x = torch.arange(gt.shape[-1], device=gt.device, dtype=gt.dtype)
    return gt.masked_fill(x - gt < 0, float("nan"))


def compute_loss(cfg: TrainConfig, step: int, pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, str]:
    """Smooth-L1 warm-up, then the configured loss (the paper's, with the discontinuity mask)."""
    if step < cfg.loss_warmup_steps or cfg.loss == "smooth_l1":
        return smooth_l1_loss(pred, gt), "smooth_l1"
    mask = discontinuity_mask(gt) if cfg.loss_lambda else None
    return mscv_loss(pred, gt, mask, tau=cfg.loss_tau, lam=cfg.loss_lambda), "paper"


def training_loss(
    cfg: TrainConfig, step: int, out, left: torch.Tensor, right: torch.Tensor, target: torch.Tensor, real: torch.Tensor
) -> tuple[torch.Tensor, dict[str, float]]:
    """The whole objective of one batch and its terms (for logging).

    Labelled items (real == 0): `compute_loss` against their ground truth. Real items without
    ground truth (real == 1): proxy_weight * smooth-L1 to their proxy label + photometric_weight *
    SSIM + L1 of the right view warped by the prediction, over the pixels that pass the
    left-right check (`self_supervised_valid`) + smoothness_weight * edge-aware smoothness. Each
    part is weighted by its share of the batch. With volume_loss_weight, every item with a
    target also trains corr_s2 (and corr_s4 at half weight) by itself (`volume_matching_loss`);
    with head_ce_weight, the head's logits too (the same cross-entropy at temperature 1: a peak
    at the target is what the mode read-out, `ops.readout.mode_disparity`, returns).
    """
    from mscv_viz.ops.loss import volume_matching_loss
    from mscv_viz.ops.photometric import edge_aware_smoothness, photometric_loss

    pred = out.disparity.float()
    is_real = real > 0.5
    B, n_real = pred.shape[0], int(is_real.sum())
    total, terms = pred.sum() * 0.0, {}
    if n_real < B:
        lab = ~is_real
        loss, name = compute_loss(cfg, step, pred[lab], target[lab])
        total = total + (B - n_real) / B * loss
        terms[f"loss/{name}"] = float(loss.detach())
    if n_real:
        p, l, r = pred[is_real], left[is_real].float(), right[is_real].float()
        valid = self_supervised_valid(out.stages, is_real, p)
        photometric = photometric_loss(l, r, p, valid)
        smooth = edge_aware_smoothness(p, l)
        proxy = smooth_l1_loss(p, target[is_real])
        real_loss = cfg.proxy_weight * proxy + cfg.photometric_weight * photometric + cfg.smoothness_weight * smooth
        total = total + n_real / B * real_loss
        terms.update({"loss/proxy": float(proxy.detach()), "loss/photometric": float(photometric.detach()),
                      "loss/smoothness": float(smooth.detach())})  # fmt: skip
    stages = out.stages
    if cfg.volume_loss_weight and stages is not None and stages.corr_s2 is not None:
        t = cfg.volume_temperature
        volume = volume_matching_loss(stages.corr_s2, target, 2, t)
        volume = volume + 0.5 * volume_matching_loss(stages.corr_s4, target, 4, t)
        total = total + cfg.volume_loss_weight * volume
        terms["loss/volume"] = float(volume.detach())
    if cfg.head_ce_weight and stages is not None and stages.logits_s2 is not None:
        head_ce = volume_matching_loss(stages.logits_s2, target, 2)
        total = total + cfg.head_ce_weight * head_ce
        terms["loss/head_ce"] = float(head_ce.detach())
    return total, terms


def self_supervised_valid(stages, rows: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """(n, 1, H, W) bool: pixels of the selected batch items whose photometric error counts.

    With the soft-argmin head, the left-right check the model runs at inference, on its own
    training logits (detached): the right view's disparity from the same logits must agree
    within 1 px at 1/2 resolution and the match must fall inside the right image. Otherwise
    (regression head) the prediction's own geometry decides (`visible_in_right`).
    """
    from mscv_viz.ops.consistency import (
        left_right_consistent,
        right_view_logits,
        soft_argmin_rows,
        verdicts_to_full_resolution,
    )
    from mscv_viz.ops.photometric import visible_in_right

    if stages is None or stages.logits_s2 is None:
        return visible_in_right(disparity.detach())
    with torch.no_grad():
        logits = stages.logits_s2[rows].float()
        left = stages.disparity_s2[rows][:, 0].float()
        right = soft_argmin_rows(right_view_logits(logits))
        return verdicts_to_full_resolution(left_right_consistent(left, right, 1.0), disparity.shape[-2:])


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    steps: int | None = None,
    time_limit_s: float | None = None,
) -> Path:
    """Train per `cfg`, writing `out_dir/last.pt` (and `best.pt` by validation). Returns last.pt.

    resume: continue from `out_dir/last.pt` if it exists; the checkpoint's training config is
    used as it was, so the run continues exactly. steps: a new total number of steps (e.g. to
    train longer on resume; with the cosine schedule this reshapes the remaining decay).
    stop_after: stop after this many steps of this invocation. time_limit_s: stop (with a
    checkpoint) once this invocation has trained this many seconds (`scripts/gpu_train.py`).
    """
    out_dir = Path(out_dir)
    rank, world, device = _setup_distributed()
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // world))
    last = out_dir / "last.pt"
    payload = _resume_payload(last) if resume and last.is_file() else None
    if payload is not None:
        cfg = TrainConfig.from_dict(payload["training"]["train_config"])
    if steps is not None:
        cfg = replace(cfg, steps=steps)
    torch.manual_seed(cfg.seed)
    model, optimizer, (start, best, wall) = _model_and_optimizer(cfg, device, payload)
    teacher = None
    if cfg.teacher:
        teacher, _ = model_from_checkpoint(cfg.teacher, device)
        teacher = accelerate(teacher.requires_grad_(False))  # inference only: through the seam
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    loader = _training_loader(cfg, out_dir, rank, world, start)

    end = cfg.steps if stop_after is None else min(cfg.steps, start + stop_after)
    recorder, bar = _run_outputs(cfg, out_dir, rank, progress, start, end)
    use_bf16 = training_uses_bf16(cfg, device)
    _train_mode(net, cfg)
    step, t_last, data_wait = start, time.perf_counter(), 0.0
    batches = iter(loader)

    def save(path: Path) -> None:
        training = {
            "optimizer": optimizer.state_dict(),
            "step": step,
            "rng": _rng_state(),
            "train_config": cfg.to_dict(),
            "best_metric": best,
            "wall_s": wall,
        }
        save_checkpoint(path, model, provenance=_provenance(cfg, step, wall), training=training)

    t_start = time.perf_counter()
    while step < end:
        if time_limit_s is not None and time.perf_counter() - t_start > time_limit_s:
            log.info("time limit of %.0f s reached at step %d", time_limit_s, step)
            if rank == 0:
                save(last)
            break
        t0 = time.perf_counter()
        batch = next(batches)
        data_wait += time.perf_counter() - t0
        lr = learning_rate(cfg, step)
        for group in optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        left, gt, pred, loss_value, terms, grad_norm = _train_step(
            cfg, step, net, model, optimizer, teacher, batch, device, use_bf16
        )
        step += 1
        now = time.perf_counter()
        dt, t_last = now - t_last, now
        wall += dt
        if rank != 0:
            continue
        scalars = {"loss/total": loss_value, **terms, "lr": lr, "samples_per_s": cfg.batch_size * world / dt,
                   "s_per_step": dt, "data_wait_s": data_wait / cfg.log_every, "grad_norm": grad_norm}  # fmt: skip
        if _report_step(cfg, step, end, bar, recorder, scalars, gt, pred):
            data_wait = 0.0
        if step % (cfg.log_every * 20) == 0:
            recorder.log_sample(step, left[0], gt[0, 0], pred[0, 0].detach())
        if cfg.validate_every and step % cfg.validate_every == 0:
            metric = _validate(model, cfg, step, recorder, out_dir)
            if metric < best:
                best = metric
                save(out_dir / "best.pt")
            _train_mode(net, cfg)
        if step % cfg.checkpoint_every == 0 or step == end:
            save(last)
    if bar is not None:
        bar.close()
    if world > 1:
        _check_ranks_agree(model, last, rank, world)
    if recorder is not None:
        recorder.close()
    return last


def _run_outputs(cfg: TrainConfig, out_dir: Path, rank: int, progress: bool, start: int, end: int):
    """(Rerun recorder, progress bar) of rank 0, each None elsewhere (the bar also without progress)."""
    if rank != 0:
        return None, None
    from tqdm import tqdm

    from mscv_viz.sinks.rerun_training import TrainingRecorder

    out_dir.mkdir(parents=True, exist_ok=True)
    recorder = TrainingRecorder(out_dir / f"train-from-{start:07d}.rrd")
    bar = tqdm(total=end, initial=start, desc=cfg.name, unit="step", dynamic_ncols=True) if progress else None
    return recorder, bar


def _model_and_optimizer(cfg: TrainConfig, device: torch.device, payload: dict | None):
    """The model of cfg's preset (started from cfg.init_from, or resumed from `payload`), its Adam
    optimizer, and (start step, best validation metric, wall seconds so far)."""
    model_cfg = replace(
        preset(cfg.model_preset),
        loss_lambda=cfg.loss_lambda,
        **{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.model_overrides.items()},
    )
    model = MSCVNet(model_cfg).to(device)
    optimizer = torch.optim.Adam(parameter_groups(model, cfg), lr=cfg.lr, betas=(0.9, 0.999))
    progress = (0, math.inf, 0.0)
    if payload is None and cfg.init_from:
        _start_from(model, cfg)
    if payload is not None:
        model.load_state_dict(payload["state_dict"])
        optimizer.load_state_dict(payload["training"]["optimizer"])
        training = payload["training"]
        progress = (training["step"], training.get("best_metric", math.inf), training.get("wall_s", 0.0))
        _set_rng_state(training["rng"])
    return model.to(memory_format=torch.channels_last), optimizer, progress


def _start_from(model: MSCVNet, cfg: TrainConfig) -> None:
    """Load cfg.init_from's weights into `model`; cfg.reinit prefixes and pooled-context blocks
    the checkpoint lacks keep their fresh initialisation, and a refinement stage the model lacks
    is left out (a refined network starts a run as its base)."""
    init = read_checkpoint(cfg.init_from)
    try:
        state = {k: v.float() if v.is_floating_point() else v for k, v in init["state_dict"].items()}
        fresh = model.state_dict()
        base = state if model.config.refinement else without_refinement(state)
        if len(base) < len(state):  # a shipped file's base: its stage trains apart (mscv train-refinement)
            log.info(
                "--init-from %s: its refinement stage left out (%d tensors)", cfg.init_from, len(state) - len(base)
            )
            state = base
        for k in state:  # cfg.reinit: these keep their fresh initialisation
            if k.startswith(cfg.reinit) and cfg.reinit:
                state[k] = fresh[k]
        added = [k for k in fresh if k not in state and ".context." in k]  # blocks that start as identity
        state.update({k: fresh[k] for k in added})
        if added:
            log.info("--init-from %s: %d tensors of the pooled-context blocks start fresh", cfg.init_from, len(added))
        model.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(
            f"{cfg.init_from}: weights do not fit --model-preset {cfg.model_preset}: {str(e).splitlines()[0]}"
        ) from e


def _training_loader(cfg: TrainConfig, out_dir: Path, rank: int, world: int, start: int) -> DataLoader:
    """The run's data (proxy labels computed first, on rank 0), batched from item start * batch."""
    dataset, shuffle = build_training_data(cfg, out_dir / "proxy-cache")
    real_pairs = getattr(dataset, "unlabeled", dataset if cfg.data == "none" else None)
    if real_pairs is not None and rank == 0:  # every pair's label once, before the first step
        shares = real_pairs.precompute(workers=min(2, os.cpu_count() or 1))
        log.info("%s proxy labels, labelled share of the pixels per domain: %s", cfg.proxy_teacher,
                 ", ".join(f"{d} {v:.0%}" for d, v in shares.items()))  # fmt: skip
    sampler = StepSampler(len(dataset), rank, world, start * cfg.batch_size, cfg.seed, shuffle)
    return DataLoader(
        dataset,
        batch_size=cfg.batch_size,
        sampler=sampler,
        num_workers=cfg.num_workers,
        worker_init_fn=_worker_init if cfg.num_workers else None,
        drop_last=True,
        persistent_workers=cfg.num_workers > 0,
        prefetch_factor=4 if cfg.num_workers else None,
    )


def _train_step(cfg, step, net, model, optimizer, teacher, batch, device, use_bf16):
    """One optimizer step: (left, target, prediction, loss, loss terms, gradient norm)."""
    left = batch["left"].to(device).contiguous(memory_format=torch.channels_last)
    right = batch["right"].to(device).contiguous(memory_format=torch.channels_last)
    real = batch["real"].to(device) if "real" in batch else torch.zeros(left.shape[0], device=device)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
        if teacher is not None:  # distillation: the teacher's disparity on every pixel is the target
            with torch.no_grad():
                gt = teacher(left, right).disparity.float()
        else:
            gt = batch["disparity"].to(device)
            if cfg.ignore_out_of_view:
                gt = out_of_view_as_invalid(gt)
        needs_stages = bool(cfg.volume_loss_weight or cfg.head_ce_weight) or bool(real.any())
        out = net(left, right, return_stages=needs_stages)
    loss, terms = training_loss(cfg, step, out, left, right, gt, real)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
    optimizer.step()
    return left, gt, out.disparity, float(loss.detach()), terms, float(grad_norm)


def _report_step(cfg: TrainConfig, step: int, end: int, bar, recorder, scalars: dict, gt, pred) -> bool:
    """The progress bar, and every cfg.log_every steps the Rerun scalars (with the batch's EPE and
    D1) and, without a bar, a plain line every 10 of them. True when the scalars were logged."""
    with torch.no_grad():
        valid = valid_disparity(gt)
        err = (pred.detach().float() - gt).abs()[valid]
        epe = float(err.mean()) if err.numel() else float("nan")
        d1 = float(((err > 3) & (err > 0.05 * gt[valid])).float().mean() * 100) if err.numel() else float("nan")
    loss, lr = scalars["loss/total"], scalars["lr"]
    if bar is not None:
        sps = f"{scalars['samples_per_s']:.1f}"
        bar.set_postfix(loss=f"{loss:.3f}", epe=f"{epe:.2f}", lr=f"{lr:.1e}", sps=sps, refresh=False)
        bar.update(1)
    if not (step % cfg.log_every == 0 or step == end):
        return False
    recorder.log_scalars(step, {**scalars, "train/epe": epe, "train/d1": d1})
    if bar is None and (step % (cfg.log_every * 10) == 0 or step == end):
        # without a progress bar (--no-progress, logs of background runs) a plain line
        print(f"{cfg.name}: step {step}/{end} loss {loss:.3f} train EPE {epe:.2f} lr {lr:.1e} "
              f"{scalars['samples_per_s']:.1f} samples/s", flush=True)  # fmt: skip
    return True


def _check_ranks_agree(model: MSCVNet, last: Path, rank: int, world: int) -> None:
    """Record in last.pt that every DDP rank ends with the same weights (an error if not)."""
    digests = [None] * world
    dist.all_gather_object(digests, weights_digest(model))
    if rank == 0:
        payload = read_checkpoint(last)
        payload["provenance"]["ddp_rank_digests"] = digests
        torch.save(payload, last.with_suffix(".tmp"))
        os.replace(last.with_suffix(".tmp"), last)
        if len(set(digests)) != 1:
            log.error("DDP ranks ended with different weights: %s", digests)
    dist.barrier()


def _resume_payload(last: Path) -> dict:
    """The run state at `last` to resume; a one-line refusal where it holds weights only."""
    payload = read_checkpoint(last)
    if "training" not in payload:
        from mscv_viz.errors import InputError

        raise InputError(
            f"{last} holds weights without a training state (a slimmed run state, checkpoints/README.md): "
            f"start a new run from it with --init-from {last} --no-reinit"
        )
    return payload


def training_uses_bf16(cfg: TrainConfig, device: torch.device) -> bool:
    """bf16 autocast for cfg.precision "bf16", and for "auto" on CUDA or a CPU with fast bf16
    whose oneDNN is not held below AVX-512 (`hardware.cap_onednn_for_training`)."""
    from mscv_viz.hardware import bf16_supported, onednn_capped

    if cfg.precision == "auto":
        return device.type == "cuda" or (device.type == "cpu" and bf16_supported() and not onednn_capped())
    return cfg.precision == "bf16"


def parameter_groups(model: torch.nn.Module, cfg: TrainConfig) -> list[dict]:
    """Adam parameter groups: one per cfg.lr_scales prefix (first match wins), the rest at scale 1.

    Why scales: Adam moves each parameter by about lr per step whatever its gradient, so the
    head's four cost-mix weights (order 1, needing to move by several units for a volume that
    became informative) would take 10^4 steps at the network's lr."""
    groups: dict[float, list] = {}
    for name, p in model.named_parameters():
        scale = next((v for k, v in cfg.lr_scales.items() if name.startswith(k)), 1.0)
        groups.setdefault(float(scale), []).append(p)
    return [{"params": ps, "lr_scale": scale} for scale, ps in sorted(groups.items())]


def _train_mode(net: torch.nn.Module, cfg: TrainConfig) -> None:
    """Training mode; with cfg.frozen_norm every BatchNorm stays in eval mode (normalises with its
    running statistics and leaves them as they are) while its affine parameters keep training."""
    net.train()
    if cfg.frozen_norm:
        frozen = [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
        if not frozen:
            raise ValueError(f"frozen_norm: model preset {cfg.model_preset!r} has no BatchNorm to freeze")
        for m in frozen:
            m.eval()


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of every parameter and buffer, in state-dict order."""
    import hashlib

    h = hashlib.sha256()
    for v in model.state_dict().values():
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _provenance(cfg: TrainConfig, step: int, wall: float) -> dict:
    import platform
    import sys

    labelled = cfg.data if cfg.data != "procedural" else "procedural scenes (mscv_viz.train.procedural)"
    data = labelled + ", no real pairs"
    if cfg.unlabeled:
        data = (f"{1 - cfg.real_fraction:.0%} {labelled} with ground truth, {cfg.real_fraction:.0%} real pairs "
                f"without it ({', '.join(cfg.unlabeled)}, sampled by {cfg.real_sampling}): {cfg.proxy_teacher} proxy "
                f"labels, photometric, smoothness")  # fmt: skip
    return {
        "data": data,
        "command": " ".join(sys.argv),
        "recipe": cfg.name,
        "steps": step,
        "batch_size": cfg.batch_size,
        "crop": list(cfg.crop),
        "wall_s": round(wall, 1),
        "machine": f"{platform.machine()} {os.cpu_count()} cores, torch {torch.__version__}",
        "date": time.strftime("%Y-%m-%d"),
    }


def _validate(model: MSCVNet, cfg: TrainConfig, step: int, recorder, out_dir: Path) -> float:
    """Score the model on real pairs; returns the mean of KITTI 2015 D1-all and KITTI 2012
    Out-All-3 (lower is better)."""
    from mscv_viz.evaluation import default_validation_root, discover_datasets, evaluate_dataset

    root = Path(cfg.validation_root) if cfg.validation_root else default_validation_root()
    if root is None or not root.is_dir():
        return math.inf
    from mscv_viz.inference import predict

    frozen = accelerate(copy.deepcopy(model))  # the training model stays plain (and trainable)

    def method(left, right):
        bf16 = training_uses_bf16(cfg, next(model.parameters()).device)
        return predict(left, right, model=frozen, precision="bf16" if bf16 else "fp32")

    scores, values = [], {}
    for label, name, dataset in discover_datasets(root):
        _, summary = evaluate_dataset(name, dataset, method, progress=False)
        for k in ("d1_all", "out_all_3", "epe", "bad_2"):
            if summary.get(k) is not None:
                values[f"val/{label}/{k}"] = float(summary[k])
        key = {"kitti2015": "d1_all", "kitti2012": "out_all_3"}.get(name)
        if key and summary.get(key) is not None:
            scores.append(float(summary[key]))
    recorder.log_scalars(step, values)
    with open(out_dir / "validation.jsonl", "a") as f:  # an append-only log, one line per validation
        f.write(json.dumps({"step": step, "time": time.strftime("%Y-%m-%dT%H:%M:%S"), **values}) + "\n")
    log.info("validation at step %d: %s", step, ", ".join(f"{k}={v:.2f}" for k, v in values.items()))
    return float(np.mean(scores)) if scores else math.inf
