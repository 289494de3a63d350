"""Box aggregation of a cost volume over square windows, by banded matrix products.

A (2r + 1)^2 mean of each disparity slice is the classical fixed-window aggregation: on a folder of
KITTI validation pairs, census costs at 1/2 resolution go from 55-61 % D1 (winner-take-all, one
pixel) to 10-15 % with r = 4, better than OpenCV SGBM there. Windows are clipped at the image
border and average only the pixels inside (like `avg_pool2d(count_include_pad=False)`).

`avg_pool2d` with stride 1 is slow on the CPU (docs/speed.md); the same mean as two products with
banded (W, W) and (H, H) matrices runs on the matrix units and exports to ONNX as plain MatMuls.
"""

from __future__ import annotations

import torch


def box_band(n: int, radius: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(n, n) matrix B with B[i, j] = 1 / count(j) where |i - j| <= radius, else 0.

    `x @ B` averages each row of x over a window of half-width `radius`, clipped to [0, n).
    """
    i = torch.arange(n, device=device)
    band = ((i.view(-1, 1) - i.view(1, -1)).abs() <= radius).to(torch.float32)
    return (band / band.sum(dim=0, keepdim=True)).to(dtype)


def box_filter(volume: torch.Tensor, radius: int) -> torch.Tensor:
    """Mean of `volume` (B, D, H, W) over (2 radius + 1)^2 windows clipped to the image; same shape.

    Computed in the volume's dtype with the matrix product's own accumulation (fp32 for bf16).
    radius 0 returns the volume itself. A channels-last volume stays channels-last.
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if radius == 0:
        return volume
    B, D, H, W = volume.shape
    band_w = box_band(W, radius, volume.dtype, volume.device)
    band_h = box_band(H, radius, volume.dtype, volume.device)
    if D > 1 and volume.is_contiguous(memory_format=torch.channels_last):
        # (B, H, W, D) memory: both products read and write it contiguously, no transposes.
        last = volume.permute(0, 2, 3, 1)
        along_w = band_w.transpose(0, 1) @ last.reshape(B * H, W, D)
        out = band_h.transpose(0, 1) @ along_w.view(B, H, W * D)
        return out.view(B, H, W, D).permute(0, 3, 1, 2)
    return band_h.transpose(0, 1) @ (volume @ band_w)


GUIDED_EPS = 1e-4  # the guided filter's regulariser, for a guide in [0, 1] (docs/runs.md: chosen on training data)


def guided_filter(volume: torch.Tensor, guide: torch.Tensor, radius: int, eps: float = GUIDED_EPS) -> torch.Tensor:
    """He et al.'s guided filter of every disparity slice of `volume` (B, D, H, W) with the grey
    `guide` (B, 1, H, W), over (2 radius + 1)^2 windows clipped to the image (`box_filter`'s
    means). Same shape, fp32. (accel.operators.guided_mix: the same in one kernel.)

    Each slice p becomes a * I + b locally, a = cov(I, p) / (var(I) + eps), b = mean(p) - a
    mean(I), the coefficients averaged over the windows that hold the pixel: a mean that does not
    cross an edge of the guide (Hosni et al.'s cost-volume filtering). Where the guide is flat
    it is the box mean of the box means (a tent-weighted window of twice the reach).
    """
    volume, guide = volume.float(), guide.float()
    mean_i = box_filter(guide, radius)
    var_i = box_filter(guide * guide, radius) - mean_i * mean_i
    mean_p = box_filter(volume, radius)
    cov = box_filter(volume * guide, radius) - mean_i * mean_p
    a = cov / (var_i + eps)
    b = mean_p - a * mean_i
    return box_filter(a, radius) * guide + box_filter(b, radius)
