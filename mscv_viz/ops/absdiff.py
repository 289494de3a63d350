"""Absolute-difference cost volume (the AD part of ADCensus, on U and on V)."""

from __future__ import annotations

import torch

from mscv_viz.ops.shift import gathered_volume, indexed_volume, shifted_volume, windowed_volume


def ad_cost_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, method: str = "loop", out: torch.Tensor | None = None
) -> torch.Tensor:
    """|left(x) - right(x - d)| of one channel.

    left, right: (B, 1, H, W) float (U or V of YUV). Returns (B, num_disp, H, W) cost in the
    channel's units (lower is better). Columns x < d use the clamped partner (see ops.shift).
    method: "loop" (a slice per disparity, the reference), "gather" (one gather; exports to ONNX
    compactly) or "index" (the right row indexed at x - d for all (x, d) at once, so the volume
    comes out in channels-last memory like the census and correlation volumes). Alone, "index"
    is slower (27 vs 16 ms for 96 x 188 x 621 here); inside the whole network the two measured
    the same within noise (730-786 vs 755-760 ms per KITTI pair).
    "window" reads each pixel's partners as one window of the reversed right row (no index
    tensor; the network's inference path: alone 27 vs 40 ms for "index" with out=, 7 ms less per
    KITTI pair in the whole network).
    out: ("index" or "window") a (B, num_disp, H, W) tensor or view the volume is written into.
    """
    if out is not None and method not in ("index", "window"):
        raise ValueError(f"out= needs method='index' or 'window', not {method!r}")
    if method == "window":
        return windowed_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: torch.sub(b, a).abs_(), out=out)
    if method == "gather":
        return gathered_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())
    if method == "index":
        return indexed_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: b.sub_(a).abs_(), out=out)
    if method != "loop":
        raise ValueError(f"unknown AD method {method!r}; choose loop, gather, index or window")
    return shifted_volume(left[:, 0], right[:, 0], num_disp, lambda a, b: (a - b).abs())
