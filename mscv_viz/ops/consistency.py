"""Left-right consistency from one set of matching logits, the check classical SGM pipelines run.

The soft-argmin head scores every left pixel x against right pixel x - d. Read along the other
diagonal, the same scores rank, for each right pixel x', the left pixels x' + d: the right view's
disparity costs nothing but one more softmax over the volume. A left pixel whose disparity sends
it to a right pixel that disagrees (|d_left(x) - d_right(x - d_left(x))| > threshold), or out of
the right image, is occluded, out of view or mismatched; `ops.hole_filling.fill_inconsistent`
replaces it with the KITTI devkit's background interpolation (the smaller of the nearest
consistent disparities to its left and right in the row), as SGM's holes are filled before scoring.
"""

from __future__ import annotations

import torch

NEG_LOGIT = -1e4  # a logit no softmax weight survives: right pixels whose partner x' + d is off the image


def right_view_logits(logits: torch.Tensor, exportable: bool = False) -> torch.Tensor:
    """(B, D, h, w) left-view logits L[d, y, x] (left x with right x - d) -> the right view's
    R[d, y, x'] = L[d, y, x' + d], NEG_LOGIT where x' + d >= w. Returned as (B, h, w, D).

    Fast path: in (B, h, w, D) memory, element (x' + d, d) sits at offset x' * D + d * (D + 1),
    so after padding w by D columns the right view is one strided view. exportable: an index
    gather instead (ONNX has no strided views).
    """
    B, D, h, w = logits.shape
    rows = logits.permute(0, 2, 3, 1)  # (B, h, w, D); free for channels-last logits
    x = torch.arange(w, device=logits.device).view(w, 1)
    d = torch.arange(D, device=logits.device).view(1, D)
    if exportable:
        idx = (x + d).clamp(max=w - 1)
        gathered = torch.gather(rows, 2, idx.expand(B, h, w, D))
        return torch.where(x + d < w, gathered, torch.full_like(gathered, NEG_LOGIT))
    padded = torch.empty((B, h, w + D, D), dtype=logits.dtype, device=logits.device)
    padded[:, :, :w] = rows
    padded[:, :, w:] = NEG_LOGIT
    return padded.as_strided((B, h, w, D), ((w + D) * h * D, (w + D) * D, D, D + 1))


def soft_argmin_rows(logits_rows: torch.Tensor) -> torch.Tensor:
    """(B, h, w, D) logits -> (B, h, w) expected disparity index."""
    prob = torch.softmax(logits_rows, dim=-1)
    d = torch.arange(logits_rows.shape[-1], dtype=prob.dtype, device=prob.device)
    return prob @ d


def left_right_consistent(
    disparity_left: torch.Tensor, disparity_right: torch.Tensor, threshold: float
) -> torch.Tensor:
    """(B, h, w) bool: the right disparity at round(x - d_left(x)) is within `threshold` of
    d_left(x), and that right pixel is inside the image. Both maps in the same pixel units."""
    B, h, w = disparity_left.shape
    x = torch.arange(w, device=disparity_left.device, dtype=disparity_left.dtype).view(1, 1, w)
    partner = torch.round(x - disparity_left)
    inside = partner >= 0
    partner = partner.clamp(0, w - 1).long()
    agree = (disparity_left - torch.gather(disparity_right, 2, partner)).abs() <= threshold
    return inside & agree


def verdicts_to_full_resolution(consistent: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, h, w) verdicts at 1/2 resolution -> (B, 1, H, W) by nearest up-sampling, cropped to `size`."""
    full = consistent.unsqueeze(1).repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)
    return full[..., : size[0], : size[1]]
