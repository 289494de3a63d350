"""From the head's 1/2-resolution logits to a full-resolution disparity, keeping depth edges sharp.

The soft-argmin (the expectation over all D/2 disparities) is what trains: it is differentiable
everywhere. At a depth edge a pixel's distribution has two modes, foreground and background, and
its expectation lies between them, on neither surface. `mode_disparity` takes the expectation
over a few bins around the most likely disparity only (the sub-pixel MAP of Tulyakov et al.,
"Practical Deep Stereo", NeurIPS 2018): the same value on a one-mode pixel, one surface's on a
two-mode one.

Bilinear x2 up-sampling blends the two sides of every edge as well, and mixes the value of a
pixel that fails the left-right check into its consistent neighbours (the fill replaces only the
failing pixel). `edge_aware_upsample` interpolates where the neighbourhood is smooth and
consistent and copies the nearest 1/2-resolution pixel elsewhere.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

MODE_RADIUS = 2  # bins (1/2-resolution px) either side of the most likely disparity
EDGE_SPAN_PX = 2.0  # full-resolution px: a 3 x 3 half-resolution neighbourhood spanning more is an edge


def mode_disparity(logits: torch.Tensor, radius: int = MODE_RADIUS) -> torch.Tensor:
    """(B, D, h, w) logits -> (B, 1, h, w) fp32: the softmax renormalised over the 2 radius + 1
    bins around each pixel's largest logit (fewer at the range's ends), and its expectation."""
    D = logits.shape[1]
    logits = logits.float()
    best = logits.argmax(dim=1, keepdim=True)  # (B, 1, h, w)
    offsets = torch.arange(-radius, radius + 1, device=logits.device).view(1, -1, 1, 1)
    bins = best + offsets  # (B, 2r + 1, h, w)
    inside = (bins >= 0) & (bins < D)
    window = logits.gather(1, bins.clamp(0, D - 1)).masked_fill(~inside, float("-inf"))
    prob = torch.softmax(window, dim=1)
    return (prob * bins.to(prob.dtype)).sum(dim=1, keepdim=True)


def edge_aware_upsample(
    disparity_s2: torch.Tensor, consistent: torch.Tensor | None, span_px: float = EDGE_SPAN_PX
) -> torch.Tensor:
    """(B, 1, h, w) disparity in 1/2-resolution px -> (B, 1, 2h, 2w) in full-resolution px.

    Bilinear (align_corners=False, as the training path) where the pixel's 3 x 3 neighbourhood at
    1/2 resolution spans at most span_px full-resolution px and all of it is consistent;
    nearest-neighbour elsewhere. consistent: (B, 1, h, w) bool verdicts at 1/2 resolution, or None
    (no check: smoothness alone decides)."""
    d = disparity_s2.float()
    bilinear = F.interpolate(d, scale_factor=2, mode="bilinear", align_corners=False)
    nearest = F.interpolate(d, scale_factor=2, mode="nearest")
    span = F.max_pool2d(d, 3, 1, 1) + F.max_pool2d(-d, 3, 1, 1)  # max - min, replicate-free: -inf padding
    smooth = 2.0 * span <= span_px
    if consistent is not None:
        # min over the window of the verdicts; padding counts as consistent (max_pool pads -inf)
        smooth = smooth & (F.max_pool2d((~consistent).float(), 3, 1, 1) == 0)
    smooth = F.interpolate(smooth.float(), scale_factor=2, mode="nearest") > 0.5
    return 2.0 * torch.where(smooth, bilinear, nearest)
