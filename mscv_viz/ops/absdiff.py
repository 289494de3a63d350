"""Absolute-difference cost volume (the AD part of ADCensus, on U and on V)."""

from __future__ import annotations

import torch

from mscv_viz.ops.shift import gathered_volume, shifted_volume


def ad_cost_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, method: str = "loop"
) -> torch.Tensor:
    """|left(x) - right(x - d)| of one channel.

    left, right: (B, 1, H, W) float (U or V of YUV). Returns (B, num_disp, H, W) cost in the
    channel's units (lower is better). Columns x < d use the clamped partner (see ops.shift).
    method: "loop" (a slice per disparity, the reference), "gather" (one gather; exports to ONNX
    compactly) or "index" (fastest on the CPU: the right row indexed at x - d for all (x, d) at
    once, so the volume comes out in channels-last memory, the layout its readers want).
    """
    if method == "gather":
        return gathered_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())
    if method == "index":
        return _indexed_volume(left[:, 0], right[:, 0], num_disp)
    if method != "loop":
        raise ValueError(f"unknown AD method {method!r}; choose loop, gather or index")
    return shifted_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())


def _indexed_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """(B, H, W) maps -> (B, D, H, W) |left(x) - right(x - d)|, x - d clamped to 0, channels-last."""
    B, H, W = left.shape
    D = num_disp
    right_padded = torch.cat([right[..., :1].expand(B, H, D - 1), right], dim=-1) if D > 1 else right
    x = torch.arange(W, device=left.device).view(W, 1)
    d = torch.arange(D, device=left.device).view(1, D)
    shifted = right_padded[..., x - d + (D - 1)]  # (B, H, W, D)
    return shifted.sub_(left.unsqueeze(-1)).abs_().permute(0, 3, 1, 2)
