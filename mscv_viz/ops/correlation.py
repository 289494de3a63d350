"""1D correlation volume (paper III-A-2)."""

from __future__ import annotations

import torch
from torch import nn

from mscv_viz.ops.shift import banded_dot_volume


def correlation_volume(
    features_left: torch.Tensor, features_right: torch.Tensor, num_disp: int, exportable: bool = False
) -> torch.Tensor:
    """corr(d, y, x) = mean over channels of f_l(c, y, x) * f_r(c, y, x - d).

    features_*: (B, C, H, W). Returns (B, num_disp, H, W), a similarity (higher is better), in
    the features' dtype. Columns x < d use the clamped partner (see ops.shift). Banded batched
    matrix products; exportable: the band gathered by index (exports to ONNX), else a strided view.
    """
    band = "gather" if exportable else "strided"
    return banded_dot_volume(features_left, features_right, num_disp, band=band) / features_left.shape[1]


class Correlation(nn.Module):
    """Module twin of `correlation_volume` (no parameters)."""

    def __init__(self, num_disp: int, exportable: bool = False) -> None:
        super().__init__()
        self.num_disp, self.exportable = num_disp, exportable

    def forward(self, features_left: torch.Tensor, features_right: torch.Tensor) -> torch.Tensor:
        return correlation_volume(features_left, features_right, self.num_disp, self.exportable)
