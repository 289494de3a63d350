"""Self-supervision without ground truth: warp the right view by a disparity and compare.

The objectives the stereo literature trains on real pairs without labels (Godard et al.,
"Unsupervised monocular depth estimation with left-right consistency", CVPR 2017; Zhong et al.,
"Self-supervised learning for stereo matching", 2017): the right image resampled at x - d must
look like the left image (SSIM + L1, alpha = 0.85), except where the left pixel has no partner
(occluded or out of view); and the disparity is smooth where the image is (edge-aware
first-order smoothness). All functions take (B, C, H, W) images in [0, 1] and (B, 1, H, W)
disparities in pixels of those images.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_ALPHA = 0.85  # weight of (1 - SSIM) / 2 against L1 (Godard et al.)


def warp_right_to_left(right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """right (B, C, H, W) sampled at (x - d(x), y) with bilinear interpolation, border replicated."""
    B, _, H, W = right.shape
    x = torch.arange(W, device=right.device, dtype=disparity.dtype).view(1, 1, W)
    y = torch.arange(H, device=right.device, dtype=disparity.dtype).view(1, H, 1)
    gx = (x - disparity[:, 0]) * (2.0 / max(W - 1, 1)) - 1.0  # align_corners=True normalisation
    gy = (y * (2.0 / max(H - 1, 1)) - 1.0).expand(B, H, W)
    grid = torch.stack((gx, gy), dim=-1)
    return F.grid_sample(right, grid.to(right.dtype), mode="bilinear", padding_mode="border", align_corners=True)


def ssim_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2 over 3 x 3 windows, per pixel and channel: 0 = identical, 1 = opposite."""
    c1, c2 = 0.01**2, 0.03**2
    pad = (1, 1, 1, 1)
    a, b = F.pad(a, pad, mode="reflect"), F.pad(b, pad, mode="reflect")
    mu_a, mu_b = F.avg_pool2d(a, 3, 1), F.avg_pool2d(b, 3, 1)
    var_a = F.avg_pool2d(a * a, 3, 1) - mu_a**2
    var_b = F.avg_pool2d(b * b, 3, 1) - mu_b**2
    cov = F.avg_pool2d(a * b, 3, 1) - mu_a * mu_b
    ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
    return ((1 - ssim) / 2).clamp(0, 1)


def photometric_error(left: torch.Tensor, warped: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W): alpha (1 - SSIM) / 2 + (1 - alpha) |left - warped|, averaged over channels."""
    l1 = (left - warped).abs()
    return (SSIM_ALPHA * ssim_distance(left, warped) + (1 - SSIM_ALPHA) * l1).mean(dim=1, keepdim=True)


def visible_in_right(disparity: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """(B, 1, H, W) bool: left pixels that the right camera sees, by the disparity's own geometry.

    A left pixel lands at Y(x) = x - d(x) in the right image. It is hidden when a pixel to its
    right lands at or left of it (a nearer surface covers it: Y(x) > min_{x' > x} Y(x') + eps),
    and out of view when Y(x) < 0. The same reading of Y as the discontinuity mask, from the
    other side.
    """
    W = disparity.shape[-1]
    x = torch.arange(W, device=disparity.device, dtype=disparity.dtype)
    Y = x - disparity
    # Running minimum from the right of the pixels strictly to the right.
    from_right = torch.cummin(Y.flip(-1), dim=-1).values.flip(-1)
    after = torch.cat([from_right[..., 1:], torch.full_like(from_right[..., :1], float("inf"))], dim=-1)
    return (Y <= after + eps) & (Y >= 0)


def photometric_loss(
    left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean photometric error of the right view warped by `disparity`, over `valid` pixels
    (default: those visible in the right view by the disparity's own geometry, detached)."""
    error = photometric_error(left, warp_right_to_left(right, disparity))
    if valid is None:
        valid = visible_in_right(disparity.detach())
    weight = valid.to(error.dtype)
    return (error * weight).sum() / weight.sum().clamp(min=1.0)


def edge_aware_smoothness(disparity: torch.Tensor, image: torch.Tensor, scale_free: bool = True) -> torch.Tensor:
    """Mean |grad d| exp(-10 |grad I|) in x and y, d divided by its per-image mean (scale free;
    scale_free=False: in pixels, for a map near zero such as a refinement's residual).

    The factor 10 makes an edge of 0.1 in image intensity (in [0, 1]) let the disparity jump.
    """
    d = disparity / disparity.mean(dim=(2, 3), keepdim=True).clamp(min=1e-3) if scale_free else disparity
    dx, dy = (d[..., :, 1:] - d[..., :, :-1]).abs(), (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(dim=1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1, keepdim=True)
    return (dx * torch.exp(-10 * ix)).mean() + (dy * torch.exp(-10 * iy)).mean()
