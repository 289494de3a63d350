"""The one loop every matching volume shares: compare left(x) with right(x - d) for each d.

Border rule, the same for every volume (census, AD, correlation): a left column x < d has no
partner inside the right image, so it is compared with the right image's first column
(x - d clamped to 0, i.e. the right image replicated to the left). docs/design.md lets each project
pick this rule; Fast DS-CS copies column d's cost instead. Clamping keeps every volume defined
for any image width, including widths below the disparity range.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

PairFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def banded_dot_volume(
    left: torch.Tensor,
    right: torch.Tensor,
    num_disp: int,
    block: int = 128,
    band: str = "strided",
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """vol[:, d, y, x] = sum_c left[:, c, y, x] * right[:, c, y, x - d], with the border rule above.

    A slice-per-disparity loop's volume (tests/reference.py) with a channel dot product, as batched matrix
    products: each block of `block` left columns is multiplied with the `block + num_disp - 1`
    right columns it can match, and the disparity band is gathered out. Matrix products run on
    the CPU's matrix units (AMX under bf16), which makes this several times faster than the loop.

    left, right: (B, C, H, W). Returns (B, num_disp, H, W) in the product's dtype (channels-last
    memory for "strided").
    band: "strided" reads the band as a strided view (fastest); "gather" gathers it with an index
    tensor in one block of the whole width (a Python loop over blocks would freeze the export's
    width), which exports to ONNX (MatMul + GatherElements) with dynamic image sizes.
    out: ("strided" only) a (B, num_disp, H, W) tensor or view to write the volume into, in its
    own dtype (e.g. one plane of a larger buffer); returned.
    """
    if left.shape != right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} differ")
    B, C, H, W = left.shape
    D = num_disp
    right_padded = _pad_left_edge(right, D)
    rows_l = left.permute(0, 2, 3, 1).reshape(B * H, W, C)  # (BH, W, C)
    # Right columns in reverse order, so that the disparity band of each product block is a plain
    # strided view: left column i and disparity d meet reversed column (wb - 1 - i + d).
    rows_r = right_padded.flip(-1).permute(0, 2, 1, 3).reshape(B * H, C, W + D - 1)
    if band == "gather":
        i = torch.arange(W, device=left.device).view(W, 1)
        idx = (W - 1) - i + torch.arange(D, device=left.device).view(1, D)
        prod = torch.bmm(rows_l, rows_r)  # (BH, W, W + D - 1)
        return torch.gather(prod, 2, idx.expand(B * H, W, D)).reshape(B, H, W, D).permute(0, 3, 1, 2)
    # Channels-last memory ((B, H, W, D) order): the band of each block is written contiguously,
    # and the convolutions and the head that read the volume want that layout anyway.
    if out is not None and out.shape != (B, D, H, W):
        raise ValueError(f"out is {tuple(out.shape)}, the volume {(B, D, H, W)}")
    vol = (
        out
        if out is not None
        else torch.empty(
            (B, D, H, W),
            dtype=torch.promote_types(left.dtype, right.dtype),
            device=left.device,
            memory_format=torch.channels_last,
        )
    )
    for x0 in range(0, W, block):
        wb = min(block, W - x0)
        lo = W - x0 - wb  # reversed index of padded column x0 + wb + D - 2
        prod = torch.bmm(rows_l[:, x0 : x0 + wb], rows_r[:, :, lo : lo + wb + D - 1])  # (BH, wb, wb + D - 1)
        diag = prod.as_strided((B * H, wb, D), (wb * (wb + D - 1), wb + D - 2, 1), prod.storage_offset() + wb - 1)
        vol[..., x0 : x0 + wb] = diag.view(B, H, wb, D).permute(0, 3, 1, 2)
    return vol


def _pad_left_edge(right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """The right view with its first column replicated num_disp - 1 times to the left: column
    x - d + (num_disp - 1) of the result is right[x - d] with x - d clamped to 0 (the border rule)."""
    if num_disp <= 1:
        return right
    return torch.cat([right[..., :1].expand(*right.shape[:-1], num_disp - 1), right], dim=-1)


def gathered_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int, pair_fn: PairFn) -> torch.Tensor:
    """The slice-per-disparity volume of single-channel maps in one gather: (B, H, W) each -> (B, D, H, W).

    The right map, padded with its first column, is gathered at x - d + (D - 1) for every (d, x);
    few, large ops, so it exports to ONNX compactly. Memory: one (B, D, H, W) tensor.
    """
    B, H, W = left.shape
    D = num_disp
    right_padded = _pad_left_edge(right, D)
    x = torch.arange(W, device=left.device).view(1, 1, 1, W)
    d = torch.arange(D, device=left.device).view(1, D, 1, 1)
    idx = (x - d + (D - 1)).expand(B, D, H, W)
    shifted = torch.gather(right_padded.unsqueeze(1).expand(B, D, H, W + D - 1), 3, idx)
    return pair_fn(left.unsqueeze(1).expand(B, D, H, W), shifted)


def windowed_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, pair_fn: PairFn, out: torch.Tensor | None = None
) -> torch.Tensor:
    """The same volume as `gathered_volume`, without an index tensor: (B, H, W) maps ->
    (B, D, H, W) channels-last memory, or written into `out` (a (B, D, H, W) tensor or view,
    any dtype) and `out` returned.

    With the right row padded (the border rule) and reversed, the D partners of left column x
    are one contiguous window of it, starting at W - 1 - x: `unfold` reads them all in place, so
    the volume comes out in reversed column order and `index_copy_` writes it back in order.
    Faster than indexing in (B, H, W, D) order (docs/speed.md): the inference path's AD volumes
    (accel.operators). pair_fn gets the reversed left (B, H, W, 1)
    and the windows (B, H, W, D), a view that must not be written.
    """
    W, D = left.shape[-1], num_disp
    windows = _pad_left_edge(right, D).flip(-1).unfold(-1, D, 1)  # [..., i, d] = right[W - 1 - i - d]
    reversed_volume = pair_fn(left.flip(-1).unsqueeze(-1), windows)
    if out is None:
        B, H = left.shape[0], left.shape[-2]
        out = torch.empty(
            (B, D, H, W), dtype=reversed_volume.dtype, device=left.device, memory_format=torch.channels_last
        )
    columns = torch.arange(W - 1, -1, -1, device=left.device)
    out.permute(0, 2, 3, 1).index_copy_(2, columns, reversed_volume.to(out.dtype))
    return out
