"""MSCVNet's training loss (paper III, eq. for L; after Fast DS-CS)."""

from __future__ import annotations

import torch


def valid_disparity(gt: torch.Tensor, max_disp: float = 192.0) -> torch.Tensor:
    """Pixels the loss and training metrics use: finite and 0 < d_gt < max_disp."""
    return torch.isfinite(gt) & (gt > 0) & (gt < max_disp)


def mscv_loss(
    pred: torch.Tensor,
    gt: torch.Tensor,
    mask: torch.Tensor | None = None,
    tau: float = 1.0,
    lam: float = 0.5,
    max_disp: float = 192.0,
) -> torch.Tensor:
    """L = mean over valid pixels of max(tau, |d_gt - d_pred| * (1 - lam * mask)) ** (1/8).

    pred, gt: (B, 1, H, W) disparities in pixels (gt NaN = invalid). mask: bool, same shape,
    from `discontinuity_mask` (None = no discontinuity weighting, the paper's lambda = 0 row).
    Returns a scalar. The paper writes (d_gt - d_pred) without a magnitude; the absolute value is
    what makes the ^(1/8) real. Values lie in [tau^(1/8), 192^(1/8)] = [1, 1.93] for tau = 1.
    Note the flat region: errors below tau get no gradient, and large errors get tiny ones.
    """
    valid = valid_disparity(gt, max_disp)
    if not bool(valid.any()):
        return pred.sum() * 0.0
    err = (torch.where(valid, gt, pred) - pred).abs()
    if mask is not None and lam != 0.0:
        err = err * (1.0 - lam * mask.to(err.dtype))
    return err.clamp(min=tau)[valid].pow(0.125).mean()


def smooth_l1_loss(pred: torch.Tensor, gt: torch.Tensor, max_disp: float = 192.0) -> torch.Tensor:
    """Smooth-L1 (beta = 1 px) over valid pixels: the warm-up loss used before `mscv_loss`."""
    valid = valid_disparity(gt, max_disp)
    if not bool(valid.any()):
        return pred.sum() * 0.0
    return torch.nn.functional.smooth_l1_loss(pred[valid], gt[valid], beta=1.0)


def volume_matching_loss(
    volume: torch.Tensor, target: torch.Tensor, stride: int, temperature: torch.Tensor | float = 1.0
) -> torch.Tensor:
    """Cross-entropy of one volume's own softmax over disparity against a target disparity.

    What makes a volume "earn its place" by itself: the winner-take-all of a correlation volume
    is only as good as its softmax is peaked at the right disparity. volume: (B, D, h, w), a
    similarity (higher is better; pass -cost for a cost volume) at 1/stride resolution; target:
    (B, 1, H, W) full-resolution pixels, NaN = no label. The target is sampled at each volume
    pixel's centre, divided by the stride, and split between its two neighbouring disparity
    bins (two-hot, so the expectation is exact). Pixels with no label, a label beyond D - 1, or
    a match off the right image (x - d < 0, where every volume clamps) are left out.
    """
    B, D, h, w = volume.shape
    t = target[..., stride // 2 :: stride, stride // 2 :: stride][..., :h, :w] / stride
    x = torch.arange(t.shape[-1], device=t.device, dtype=t.dtype)
    valid = torch.isfinite(t) & (t >= 0) & (t <= D - 1) & (x - t >= 0)
    if t.shape[-2:] != (h, w) or not bool(valid.any()):
        return volume.sum() * 0.0
    t = torch.where(valid, t, torch.zeros_like(t))
    low = t.floor().clamp(max=D - 2)
    frac = t - low
    log_p = torch.log_softmax(volume.float() * temperature, dim=1)
    low_i = low.long()
    nll = -((1 - frac) * log_p.gather(1, low_i) + frac * log_p.gather(1, low_i + 1))
    return nll[valid].mean()
