"""Discontinuity mask of a ground-truth disparity map (paper III, "Training Loss").

The paper's text and its output formula disagree about which case marks both edges; this
follows the text, as docs/design.md fixes it. For each image row, over valid pixels only (invalid
pixels neither update the running maximum nor get marked, and neighbours are the previous and
next *valid* pixels):

1. Y(x) = x - D(x), where the pixel lands in the right image;
2. Ymax(x) = running maximum of Y from the left;
3. M(x) = [Ymax(x) - Y(x) > eps]: runs of M = 1 are pixels hidden behind an earlier surface;
4. the edges of each run are Ym (the pixel before it), y1 (its first), yn (its last) and Yk
   (the pixel after it);
5. (Ym, y1) is always kept; (yn, Yk) is kept only where Y(Yk) - Y(yn) > eps (the row jumps up
   again: a thin object such as a pole), and dropped where Y just continues (a large object);
6. the output marks the kept pixels.
"""

from __future__ import annotations

import torch


def discontinuity_mask(disparity: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Boolean mask of the kept discontinuity pixels.

    disparity: (..., H, W) float, pixels of the left image; NaN or inf = invalid.
    Returns a bool tensor of the same shape. Vectorised over all rows at once.
    """
    if disparity.dim() < 2:
        raise ValueError(f"disparity must be (..., H, W), got {tuple(disparity.shape)}")
    shape = disparity.shape
    D = disparity.reshape(-1, shape[-1]).double()
    R, W = D.shape
    valid = torch.isfinite(D)
    x = torch.arange(W, dtype=torch.float64, device=D.device).expand(R, W)
    Y = torch.where(valid, x - D, torch.full_like(D, -torch.inf))
    Ymax = torch.cummax(Y, dim=1).values
    M = valid & (Ymax - Y > eps)

    # Index of the previous valid pixel (-1 where none).
    idx = torch.arange(W, device=D.device).expand(R, W)
    last_valid = torch.cummax(torch.where(valid, idx, torch.full_like(idx, -1)), dim=1).values
    prev = torch.cat([torch.full((R, 1), -1, device=D.device, dtype=idx.dtype), last_valid[:, :-1]], dim=1)
    has_prev = valid & (prev >= 0)
    prev_safe = prev.clamp(min=0)
    M_prev = torch.gather(M, 1, prev_safe) & has_prev
    Y_prev = torch.gather(Y, 1, prev_safe)

    starts = M & ~M_prev & has_prev  # x is y1, prev is Ym
    ends = ~M & M_prev & valid  # x is Yk, prev is yn
    ends = ends & (Y - Y_prev > eps)

    keep_here = starts | ends
    out = keep_here.clone()
    rows = torch.arange(R, device=D.device).unsqueeze(1).expand(R, W)
    out[rows[keep_here], prev[keep_here]] = True
    return out.reshape(shape)
