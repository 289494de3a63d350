"""Training configurations: the CPU-sized synthetic pre-training and the paper's recipes (IV-A)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace


def doc(default, help: str):
    """A dataclass field's default with its one-line help (`mscv train --help` reads it)."""
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """One training run. `mscv train` maps its flags onto these fields."""

    name: str = "synthetic-cpu"
    # "procedural", "sceneflow", "kitti" (2012 + 2015 combined), "kitti2015", "kitti2012", or "none"
    # (only the `unlabeled` real pairs: self-supervised adaptation)
    data: str = "procedural"
    data_roots: tuple[str, ...] = doc((), 'dataset root folders (one per dataset for "kitti")')
    model_preset: str = doc("mscvnet-fast", "a name from mscv_viz.config.PRESETS")
    model_overrides: dict = field(default_factory=dict)  # MSCVConfig fields replaced on the preset (tests shrink it)
    procedural: dict = field(
        default_factory=dict
    )  # ProceduralStereoConfig fields replaced for data="procedural" (e.g. low_texture_prob)
    steps: int = doc(100_000, "total optimizer steps")
    batch_size: int = doc(4, "per process")
    crop: tuple[int, int] = doc((128, 256), "training crop (height, width), multiples of 16")
    lr: float = doc(4e-4, "peak learning rate (Adam, betas 0.9 / 0.999)")
    lr_schedule: str = doc("cosine", '"constant", "cosine" (to lr_min over `steps`) or "piecewise"')
    lr_min: float = 1e-5
    lr_milestones: tuple[tuple[int, float], ...] = doc((), 'for "piecewise": (step, lr) pairs, in order')
    lr_warmup_steps: int = doc(100, "linear warm-up from 0")
    loss: str = doc("paper", 'the loss after warm-up: "paper" (max(tau, |e| (1 - lambda M))^(1/8)) or "smooth_l1"')
    loss_warmup_steps: int = doc(20_000, "smooth-L1 before this step: the paper's loss gives tiny gradients early")
    loss_lambda: float = doc(0.5, "discontinuity-mask weight (0 = the paper's baseline row)")
    loss_tau: float = 1.0
    ignore_out_of_view: bool = doc(False, "no loss where x - d_gt < 0 (unmatchable: beyond the right image)")
    precision: str = doc("auto", '"bf16" autocast, "fp32", or "auto": bf16 where the CPU has fast bf16 (or on CUDA)')
    num_workers: int = doc(1, "data-loader worker processes (procedural data is generated there)")
    procedural_device: str = doc("cpu", 'where procedural scenes are drawn; "cuda" needs num_workers = 0')
    init_from: str = doc("", "checkpoint whose weights start the run (e.g. Scene Flow weights for KITTI fine-tuning)")
    seed: int = 0
    checkpoint_every: int = doc(200, "steps")
    validate_every: int = doc(1000, "steps; 0 = never")
    validation_root: str = doc("", 'a folder of real pairs in dataset layouts; "" = $MSCV_VIZ_VALIDATION_ROOT if set')
    log_every: int = doc(10, "steps between Rerun scalar logs")
    max_grad_norm: float = 10.0
    teacher: str = doc("", "checkpoint whose disparity is the target instead of the ground truth (distillation)")
    frozen_norm: bool = doc(
        False, "BatchNorm keeps its running statistics (eval mode); its scale and shift still train"
    )
    threads: int = doc(0, "torch threads per process; 0 = all cores / processes")
    # Real pairs without ground truth (self-supervision), mixed into `data`: each "LAYOUT:ROOT"
    # with LAYOUT a dataset of mscv_viz.datasets, or a pairs.csv manifest path alone.
    unlabeled: tuple[str, ...] = ()
    real_fraction: float = doc(0.5, "share of training items drawn from `unlabeled` (when given)")
    proxy_weight: float = doc(1.0, "real items: smooth-L1 to the proxy label")
    proxy_teacher: str = doc(
        "census-sgm",
        'proxy labels: "census-sgm" (agreeing with SGBM 3-way), "sgbm", "net:WEIGHTS" (a trained '
        'MSCVNet\'s left-right-consistent disparity: distillation), or "self:WEIGHTS" (that disparity and '
        "census-sgm's, whichever explains the pair better photometrically where they differ: self-training)",
    )
    real_sampling: str = doc("domain", 'real pairs: "domain" (domains weighted by sqrt(pairs)) or "pairs" (uniform)')
    photometric_weight: float = doc(1.0, "real items: SSIM + L1 of the right view warped by the prediction")
    smoothness_weight: float = doc(0.05, "real items: edge-aware smoothness of the prediction")
    volume_loss_weight: float = doc(0.0, "cross-entropy of corr_s2 (+ half of corr_s4) alone against the target")
    volume_temperature: float = doc(10.0, "that cross-entropy's softmax is over temperature * corr")
    head_ce_weight: float = doc(0.0, "cross-entropy of the soft-argmin head's logits against the target")
    reinit: tuple[str, ...] = doc((), "parameter-name prefixes that keep their fresh initialisation over init_from")
    lr_scales: dict = field(default_factory=dict)  # {parameter-name prefix: learning-rate multiplier}

    def to_dict(self) -> dict:
        return asdict(self)

    # What a saved config without these keys was made with (they came later): its run resumes on
    # the same data.
    LEGACY_DEFAULTS = {"proxy_teacher": "sgbm", "real_sampling": "pairs"}

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        names = {f.name for f in fields(TrainConfig)}
        kw = {k: v for k, v in TrainConfig.LEGACY_DEFAULTS.items() if k not in d}
        for k, v in d.items():
            if k not in names:
                raise ValueError(f"unknown training config key {k!r}")
            if k == "lr_milestones":
                v = tuple(tuple(p) for p in v)
            elif k in ("unlabeled", "reinit"):
                v = tuple(v)
            elif k in ("model_overrides", "procedural", "lr_scales"):
                v = dict(v)
            elif isinstance(v, list):
                v = tuple(v)
            kw[k] = v
        return TrainConfig(**kw)


# What the paper's three stages share: its model, batch 4 of 256 x 512 crops, its loss from step 0.
_PAPER_RECIPE = TrainConfig(
    model_preset="mscvnet",
    batch_size=4,
    crop=(256, 512),
    lr_warmup_steps=0,
    loss_warmup_steps=0,
    num_workers=4,
    checkpoint_every=5000,
    validate_every=5000,
)

RECIPES: dict[str, TrainConfig] = {
    # (a) what runs here: procedural scenes on 2 CPU cores.
    # Weak texture is common on real roads and walls: three times the generator's default share
    # of low-texture layers teaches the head to widen its windows there.
    # Small crops make wide scenes mostly unmatchable (d up to 190 in 320 px), and learning to
    # guess there taught the net priors that hurt real pairs: fewer wide scenes, no loss beyond
    # the right image's edge.
    "synthetic-cpu": TrainConfig(
        procedural={"low_texture_prob": 0.3, "wide_prob": 0.1}, ignore_out_of_view=True, lr=2e-4
    ),
    # (a') the learned half trained on real images too: procedural scenes with their ground truth
    # (half the items) and real rectified pairs without it (the other half: SGBM proxy labels
    # where left-right consistent, photometric SSIM + L1 through the left-right check, edge-aware
    # smoothness), every correlation volume supervised by itself (volume_loss_weight). Give the
    # real pairs with --unlabeled; starts from the shipped GroupNorm weights.
    "real-mix-cpu": TrainConfig(
        name="real-mix-cpu",
        procedural={"low_texture_prob": 0.3, "wide_prob": 0.1},
        ignore_out_of_view=True,
        steps=3000,
        batch_size=6,
        crop=(128, 320),
        lr=1e-4,
        lr_warmup_steps=50,
        loss="smooth_l1",
        real_fraction=0.5,
        volume_loss_weight=0.5,
        volume_temperature=10.0,
        # The shipped U-Net features had settled where correlation carries nothing (its
        # winner-take-all 95-97 % D1 on real pairs): 30 steps of the volume loss alone moved them
        # from 93 to 92 % on procedural crops, fresh features from 91 to 80 %. So they restart,
        # at 5x the learning rate. The head's cost-mix weights stay at 1x: at 100x they drifted to
        # a flat softmax in 500 steps (census weight -0.97 -> -0.39; KITTI 2015 D1 11.6 %, and
        # 8.4 % with the same weights but the mix put back).
        reinit=("features.",),
        lr_scales={"features.": 5.0},
        validate_every=500,
    ),
    # (b) the paper's Scene Flow pre-training: batch 4, Adam 1e-4, 500k iterations.
    "sceneflow": replace(
        _PAPER_RECIPE,
        name="sceneflow",
        data="sceneflow",
        steps=500_000,
        lr=1e-4,
        lr_schedule="constant",
        validate_every=10_000,
    ),
    # (c) the paper's KITTI fine-tuning: 2012 + 2015 together, 100k at 1e-4 then 50k at 1e-5.
    "kitti-finetune": replace(
        _PAPER_RECIPE,
        name="kitti-finetune",
        data="kitti",
        steps=150_000,
        lr=1e-4,
        lr_schedule="piecewise",
        lr_milestones=((0, 1e-4), (100_000, 1e-5)),
    ),
    # ... and the final 50k at 2e-5 on one KITTI dataset (run once per dataset, --data kitti2015 / kitti2012).
    "kitti-final": replace(
        _PAPER_RECIPE, name="kitti-final", data="kitti2015", steps=50_000, lr=2e-5, lr_schedule="constant"
    ),
}


def recipe(name: str, **overrides) -> TrainConfig:
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPES)}")
    return replace(RECIPES[name], **{k: v for k, v in overrides.items() if v is not None})


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Learning rate at `step` (0-based)."""
    import math

    if cfg.lr_schedule == "piecewise" and cfg.lr_milestones:
        lr = cfg.lr_milestones[0][1]
        for start, value in cfg.lr_milestones:
            if step >= start:
                lr = value
    elif cfg.lr_schedule == "cosine":
        t = min(1.0, step / max(1, cfg.steps))
        lr = cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1 + math.cos(math.pi * t))
    else:
        lr = cfg.lr
    if cfg.lr_warmup_steps and step < cfg.lr_warmup_steps:
        lr *= (step + 1) / cfg.lr_warmup_steps
    return lr
