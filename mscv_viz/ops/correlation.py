"""1D correlation volume (paper III-A-2)."""

from __future__ import annotations

import torch
from torch import nn

from mscv_viz.ops import native
from mscv_viz.ops.shift import banded_dot_volume, shifted_volume


def correlation_volume(
    features_left: torch.Tensor, features_right: torch.Tensor, num_disp: int, method: str = "matmul"
) -> torch.Tensor:
    """corr(d, y, x) = mean over channels of f_l(c, y, x) * f_r(c, y, x - d).

    features_*: (B, C, H, W). Returns (B, num_disp, H, W), a similarity (higher is better), in
    the features' dtype. Columns x < d use the clamped partner (see ops.shift).
    method: "matmul" (banded batched matrix products, fast; at inference on the CPU the native
    kernel, ops.native.correlation, when it applies), "gather" (the same with an ONNX-exportable
    band gather) or "loop" (one whole-image slice per disparity: the reference).
    """
    if method == "matmul":
        fused = native.correlation(features_left, features_right, num_disp)
        if fused is not None:
            return fused
    if method in ("matmul", "gather"):
        band = "strided" if method == "matmul" else "gather"
        return banded_dot_volume(features_left, features_right, num_disp, band=band) / features_left.shape[1]
    if method == "loop":
        return shifted_volume(features_left, features_right, num_disp, lambda a, b: (a * b).mean(dim=1))
    raise ValueError(f"unknown correlation method {method!r}")


class Correlation(nn.Module):
    """Module twin of `correlation_volume`."""

    def __init__(self, num_disp: int, method: str = "matmul") -> None:
        super().__init__()
        self.num_disp, self.method = num_disp, method

    def forward(self, features_left: torch.Tensor, features_right: torch.Tensor) -> torch.Tensor:
        return correlation_volume(features_left, features_right, self.num_disp, self.method)
