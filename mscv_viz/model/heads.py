"""Disparity heads: the paper's direct regression (RegressionHead) and the soft-argmin head over
the cost volumes with a learned correction (SoftArgminHead, a documented deviation: it trains
faster from nothing; docs/design.md)."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.ops.aggregate import box_filter, guided_filter
from mscv_viz.ops.consistency import (
    right_view_logits,
    soft_argmin_rows,
)


class HeadOutput(NamedTuple):
    """What SoftArgminHead returns."""

    disparity_s2: torch.Tensor  # (B, 1, h, w) in 1/2-resolution pixels
    logits: torch.Tensor | None  # (B, D/2, h, w) fp32; None where the accelerated head was told not to keep them
    disparity_right_s2: torch.Tensor | None = None  # (B, h', w') the right view's, where right_extent was given
    # (B, 1, h, w) ops.readout.mode_disparity of the logits, where the accelerated head computed it
    mode_disparity_s2: torch.Tensor | None = None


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
        self,
        cin: int,
        num_disp: int,
        radii: tuple[int, ...] = (),
        gains: str = "per_pixel",
        exportable: bool = False,
        window: str = "box",
    ):
        super().__init__()
        self.window = window  # "box" means, or "guided": guided_filter with the left image as guide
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
        left_s2: torch.Tensor | None = None,
    ) -> HeadOutput:
        """Disparity at 1/2 resolution in 1/2-resolution pixels (B, 1, h, w) and the logits
        (B, D/2, h, w); with right_extent = (h', w') also the right view's soft-argmin from the
        same logits over their top-left h' x w' (the left-right check reads it).

        volumes: (volume, std) or None for census, AD-U, AD-V and correlation (std 1).
        left_s2: (B, 3, h, w) RGB in [0, 1], the guided windows' guide (window="guided" only)."""
        with torch.autocast(device_type=refined.device.type, enabled=False):
            refined = refined.float()
            logits = self.correction(refined)
            base = self.cost_mix(volumes)
            if self.radii:
                logits = self.aggregate(logits, base, refined, left_s2)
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

    def aggregate(
        self, logits: torch.Tensor, base: torch.Tensor, refined: torch.Tensor, left_s2: torch.Tensor | None = None
    ) -> torch.Tensor:
        """logits + g_0 * base + up2(sum_r g_r * box_r(pool2(base))), gains fixed or per pixel;
        window="guided": guided_filter_r with the grey left image at 1/4 in place of box_r."""
        fine_gain, coarse_gains = self.window_gains(refined)
        quarter = F.avg_pool2d(base, 2, 2)  # even sizes: padded to 16
        coarse = sum(g * w for g, w in zip(coarse_gains, self.window_means(quarter, left_s2)))
        coarse = F.interpolate(coarse, size=base.shape[-2:], mode="bilinear", align_corners=False)
        return logits + fine_gain * base + coarse

    def window_means(self, quarter: torch.Tensor, left_s2: torch.Tensor | None) -> list[torch.Tensor]:
        """Per radius, the window mean of the 1/4-resolution cost mix `quarter`: the box mean, or
        with window="guided" the guided filter, the grey left image as its guide."""
        if self.window != "guided":
            return [box_filter(quarter, r) for r in self.radii]
        guide = quarter_guide(left_s2)
        return [guided_filter(quarter, guide, r) for r in self.radii]


def quarter_guide(left_s2: torch.Tensor | None) -> torch.Tensor:
    """The guided windows' guide: the left image's grey (mean of RGB) at 1/4 resolution, (B, 1, h/2, w/2)."""
    if left_s2 is None:
        raise ValueError('window="guided" needs the left image at 1/2 resolution (left_s2)')
    return F.avg_pool2d(left_s2.float().mean(dim=1, keepdim=True), 2, 2)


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
