"""The typed records MSCVNet returns: the disparity, and optionally every intermediate stage."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

# The stages the viewer shows as feature images (PCA to RGB). guidance_s2 is not listed: it is
# traditional_s2 itself (the guidance pyramid starts there).
FEATURE_STAGES = (
    "traditional_s2",
    "features_s2_left",
    "features_s4_left",
    "guidance_s4",
    "guidance_s8",
    "guidance_s16",
    "hourglass1_s4",
    "hourglass2_s2",
)


@dataclass
class Stages:
    """Every tensor of docs/design.md's shapes table, cropped to the input's extent at each stride.

    Shapes for an input of H x W, with h_s = ceil(H / s), w_s = ceil(W / s). A stage an ablated
    configuration does not compute is None. Polarity: `*_cost_*` lower is better, `corr_*` higher
    is better, `logits_s2` higher is better.
    """

    left_s2: torch.Tensor  # (B, 3, h2, w2) RGB in [0, 1], 2x2 mean pooled
    right_s2: torch.Tensor
    yuv_left_s2: torch.Tensor | None = None  # (B, 3, h2, w2) BT.601 YUV of the pooled RGB
    yuv_right_s2: torch.Tensor | None = None
    census_cost_s2: torch.Tensor | None = None  # (B, D/2, h2, w2) Hamming distance 0..24
    ad_u_cost_s2: torch.Tensor | None = None  # (B, D/2, h2, w2) |U_l(x) - U_r(x - d)|
    ad_v_cost_s2: torch.Tensor | None = None  # (B, D/2, h2, w2) |V_l(x) - V_r(x - d)|
    traditional_s2: torch.Tensor | None = None  # (B, 32, h2, w2) the traditional (ADCensus) volume
    features_s2_left: torch.Tensor | None = None  # (B, C2, h2, w2) U-Net features
    features_s2_right: torch.Tensor | None = None
    features_s4_left: torch.Tensor | None = None  # (B, C4, h4, w4)
    features_s4_right: torch.Tensor | None = None
    corr_s2: torch.Tensor | None = None  # (B, D/2, h2, w2) correlation (similarity)
    corr_s4: torch.Tensor | None = None  # (B, D/4, h4, w4)
    guidance_s2: torch.Tensor | None = None  # (B, G2, h2, w2) = traditional_s2
    guidance_s4: torch.Tensor | None = None
    guidance_s8: torch.Tensor | None = None
    guidance_s16: torch.Tensor | None = None
    hourglass1_s4: torch.Tensor | None = None  # (B, C4, h4, w4)
    hourglass2_s2: torch.Tensor | None = None  # (B, 32, h2, w2) the refined cost volume
    refined_s2: torch.Tensor | None = None  # (B, 32, h2, w2) what the head reads (= hourglass2_s2 with 2)
    logits_s2: torch.Tensor | None = None  # (B, D/2, h2, w2) soft-argmin head only: matching logits
    disparity_s2: torch.Tensor | None = None  # (B, 1, h2, w2) soft-argmin head only: 1/2-res pixels
    disparity_right_s2: torch.Tensor | None = None  # (B, 1, h2, w2) right view's, from logits_s2 (lr check)
    mode_disparity_s2: torch.Tensor | None = None  # (B, 1, h2, w2) the mode read-out's 1/2-res pixels (readout "mode")
    disparity_unrefined: torch.Tensor | None = None  # (B, 1, H, W) config.refinement: the read-out's, its input
    refinement_residual: torch.Tensor | None = None  # (B, 1, H, W) what it added, px (bounded)
    disparity: torch.Tensor | None = None  # (B, 1, H, W) full-resolution disparity, pixels
    consistent: torch.Tensor | None = None  # (B, 1, H, W) bool left-right check (lr_check_px > 0)
    # Where the accelerated path computes the soft-argmin head's inputs in place of the volumes
    # (accel.network.FastMSCVNet; never in returned stages): (B, D/2, h2, w2) the head's weighted
    # sum of the census and AD volumes, then of the correlation too; and (B, D/2, h4, w4) its 2 x 2 mean
    cost_mix_s2: torch.Tensor | None = None
    cost_mix_s4: torch.Tensor | None = None

    def items(self) -> list[tuple[str, torch.Tensor]]:
        """(name, tensor) of every stage that was computed, in pipeline order."""
        return [(f.name, getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None]


@dataclass
class MSCVOutput:
    """What `MSCVNet.forward` always returns."""

    disparity: torch.Tensor  # (B, 1, H, W) pixels of the full-resolution input, every pixel
    # (B, 1, H, W) bool: passed the left-right check (config.lr_check_px > 0, eval mode only);
    # the API's predict() fills the others (ops.hole_filling.fill_inconsistent)
    consistent: torch.Tensor | None = None
    stages: Stages | None = None


STAGE_NAMES = (
    "census_ad_volume",
    "traditional_net",
    "unet_features",
    "correlation",
    "aggregation",
    "head",
    "left_right_check",
    "readout",
    "refinement",
)


def stage(name: str):
    """Label a forward stage for the profiler (`mscv bench` times stages by these labels)."""
    return torch.profiler.record_function(f"mscv::{name}")


def crop_stages(s: Stages, H: int, W: int) -> Stages:
    """Crop every padded stage to ceil(H / stride) x ceil(W / stride)."""
    for name, t in s.items():
        stride = stage_stride(name)
        setattr(s, name, t[..., : math.ceil(H / stride), : math.ceil(W / stride)])
    return s


def stage_stride(name: str) -> int:
    """Stride of a stage from its field name (`_s4` -> 4; `disparity` -> 1)."""
    for token in ("_s16", "_s8", "_s4", "_s2"):
        if token in name:
            return int(token[2:])
    return 1
