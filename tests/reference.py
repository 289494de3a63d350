"""Slow, obvious definitions the package's volumes are checked against (used by tests only).

Each loops over disparities with whole-image slices, under the border rule of ops.shift (a left
column x < d is compared with the right image's first column).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from mscv_viz.ops.census import CENSUS_BITS, census_bits

PairFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def shifted_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, pair_fn: PairFn, out_dtype: torch.dtype | None = None
) -> torch.Tensor:
    """(B, num_disp, H, W) volume with vol[:, d, :, x] = pair_fn(left[..., x], right[..., x - d]).

    left, right: (B, ..., H, W) tensors of one view each (extra dims are for pair_fn to reduce).
    pair_fn maps two equally shaped (B, ..., H, w) slices to (B, H, w).
    """
    if left.shape != right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} differ")
    B, H, W = left.shape[0], left.shape[-2], left.shape[-1]
    vol = torch.empty((B, num_disp, H, W), dtype=out_dtype or left.dtype, device=left.device)
    for d in range(num_disp):
        if d < W:
            vol[:, d, :, d:] = pair_fn(left[..., d:], right[..., : W - d])
        if d > 0:
            k = min(d, W)
            edge = right[..., :1].expand(*right.shape[:-1], k)
            vol[:, d, :, :k] = pair_fn(left[..., :k], edge)
    return vol


_BIT_WEIGHTS = 2.0 ** torch.arange(CENSUS_BITS, dtype=torch.float32)


def census_transform(y: torch.Tensor) -> torch.Tensor:
    """Packed 5x5 census codes of (B, 1, H, W) float: (B, H, W) int32 in [0, 2**24), bit i of
    weight 2**i (exact: every partial sum is an integer below 2**24)."""
    bits = census_bits(y.float())
    return torch.einsum("bchw,c->bhw", bits, _BIT_WEIGHTS.to(bits.device)).to(torch.int32)


def popcount24(x: torch.Tensor) -> torch.Tensor:
    """Number of set bits of int32 values below 2**24 (SWAR: no popcount op exists in torch)."""
    x = x - ((x >> 1) & 0x55555555)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    return (x & 0xFF) + ((x >> 8) & 0xFF) + ((x >> 16) & 0xFF)


def census_volume_swar(y_left: torch.Tensor, y_right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """Census Hamming volume from packed codes: (B, num_disp, H, W) float32 in 0..24."""
    codes_left, codes_right = census_transform(y_left), census_transform(y_right)
    return shifted_volume(
        codes_left, codes_right, num_disp, lambda a, b: popcount24(a ^ b).float(), out_dtype=torch.float32
    )


def census_volume_bits(bits_left: torch.Tensor, bits_right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """The same volume from (B, 24, H, W) float bit channels: sum over bits of |a - b|."""
    return shifted_volume(
        bits_left, bits_right, num_disp, lambda a, b: (a - b).abs().sum(dim=1), out_dtype=bits_left.dtype
    )


def ad_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """|left(x) - right(x - d)| of (B, 1, H, W) maps: (B, num_disp, H, W)."""
    return shifted_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())


def correlation_volume(features_left: torch.Tensor, features_right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """Mean over channels of f_l(x) * f_r(x - d) of (B, C, H, W) features: (B, num_disp, H, W)."""
    return shifted_volume(features_left, features_right, num_disp, lambda a, b: (a * b).mean(dim=1))
