"""The one loop every matching volume shares: compare left(x) with right(x - d) for each d.

Border rule, the same for every volume (census, AD, correlation): a left column x < d has no
partner inside the right image, so it is compared with the right image's first column
(x - d clamped to 0, i.e. the right image replicated to the left). MSCVNET.md lets each project
pick this rule; Fast DS-CS copies column d's cost instead. Clamping keeps every volume defined
for any image width, including widths below the disparity range.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

PairFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def shifted_volume(
    left: torch.Tensor,
    right: torch.Tensor,
    num_disp: int,
    pair_fn: PairFn,
    out_dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Build a (B, num_disp, H, W) volume with vol[:, d, :, x] = pair_fn(left[..., x], right[..., x - d]).

    left, right: (B, ..., H, W) tensors of one view each (extra dims are for pair_fn to reduce).
    pair_fn maps two equally shaped (B, ..., H, w) slices to (B, H, w). Loops over d with
    whole-image slices: never materialises a (B, C, D, H, W) tensor.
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
