"""5x5 census transform on Y and its Hamming cost volume (paper III-A-1, eq. 2).

Bit rule: bit i = 1 where the centre is greater than neighbour i (the paper's zeta); the 24
neighbours are taken in raster order (dy, dx) from (-2, -2) to (2, 2), skipping the centre, and
bit i has weight 2**i in the packed code. Border rule: the image is replicated outward, so
neighbours outside the image equal the nearest edge pixel.

The Hamming volume is a banded matrix product: for bit vectors hamming(a, b) = |a| + |b| - 2 a.b
(ops.shift.banded_dot_volume), with the band read as a strided view or, for ONNX export, gathered
by index. tests/reference.py holds the slow definitions it is checked against (packed codes with
a SWAR popcount, and sum |a - b| over float bits).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.hardware import fast_exact_dtype
from mscv_viz.ops.shift import banded_dot_volume

CENSUS_OFFSETS: tuple[tuple[int, int], ...] = tuple(
    (dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if (dy, dx) != (0, 0)
)
CENSUS_BITS = len(CENSUS_OFFSETS)  # 24: Hamming distances lie in 0..24


def census_bits(y: torch.Tensor) -> torch.Tensor:
    """5x5 census bits of a single-channel image.

    y: (B, 1, H, W) float (the Y channel). Returns (B, 24, H, W) in the same float dtype with
    values 0 or 1: channel i = [centre > neighbour i]. Replicate border.
    """
    if y.dim() != 4 or y.shape[1] != 1:
        raise ValueError(f"census_bits expects (B, 1, H, W), got {tuple(y.shape)}")
    H, W = y.shape[-2:]
    padded = F.pad(y, (2, 2, 2, 2), mode="replicate")
    neighbours = torch.cat([padded[..., 2 + dy : 2 + dy + H, 2 + dx : 2 + dx + W] for dy, dx in CENSUS_OFFSETS], dim=1)
    return (y > neighbours).to(y.dtype)


def hamming_cost_volume_matmul(
    bits_left: torch.Tensor,
    bits_right: torch.Tensor,
    num_disp: int,
    band: str = "strided",
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """The same volume as a banded matrix product: |a| + |b| - 2 a.b over the 24 bit channels.

    Both popcounts ride along as extra channels (left [-2a, 1, |a|] . right [b, |b|, 1]), so one
    product gives the distance. Every operand and result is a small integer, exact in bf16, so
    the product runs in bf16 where that is fast (`fast_exact_dtype`); returns float32, or
    writes into `out` ("strided" band only; any dtype holding 0..24 exactly) and returns it.
    """
    with torch.autocast(device_type=bits_left.device.type, enabled=False):
        # "gather" is the ONNX path: fp32 there, as ONNX Runtime's CPU kernels lack most bf16 ops.
        dtype = torch.float32 if band == "gather" else fast_exact_dtype(bits_left.device)
        bl, br = bits_left.to(dtype), bits_right.to(dtype)
        ones = torch.ones_like(bl[:, :1])
        left = torch.cat([-2.0 * bl, ones, bl.sum(1, keepdim=True)], 1)
        right = torch.cat([br, br.sum(1, keepdim=True), ones], 1)
        if out is not None:
            return banded_dot_volume(left, right, num_disp, band=band, out=out)
        return banded_dot_volume(left, right, num_disp, band=band).float()


def census_cost_volume(
    y_left: torch.Tensor, y_right: torch.Tensor, num_disp: int, exportable: bool = False
) -> torch.Tensor:
    """Census cost volume of two (B, 1, H, W) Y images: (B, num_disp, H, W) float32 in 0..24
    (lower is better). exportable: the band gathered by index (exports to ONNX), else a strided view."""
    band = "gather" if exportable else "strided"
    return hamming_cost_volume_matmul(census_bits(y_left.float()), census_bits(y_right.float()), num_disp, band)


class CensusCostVolume(nn.Module):
    """Module twin of `census_cost_volume` (no parameters)."""

    def __init__(self, num_disp: int, exportable: bool = False) -> None:
        super().__init__()
        self.num_disp, self.exportable = num_disp, exportable

    def forward(self, y_left: torch.Tensor, y_right: torch.Tensor) -> torch.Tensor:
        return census_cost_volume(y_left, y_right, self.num_disp, self.exportable)
