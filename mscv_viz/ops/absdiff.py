"""Absolute-difference cost volume (the AD part of ADCensus, on U and on V)."""

from __future__ import annotations

import torch

from mscv_viz.ops.shift import gathered_volume


def ad_cost_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """|left(x) - right(x - d)| of one channel.

    left, right: (B, 1, H, W) float (U or V of YUV). Returns (B, num_disp, H, W) cost in the
    channel's units (lower is better). Columns x < d use the clamped partner (see ops.shift).
    One gather (autograd, CUDA and ONNX export alike); inference writes the volume straight into
    its buffer instead (accel.operators.census_ad_planar, through ops.shift.windowed_volume).
    """
    return gathered_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())
