"""MSCVNet (Jia et al.): multi-scale cost volumes and a guided cascade hourglass.

`MSCVNet.forward` reads like the paper's figure 1: traditional volume -> U-Net features ->
correlation -> guidance -> hourglass 1 -> hourglass 2 -> disparity head. Where the paper is
silent, MSCVNET.md decides; the remaining choices made here:

- Input is padded (replicate, bottom and right) to a multiple of 16 and the output cropped back.
  The census and AD volumes are computed on the un-padded pooled image and then padded, so their
  borders follow the census border rule exactly.
- Hourglass decoders: hourglass 1 runs 1/4 -> 1/16 with two strided ResNet blocks, and its three
  up-sampling/fusion blocks fuse guidance at 1/16 (no up-sampling), 1/8 and 1/4 together with the
  encoder skip. Hourglass 2 does the same from 1/2 with four fusion blocks (1/16 .. 1/2).
- Ablations (paper table 2): without the traditional volume there is no guidance (decoders fuse
  only their skips); without correlation, hourglass 1 reads guidance_s4 and hourglass 2's 1/2
  partner is traditional_s2. With one hourglass, a 3x3 conv merges its lifted output with the
  1/2 partner into the refined volume.
- Heads: "regression" is the paper's 1x1 conv, kept positive as relu(x + bias) (as Fast DS-CS),
  in full-resolution pixels and run in fp32 under autocast. "soft_argmin" (a documented
  deviation offered because it trains much faster from nothing) forms logits over the 96
  half-resolution disparities from the cost volumes (learned scalar weights) plus a 1x1-conv
  correction from the refined volume that starts at zero, and takes their expectation. With
  `head_radii` (the shipped `mscvnet-fast`) the costs are also mean-aggregated over windows at
  1/4 resolution with per-pixel learned gains (SoftArgminHead).

This is the plain PyTorch definition: autograd, CUDA and ONNX export (`config.exportable`) run
it as written. What makes CPU inference fast (fused kernels, buffers written in place, folded
normalisation) is swapped in at one place, `accel.accelerate` (`inference.load_model` calls it),
which computes the same function.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.config import MSCVConfig
from mscv_viz.model.blocks import ConvNormAct, FuseBlock, ResBlock, UNetUp, UpConvNormAct
from mscv_viz.model.stages import MSCVOutput, Stages
from mscv_viz.ops.absdiff import ad_cost_volume
from mscv_viz.ops.aggregate import box_filter
from mscv_viz.ops.census import census_cost_volume
from mscv_viz.ops.color import rgb_to_yuv
from mscv_viz.ops.consistency import (
    left_right_consistent,
    right_view_logits,
    soft_argmin_rows,
    verdicts_to_full_resolution,
)
from mscv_viz.ops.correlation import Correlation
from mscv_viz.ops.pooling import mean_pool2x2

PAD_MULTIPLE = 16
STAGE_NAMES = (
    "census_ad_volume",
    "traditional_net",
    "unet_features",
    "correlation",
    "aggregation",
    "head",
    "left_right_check",
)


def stage(name: str):
    """Label a forward stage for the profiler (`mscv bench` times stages by these labels)."""
    return torch.profiler.record_function(f"mscv::{name}")


MIN_INPUT_SIZE = 16  # pixels, height and width: the smallest image the network accepts


@dataclass(frozen=True)
class Normalisation:
    """Fixed input and cost-volume normalisation, stored with the weights.

    Cost defaults are Fast DS-CS's published constants for inputs in [0, 1] (MSCVNET.md).
    """

    image_mean: float = 0.45
    image_std: float = 0.225
    census_mean: float = 11.08
    census_std: float = 1 / 0.195
    u_mean: float = 0.0218
    u_std: float = 1 / 35.9
    v_mean: float = 0.0268
    v_std: float = 1 / 26.8

    def to_dict(self) -> dict:
        return asdict(self)


class Inputs(NamedTuple):
    """The network's prepared pair (MSCVNet._prepare_inputs); Hp x Wp the padded size."""

    both_normalised: torch.Tensor  # (2B, 3, Hp, Wp): left views, then right, (x - mean) / std
    left_s2: torch.Tensor  # (B, 3, Hp/2, Wp/2) RGB in [0, 1], 2 x 2 means of the padded image
    right_s2: torch.Tensor
    yuv_left_s2: torch.Tensor  # (B, 3, Hp/2, Wp/2) fp32 YUV of left_s2
    yuv_right_s2: torch.Tensor
    left_s2_normalised: torch.Tensor  # (B, 3, Hp/2, Wp/2) (left_s2 - mean) / std


class TraditionalVolume(nn.Module):
    """Census + AD-U + AD-V volumes at 1/2 -> 288 channels -> 1x1 convs to 32 -> + left image -> 3x3 convs."""

    def __init__(self, num_disp: int, norm: str, exportable: bool):
        super().__init__()
        self.num_disp, self.exportable = num_disp, exportable
        widths = [3 * num_disp, 144, 72, 36, 32]
        self.reduce = nn.Sequential(*[ConvNormAct(a, b, 1, 1, norm) for a, b in zip(widths[:-1], widths[1:])])
        self.harvest = nn.Sequential(
            ConvNormAct(35, 32, 3, 1, norm), ConvNormAct(32, 32, 3, 1, norm), ConvNormAct(32, 32, 3, 1, norm)
        )

    def volumes(
        self, yuv_l: torch.Tensor, yuv_r: torch.Tensor, extent: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(census, ad_u, ad_v), each (B, D, H, W) fp32, of the (B, 3, H, W) fp32 YUV pair (the
        padded 1/2-resolution views), computed on the un-padded extent (h2, w2) and then
        replicate-padded to the network size, so their borders follow the census border rule."""
        h, w = extent
        yl, yr = yuv_l[..., :h, :w], yuv_r[..., :h, :w]
        census = census_cost_volume(yl[:, :1], yr[:, :1], self.num_disp, self.exportable)
        ad_u = ad_cost_volume(yl[:, 1:2], yr[:, 1:2], self.num_disp)
        ad_v = ad_cost_volume(yl[:, 2:3], yr[:, 2:3], self.num_disp)
        pad = (0, yuv_l.shape[-1] - w, 0, yuv_l.shape[-2] - h)
        return tuple(F.pad(v, pad, mode="replicate") for v in (census, ad_u, ad_v))

    def forward(self, census, ad_u, ad_v, left_s2_normalised, n: Normalisation) -> torch.Tensor:
        reduced = self.reduce(self.stack_normalised(census, ad_u, ad_v, n))
        return self.harvest(torch.cat([reduced, left_s2_normalised.to(reduced.dtype)], dim=1))

    @staticmethod
    def stack_normalised(census, ad_u, ad_v, n: Normalisation) -> torch.Tensor:
        """(B, 3D, H, W): channel 3 d + k interleaves census, U, V per disparity as the paper's C(x, y)."""
        stacked = torch.stack(
            ((census - n.census_mean) / n.census_std, (ad_u - n.u_mean) / n.u_std, (ad_v - n.v_mean) / n.v_std),
            dim=2,
        )  # (B, D, 3, H, W)
        return stacked.flatten(1, 2)


class UNetFeatures(nn.Module):
    """U-Net feature extractor shared by both views: features at 1/2 and 1/4 for correlation."""

    def __init__(self, widths: tuple[int, int, int, int], norm: str):
        super().__init__()
        c2, c4, c8, c16 = widths
        self.stem = ConvNormAct(3, 16, 3, 1, norm)  # the 3x3 of the first down-sampling block
        self.down2 = ConvNormAct(16, c2, 2, 2, norm)
        self.conv2 = ConvNormAct(c2, c2, 3, 1, norm)
        self.down4 = ConvNormAct(c2, c4, 2, 2, norm)
        self.conv4 = ConvNormAct(c4, c4, 3, 1, norm)
        self.down8 = ConvNormAct(c4, c8, 2, 2, norm)
        self.conv8 = ConvNormAct(c8, c8, 3, 1, norm)
        self.down16 = ConvNormAct(c8, c16, 2, 2, norm)
        self.conv16 = ConvNormAct(c16, c16, 3, 1, norm)
        self.up8, self.up4, self.up2 = UNetUp(c16, c8, norm), UNetUp(c8, c4, norm), UNetUp(c4, c2, norm)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e2 = self.conv2(self.down2(self.stem(image)))
        e4 = self.conv4(self.down4(e2))
        e8 = self.conv8(self.down8(e4))
        e16 = self.conv16(self.down16(e8))
        f4 = self.up4(self.up8(e16, e8), e4)
        return self.up2(f4, e2), f4


class GuidanceEncoder(nn.Module):
    """Three down-sampling blocks (3x3 stride 2, 3x3 stride 1) over the traditional volume."""

    def __init__(self, widths: tuple[int, int, int, int], norm: str):
        super().__init__()
        self.blocks = nn.ModuleList(
            nn.Sequential(ConvNormAct(a, b, 3, 2, norm), ConvNormAct(b, b, 3, 1, norm))
            for a, b in zip((32,) + widths[1:3], widths[1:])
        )

    def forward(self, traditional_s2: torch.Tensor) -> list[torch.Tensor]:
        guidance = [traditional_s2]
        for block in self.blocks:
            guidance.append(block(guidance[-1]))
        return guidance  # strides 2, 4, 8, 16


class PooledContext(nn.Module):
    """Beyond the paper (config.hourglass_context): x + proj(mean of x over a `window` x `window`
    box), the mean over the pixels inside the map only. Gives the 1/16 bottleneck a reach of
    `window` cells where its 3x3 convolutions see a few; `proj`'s last layer starts at zero, so
    the block starts as the identity (`mscv train --init-from` a checkpoint without it starts as
    that network exactly). No norm in `proj`: on a map narrower than the window the means are
    one constant, which a GroupNorm would zero (and with it every gradient of the block)."""

    def __init__(self, channels: int, window: int):
        super().__init__()
        self.window = window
        self.proj = nn.Sequential(ConvNormAct(channels, channels, 1, 1, "none"), nn.Conv2d(channels, channels, 1))
        nn.init.zeros_(self.proj[1].weight)
        nn.init.zeros_(self.proj[1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = self.window
        mean = F.avg_pool2d(x, k, stride=1, padding=k // 2, count_include_pad=False)
        return x + self.proj(mean)


class Hourglass(nn.Module):
    """Strided ResNet encoder from `levels[0]` down to 1/16, decoder fusing skips and guidance.

    levels: indices into (1/2, 1/4, 1/8, 1/16) this hourglass spans, e.g. (1, 2, 3) for 1/4..1/16.
    context: > 0 adds PooledContext over that window at the bottleneck (not in the paper).
    """

    def __init__(
        self,
        cin: int,
        widths: tuple[int, ...],
        guide_widths: tuple[int, ...] | None,
        levels,
        norm: str,
        context: int = 0,
    ):
        super().__init__()
        self.levels = tuple(levels)
        w = [widths[i] for i in self.levels]
        g = [guide_widths[i] if guide_widths else 0 for i in self.levels]
        self.stem = ConvNormAct(cin, w[0], 3, 1, norm)
        self.down = nn.ModuleList(ResBlock(a, b, 2, norm) for a, b in zip(w[:-1], w[1:]))
        # Decoder, deepest first: fuse at the bottom (no up-sampling), then up-sample and fuse.
        self.fuse = nn.ModuleList([FuseBlock(w[-1], w[-1], 0, g[-1], upsample=False, norm=norm)])
        for i in range(len(w) - 2, -1, -1):
            self.fuse.append(FuseBlock(w[i + 1], w[i], w[i], g[i], upsample=True, norm=norm))
        self.context = PooledContext(w[-1], context) if context else None

    def forward(self, x: torch.Tensor, guidance: list[torch.Tensor] | None) -> torch.Tensor:
        skips = [self.stem(x)]
        for block in self.down:
            skips.append(block(skips[-1]))
        guides = [guidance[i] for i in self.levels] if guidance else [None] * len(self.levels)
        y = self.fuse[0](skips[-1], None, guides[-1])
        if self.context is not None:
            y = self.context(y)
        for k, block in enumerate(self.fuse[1:]):
            i = len(self.levels) - 2 - k
            y = block(y, skips[i], guides[i])
        return y


class HeadOutput(NamedTuple):
    """What SoftArgminHead returns."""

    disparity_s2: torch.Tensor  # (B, 1, h, w) in 1/2-resolution pixels
    logits: torch.Tensor | None  # (B, D/2, h, w) fp32; None where the accelerated head was told not to keep them
    disparity_right_s2: torch.Tensor | None = None  # (B, h', w') the right view's, where right_extent was given


class SoftArgminHead(nn.Module):
    """Logits over D/2 disparities from the cost volumes, window-aggregated, plus a correction.

    base = sum_k mix_k * (vol_k - mean_k) / std_k over (census, AD-U, AD-V, correlation); the
    means are constant over d, so they cancel in the softmax and are dropped: each volume is read
    once, scaled by mix_k / std_k.

    Without `radii`: logits = correction(refined) + base (the first shipped head).
    With `radii` (window half-widths at 1/4 resolution, e.g. (1, 2, 4)):

        logits = correction(refined) + g_0 * base + up2(sum_r g_r * box_r(pool2(base)))

    pool2 is a 2 x 2 mean, box_r the mean over (2r + 1)^2 windows at 1/4 resolution, up2 bilinear
    up-sampling back to 1/2. The positive per-pixel gains g = exp(scale(refined)) (the 1/4 ones
    2 x 2 mean-pooled in log space) choose the window per pixel (small at depth edges, large on
    weak texture) and set the softmax temperature; with gains="fixed" (the shipped preset) they
    stay at `initial_temperatures`: learned per-pixel gains fitted the procedural training scenes
    and cost 3-6 points of KITTI D1 (resetting them to these constants after 250 steps took the
    KITTI pairs from 15.4 / 14.3 % to 11.2 / 8.7 %). They start at `initial_temperatures`, with the
    r = 2 window (10 x 10 at 1/2) dominant: its census-plus-AD soft-argmin alone has 9-14 % D1 on
    the two KITTI validation pairs, where a one-pixel cost at temperature 1 gives a nearly
    uniform softmax. The correction starts at zero, so an untrained network is exactly this
    fixed-window aggregation. Aggregating at 1/4 costs a quarter of doing it at 1/2 and scored
    the same there (r = 2 at 1/4: 14.0 / 9.5 % D1, r = 4 at 1/2: 15.3 / 9.8 %).
    """

    def __init__(
        self, cin: int, num_disp: int, radii: tuple[int, ...] = (), gains: str = "per_pixel", exportable: bool = False
    ):
        super().__init__()
        self.exportable = exportable  # the right view by an index gather (ONNX has no strided views)
        self.correction = nn.Conv2d(cin, num_disp, 1)
        nn.init.zeros_(self.correction.weight)
        nn.init.zeros_(self.correction.bias)
        # Weights of (normalised census, normalised AD-U, normalised AD-V, correlation): cost
        # volumes enter with a negative sign (lower cost = more likely).
        self.mix = nn.Parameter(torch.tensor([-1.0, -0.25, -0.25, 1.0]))
        self.num_disp, self.radii = num_disp, tuple(radii)
        self.gains = gains
        if self.radii and gains == "fixed":
            self.fixed_gains = tuple(initial_temperatures(self.radii))  # constants, not parameters
        elif self.radii:
            self.scale = nn.Conv2d(cin, 1 + len(self.radii), 1)  # log-gains: the 1/2 term, then each radius
            nn.init.zeros_(self.scale.weight)
            with torch.no_grad():
                self.scale.bias.copy_(torch.log(torch.tensor(initial_temperatures(self.radii))))

    def forward(
        self,
        refined: torch.Tensor,
        volumes: list[tuple[torch.Tensor, float] | None],
        right_extent: tuple[int, int] | None = None,
    ) -> HeadOutput:
        """Disparity at 1/2 resolution in 1/2-resolution pixels (B, 1, h, w) and the logits
        (B, D/2, h, w); with right_extent = (h', w') also the right view's soft-argmin from the
        same logits over their top-left h' x w' (the left-right check reads it).

        volumes: (volume, std) or None for census, AD-U, AD-V and correlation (std 1)."""
        with torch.autocast(device_type=refined.device.type, enabled=False):
            refined = refined.float()
            logits = self.correction(refined)
            base = self.cost_mix(volumes)
            if self.radii:
                logits = self.aggregate(logits, base, refined)
            elif base is not None:
                logits = logits + base
            # Softmax and expectation over the last memory dimension: contiguous for
            # channels-last logits.
            prob = torch.softmax(logits.permute(0, 2, 3, 1), dim=-1)
            d = torch.arange(self.num_disp, dtype=prob.dtype, device=prob.device)
            disparity_s2 = (prob @ d).unsqueeze(1)  # (B, 1, h, w)
            right = None
            if right_extent is not None:
                h, w = right_extent
                right = soft_argmin_rows(right_view_logits(logits[..., :h, :w], self.exportable))
        return HeadOutput(disparity_s2, logits, right)

    def cost_mix(self, volumes: list[tuple[torch.Tensor, float] | None]) -> torch.Tensor | None:
        """sum_k mix_k * vol_k / std_k in fp32 over the volumes present."""
        total = None
        for weight, item in zip(self.mix, volumes):
            if item is not None:
                vol, std = item
                term = (weight / std) * vol.float()
                total = term if total is None else total + term
        return total

    def window_gains(self, refined: torch.Tensor) -> tuple:
        """(g_0, [g_r]): the fixed constants, or per pixel from the refined volume."""
        if self.gains == "fixed":
            return self.fixed_gains[0], self.fixed_gains[1:]
        log_gains = self.scale(refined).clamp(max=MAX_LOG_GAIN)
        quarter_gains = torch.exp(F.avg_pool2d(log_gains[:, 1:], 2, 2))
        return torch.exp(log_gains[:, :1]), [quarter_gains[:, k : k + 1] for k in range(len(self.radii))]

    def aggregate(self, logits: torch.Tensor, base: torch.Tensor, refined: torch.Tensor) -> torch.Tensor:
        """logits + g_0 * base + up2(sum_r g_r * box_r(pool2(base))), gains fixed or per pixel."""
        fine_gain, coarse_gains = self.window_gains(refined)
        quarter = F.avg_pool2d(base, 2, 2)  # even sizes: padded to 16
        coarse = sum(g * box_filter(quarter, r) for g, r in zip(coarse_gains, self.radii))
        coarse = F.interpolate(coarse, size=base.shape[-2:], mode="bilinear", align_corners=False)
        return logits + fine_gain * base + coarse


MAX_LOG_GAIN = 6.0  # per-pixel window gains are at most e^6 ~ 400: keeps early steps finite


def initial_temperatures(radii: tuple[int, ...]) -> list[float]:
    """Starting gains: 1 for the 1/2-resolution term, 32 for the window closest to r = 2 at 1/4,
    1 for the other windows."""
    main = min(range(len(radii)), key=lambda k: abs(radii[k] - 2))
    return [1.0] + [32.0 if k == main else 1.0 for k in range(len(radii))]


class RegressionHead(nn.Module):
    """The paper's head: a 1x1 conv regresses full-resolution disparity; relu(x + bias); bilinear x2."""

    def __init__(self, cin: int, bias: float):
        super().__init__()
        self.conv = nn.Conv2d(cin, 1, 1)
        nn.init.normal_(self.conv.weight, std=1e-3)
        nn.init.constant_(self.conv.bias, bias)

    def forward(self, refined: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=refined.device.type, enabled=False):  # bf16 rounds d to ~0.5 px
            d = F.relu(self.conv(refined.float()))
            return F.interpolate(d, scale_factor=2, mode="bilinear", align_corners=False)


class MSCVNet(nn.Module):
    """MSCVNet. Input: left, right (B, 3, H, W) RGB in [0, 1]. Output: `MSCVOutput`."""

    def __init__(self, config: MSCVConfig | None = None, normalisation: Normalisation | None = None):
        super().__init__()
        self.config = cfg = config or MSCVConfig()
        self.normalisation = normalisation or Normalisation()
        hc, gc = cfg.hourglass_channels, cfg.guidance_channels
        guide = gc if cfg.use_traditional else None
        if cfg.use_traditional:
            self.traditional = TraditionalVolume(cfg.num_disp_s2, cfg.norm, cfg.exportable)
            self.guidance = GuidanceEncoder(gc, cfg.norm)
        if cfg.use_correlation:
            self.features = UNetFeatures(cfg.feature_channels, cfg.norm)
            self.correlation_s2 = Correlation(cfg.num_disp_s2, cfg.exportable)  # no parameters
            self.correlation_s4 = Correlation(cfg.num_disp_s4, cfg.exportable)
            self.corr_s2_proj = ConvNormAct(cfg.num_disp_s2, 32, 1, 1, cfg.norm)
        hg1_in = cfg.num_disp_s4 if cfg.use_correlation else gc[1]
        self.hourglass1 = Hourglass(hg1_in, hc, guide, (1, 2, 3), cfg.norm, cfg.hourglass_context)
        self.lift = UpConvNormAct(hc[1], 32, cfg.norm)
        if cfg.num_hourglass == 2:
            self.hourglass2 = Hourglass(64, hc, guide, (0, 1, 2, 3), cfg.norm, cfg.hourglass_context)
        else:
            self.merge = ConvNormAct(64, hc[0], 3, 1, cfg.norm)
        if cfg.head == "soft_argmin":
            self.head = SoftArgminHead(hc[0], cfg.num_disp_s2, cfg.head_radii, cfg.head_gains, cfg.exportable)
        else:
            self.head = RegressionHead(hc[0], cfg.regression_bias)

    def forward(self, left: torch.Tensor, right: torch.Tensor, return_stages: bool = False) -> MSCVOutput:
        cfg, n = self.config, self.normalisation
        if left.shape != right.shape or left.dim() != 4 or left.shape[1] != 3:
            raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} must both be (B, 3, H, W)")
        H, W = left.shape[-2:]
        if min(H, W) < MIN_INPUT_SIZE:
            raise ValueError(f"input {W}x{H} is smaller than the minimum {MIN_INPUT_SIZE}x{MIN_INPUT_SIZE} px")
        extent_s2 = ((H + 1) // 2, (W + 1) // 2)
        inputs = self._prepare_inputs(left, right)
        s = Stages(left_s2=inputs.left_s2, right_s2=inputs.right_s2)
        guidance = None
        if cfg.use_traditional:
            s.yuv_left_s2, s.yuv_right_s2 = inputs.yuv_left_s2, inputs.yuv_right_s2
            with torch.no_grad(), stage("census_ad_volume"):
                s.census_cost_s2, s.ad_u_cost_s2, s.ad_v_cost_s2 = self.traditional.volumes(
                    s.yuv_left_s2, s.yuv_right_s2, extent_s2
                )
            with stage("traditional_net"):
                s.traditional_s2 = self.traditional(
                    s.census_cost_s2, s.ad_u_cost_s2, s.ad_v_cost_s2, inputs.left_s2_normalised, n
                )
                guidance = self.guidance(s.traditional_s2)
            s.guidance_s2, s.guidance_s4, s.guidance_s8, s.guidance_s16 = guidance
        if cfg.use_correlation:
            with stage("unet_features"):
                f2, f4 = self.features(inputs.both_normalised)
            s.features_s2_left, s.features_s2_right = f2.chunk(2, dim=0)
            s.features_s4_left, s.features_s4_right = f4.chunk(2, dim=0)
            with stage("correlation"):
                s.corr_s2 = self.correlation_s2(s.features_s2_left, s.features_s2_right)
                s.corr_s4 = self.correlation_s4(s.features_s4_left, s.features_s4_right)
            partner_s2 = self.corr_s2_proj(s.corr_s2)
        else:
            partner_s2 = s.traditional_s2

        with stage("aggregation"):
            s.hourglass1_s4 = self.hourglass1(s.corr_s4 if cfg.use_correlation else s.guidance_s4, guidance)
            merged = torch.cat([self.lift(s.hourglass1_s4), partner_s2], dim=1)
            if cfg.num_hourglass == 2:
                s.hourglass2_s2 = s.refined_s2 = self.hourglass2(merged, guidance)
            else:
                s.refined_s2 = self.merge(merged)

        with stage("head"):
            disparity = self._head(s, n, extent_s2)
        consistent = None
        if self.checks_consistency:
            with stage("left_right_check"):
                consistent = self._left_right_check(s, extent_s2, (H, W))
        disparity = disparity[..., :H, :W]
        if not return_stages:
            return MSCVOutput(disparity=disparity, consistent=consistent)
        s.disparity, s.consistent = disparity, consistent
        return MSCVOutput(disparity=disparity, consistent=consistent, stages=_crop_stages(s, H, W))

    def _prepare_inputs(self, left: torch.Tensor, right: torch.Tensor) -> Inputs:
        """The pair replicate-padded to a multiple of PAD_MULTIPLE, normalised for the U-Net, and
        its 2 x 2 means (RGB, YUV, normalised left) for the traditional volume."""
        H, W = left.shape[-2:]
        # Non-negative integer arithmetic (ONNX integer division truncates) and unconditional pads
        # keep the exported graph valid for any size.
        Hp, Wp = padded_size(H, W)
        n = self.normalisation
        pad = (0, Wp - W, 0, Hp - H)
        left_p, right_p = F.pad(left, pad, mode="replicate"), F.pad(right, pad, mode="replicate")
        left_s2, right_s2 = mean_pool2x2(left_p), mean_pool2x2(right_p)
        return Inputs(
            both_normalised=(torch.cat([left_p, right_p], dim=0) - n.image_mean) / n.image_std,
            left_s2=left_s2,
            right_s2=right_s2,
            yuv_left_s2=rgb_to_yuv(left_s2.float()),
            yuv_right_s2=rgb_to_yuv(right_s2.float()),
            left_s2_normalised=(left_s2 - n.image_mean) / n.image_std,
        )

    @property
    def checks_consistency(self) -> bool:
        """Whether forward returns `consistent`: lr_check_px > 0, at inference (not in training mode)."""
        return self.config.lr_check_px > 0 and not self.training

    def _head(self, s: Stages, n: Normalisation, extent_s2: tuple[int, int]) -> torch.Tensor:
        """Full-resolution disparity (B, 1, H', W') of the padded input. The soft-argmin head also
        fills s.disparity_s2, s.logits_s2 and, where the left-right check runs,
        s.disparity_right_s2 over extent_s2."""
        cfg = self.config
        if cfg.head == "soft_argmin":
            volumes = [None, None, None, (s.corr_s2, 1.0) if cfg.use_correlation else None]
            if cfg.use_traditional:
                volumes[:3] = [
                    (s.census_cost_s2, n.census_std),
                    (s.ad_u_cost_s2, n.u_std),
                    (s.ad_v_cost_s2, n.v_std),
                ]
            right_extent = extent_s2 if self.checks_consistency else None
            out = self.head(s.refined_s2, volumes, right_extent)
            s.disparity_s2, s.logits_s2 = out.disparity_s2, out.logits
            if out.disparity_right_s2 is not None:
                s.disparity_right_s2 = out.disparity_right_s2.unsqueeze(1)
            return 2.0 * F.interpolate(s.disparity_s2, scale_factor=2, mode="bilinear", align_corners=False)
        return self.head(s.refined_s2)

    def _left_right_check(self, s: Stages, extent_s2: tuple[int, int], size: tuple[int, int]) -> torch.Tensor:
        """(B, 1, H, W) bool at full resolution `size`: the 1/2-resolution soft-argmin disparities
        of the left and the right view (both from the head's logits; the head computes the
        right one, s.disparity_right_s2) agree within lr_check_px / 2.

        Checked over the image's own extent at 1/2 (not the replicate padding, whose right
        columns would offer false partners), then nearest-neighbour up-sampled."""
        threshold = self.config.lr_check_px / 2
        h, w = extent_s2
        left, right = s.disparity_s2.float(), s.disparity_right_s2[:, 0].float()
        return verdicts_to_full_resolution(left_right_consistent(left[:, 0, :h, :w], right, threshold), size)


def padded_size(H: int, W: int) -> tuple[int, int]:
    """(Hp, Wp): H and W rounded up to a multiple of PAD_MULTIPLE."""
    return tuple((x + PAD_MULTIPLE - 1) // PAD_MULTIPLE * PAD_MULTIPLE for x in (H, W))


def _crop_stages(s: Stages, H: int, W: int) -> Stages:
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


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
