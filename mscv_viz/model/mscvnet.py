"""MSCVNet (Jia et al.): multi-scale cost volumes and a guided cascade hourglass.

`MSCVNet.forward` reads like the paper's figure 1: traditional volume -> U-Net features ->
correlation -> guidance -> hourglass 1 -> hourglass 2 -> disparity head. Where the paper is
silent, docs/design.md decides; the remaining choices made here:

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
- Beyond the paper, `config.refinement` adds a last stage after the read-out: a residual
  sub-pixel refinement at full resolution (model.refinement), off in the table 2 presets.

This is the plain PyTorch definition: autograd, CUDA and ONNX export (`config.exportable`) run
it as written. What makes CPU inference fast (fused kernels, buffers written in place, folded
normalisation) is swapped in at one place, `accel.accelerate` (`inference.load_model` calls it),
which computes the same function.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.config import MSCVConfig
from mscv_viz.model.blocks import ConvNormAct, UpConvNormAct
from mscv_viz.model.features import UNetFeatures
from mscv_viz.model.guidance import GuidanceEncoder
from mscv_viz.model.heads import HeadOutput, RegressionHead, SoftArgminHead
from mscv_viz.model.hourglass import Hourglass
from mscv_viz.model.inputs import MIN_INPUT_SIZE, PreparedPair, prepare_pair
from mscv_viz.model.refinement import SubpixelRefinement
from mscv_viz.model.stages import MSCVOutput, Stages, crop_stages, stage
from mscv_viz.model.traditional import Normalisation, TraditionalVolume
from mscv_viz.ops.consistency import (
    left_right_consistent,
    verdicts_to_full_resolution,
)
from mscv_viz.ops.correlation import Correlation
from mscv_viz.ops.readout import edge_aware_upsample, mode_disparity


def without_refinement(state: dict) -> dict:
    """An MSCVNet state dict without its refinement stage's tensors (`MSCVNet.refine`): the base
    network's."""
    return {k: v for k, v in state.items() if not k.startswith("refine.")}


class MSCVNet(nn.Module):
    """MSCVNet. Input: left, right (B, 3, H, W) RGB in [0, 1]. Output: `MSCVOutput`."""

    def __init__(self, config: MSCVConfig | None = None, normalisation: Normalisation | None = None):
        super().__init__()
        self.config = cfg = config or MSCVConfig()
        self.normalisation = normalisation or Normalisation()
        hc, gc, vc = cfg.hourglass_channels, cfg.guidance_channels, cfg.volume_channels
        guide = gc if cfg.use_traditional else None
        if cfg.use_traditional:
            self.traditional = TraditionalVolume(cfg.num_disp_s2, cfg.norm, cfg.exportable, cfg.traditional_widths, vc)
            self.guidance = GuidanceEncoder(gc, cfg.norm)
        if cfg.use_correlation:
            self.features = UNetFeatures(cfg.feature_channels, cfg.norm)
            self.correlation_s2 = Correlation(cfg.num_disp_s2, cfg.exportable)  # no parameters
            self.correlation_s4 = Correlation(cfg.num_disp_s4, cfg.exportable)
            self.corr_s2_proj = ConvNormAct(cfg.num_disp_s2, vc, 1, 1, cfg.norm)
        hg1_in = cfg.num_disp_s4 if cfg.use_correlation else gc[1]
        self.hourglass1 = Hourglass(hg1_in, hc, guide, (1, 2, 3), cfg.norm, cfg.hourglass_context)
        self.lift = UpConvNormAct(hc[1], vc, cfg.norm)
        if cfg.num_hourglass == 2:
            self.hourglass2 = Hourglass(2 * vc, hc, guide, (0, 1, 2, 3), cfg.norm, cfg.hourglass_context)
        else:
            self.merge = ConvNormAct(2 * vc, hc[0], 3, 1, cfg.norm)
        if cfg.head == "soft_argmin":
            self.head = SoftArgminHead(
                hc[0], cfg.num_disp_s2, cfg.head_radii, cfg.head_gains, cfg.exportable, cfg.head_window
            )
        else:
            self.head = RegressionHead(hc[0], cfg.regression_bias)
        if cfg.refinement:
            self.refine = SubpixelRefinement(cfg.refinement_channels, grid=cfg.refinement_grid)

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
        guidance = self._traditional_stage(s, inputs, extent_s2) if cfg.use_traditional else None
        if cfg.use_correlation:
            with stage("unet_features"):
                f2, f4 = self.features(inputs.both_normalised)
            s.features_s2_left, s.features_s2_right = f2.chunk(2, dim=0)
            s.features_s4_left, s.features_s4_right = f4.chunk(2, dim=0)
            partner_s2 = self._correlation_stage(s)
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
        if disparity is None:  # the soft-argmin head: its 1/2-resolution result read out to full
            with stage("readout"):
                disparity = self._read_out(s, consistent)
        if cfg.refinement:
            with stage("refinement"):
                s.disparity_unrefined = disparity
                disparity, s.refinement_residual = self.refine(disparity, left, right)
        disparity = disparity[..., :H, :W]
        if not return_stages:
            return MSCVOutput(disparity=disparity, consistent=consistent)
        s.disparity, s.consistent = disparity, consistent
        return MSCVOutput(disparity=disparity, consistent=consistent, stages=crop_stages(s, H, W))

    def _prepare_inputs(self, left: torch.Tensor, right: torch.Tensor) -> PreparedPair:
        return prepare_pair(left, right, self.normalisation)

    def _traditional_stage(self, s: Stages, inputs: PreparedPair, extent_s2: tuple[int, int]) -> list[torch.Tensor]:
        """The census and AD volumes, the traditional volume and the guidance pyramid into `s`;
        returns the pyramid."""
        s.yuv_left_s2, s.yuv_right_s2 = inputs.yuv_left_s2, inputs.yuv_right_s2
        with torch.no_grad(), stage("census_ad_volume"):
            s.census_cost_s2, s.ad_u_cost_s2, s.ad_v_cost_s2 = self.traditional.volumes(
                s.yuv_left_s2, s.yuv_right_s2, extent_s2
            )
        with stage("traditional_net"):
            s.traditional_s2 = self.traditional(
                s.census_cost_s2, s.ad_u_cost_s2, s.ad_v_cost_s2, inputs.left_s2_normalised, self.normalisation
            )
            guidance = self.guidance(s.traditional_s2)
        s.guidance_s2, s.guidance_s4, s.guidance_s8, s.guidance_s16 = guidance
        return guidance

    @property
    def checks_consistency(self) -> bool:
        """Whether forward returns `consistent`: lr_check_px > 0, at inference (not in training mode)."""
        return self.config.lr_check_px > 0 and not self.training

    def _read_out(self, s: Stages, consistent: torch.Tensor | None) -> torch.Tensor:
        """Full-resolution disparity (B, 1, H', W') of the padded input from the soft-argmin head:
        in training its soft-argmin up-sampled bilinearly (differentiable everywhere); at
        inference as config.readout and config.upsample say (ops.readout). The left-right
        verdicts stay the soft-argmin's."""
        mode = self.config.readout == "mode" and not self.training
        if mode and s.mode_disparity_s2 is None:
            s.mode_disparity_s2 = self._mode_disparity(s.logits_s2)
        d2 = s.mode_disparity_s2 if mode else s.disparity_s2
        if self.config.upsample == "bilinear" or self.training:
            return 2.0 * F.interpolate(d2, scale_factor=2, mode="bilinear", align_corners=False)
        half = None
        if consistent is not None:  # nearest-up-sampled verdicts: every other one is the 1/2-resolution one
            h, w = d2.shape[-2:]
            half = consistent[..., ::2, ::2]
            half = F.pad(half, (0, w - half.shape[-1], 0, h - half.shape[-2]), value=False)
        return self._edge_aware_upsample(d2, half)

    def _mode_disparity(self, logits: torch.Tensor) -> torch.Tensor:
        """ops.readout.mode_disparity (accel.network runs it as one native pass)."""
        return mode_disparity(logits)

    def _edge_aware_upsample(self, disparity_s2: torch.Tensor, consistent_s2: torch.Tensor | None) -> torch.Tensor:
        """ops.readout.edge_aware_upsample (accel.network runs it as one native pass)."""
        return edge_aware_upsample(disparity_s2, consistent_s2)

    def _head(self, s: Stages, n: Normalisation, extent_s2: tuple[int, int]) -> torch.Tensor | None:
        """The regression head's full-resolution disparity (B, 1, H', W') of the padded input, or
        None: the soft-argmin head fills s.disparity_s2, s.logits_s2 and, where the left-right
        check runs, s.disparity_right_s2 over extent_s2 (the accelerated head also
        s.mode_disparity_s2, in place of the logits), and `_read_out` takes it from there."""
        if self.config.head == "soft_argmin":
            right_extent = extent_s2 if self.checks_consistency else None
            out = self._soft_argmin(s, n, right_extent)
            s.disparity_s2, s.logits_s2, s.mode_disparity_s2 = out.disparity_s2, out.logits, out.mode_disparity_s2
            if out.disparity_right_s2 is not None:
                s.disparity_right_s2 = out.disparity_right_s2.unsqueeze(1)
            return None
        return self.head(s.refined_s2)

    def _correlation_stage(self, s: Stages) -> torch.Tensor:
        """Both correlation volumes of s's features into `s`; returns the 1/2-resolution one's projection."""
        with stage("correlation"):
            s.corr_s2 = self.correlation_s2(s.features_s2_left, s.features_s2_right)
            s.corr_s4 = self.correlation_s4(s.features_s4_left, s.features_s4_right)
        return self.corr_s2_proj(s.corr_s2)

    def _soft_argmin(self, s: Stages, n: Normalisation, right_extent: tuple[int, int] | None) -> HeadOutput:
        """The soft-argmin head on s's refined volume and cost volumes."""
        return self.head(s.refined_s2, self._head_volumes(s, n), right_extent, s.left_s2)

    def _head_volumes(self, s: Stages, n: Normalisation) -> list[tuple[torch.Tensor, float] | None]:
        """(volume, std) or None for census, AD-U, AD-V and correlation: what the soft-argmin head mixes."""
        cfg = self.config
        volumes = [None, None, None, (s.corr_s2, 1.0) if cfg.use_correlation else None]
        if cfg.use_traditional:
            volumes[:3] = [(s.census_cost_s2, n.census_std), (s.ad_u_cost_s2, n.u_std), (s.ad_v_cost_s2, n.v_std)]
        return volumes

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


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
