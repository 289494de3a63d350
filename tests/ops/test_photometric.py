"""Self-supervised objectives: warping, SSIM, visibility and smoothness on hand-made cases."""

import torch

from mscv_viz.ops.photometric import (
    edge_aware_smoothness,
    photometric_error,
    photometric_loss,
    ssim_distance,
    visible_in_right,
    warp_right_to_left,
)


def _textured_pair(shift: int, h: int = 24, w: int = 64):
    """A random texture seen with a constant disparity `shift`: left(x) = right(x - shift)."""
    torch.manual_seed(0)
    wide = torch.rand(1, 3, h, w + shift)
    left, right = wide[..., :w], wide[..., shift:]
    return left, right


def test_warp_by_the_true_shift_reproduces_the_left_view():
    left, right = _textured_pair(5)
    warped = warp_right_to_left(right, torch.full((1, 1, 24, 64), 5.0))
    torch.testing.assert_close(warped[..., 5:], left[..., 5:])  # x - d >= 0: a real partner


def test_fractional_warp_interpolates_linearly():
    right = torch.arange(8.0).view(1, 1, 1, 8).expand(1, 1, 2, 8).contiguous()
    warped = warp_right_to_left(right, torch.full((1, 1, 2, 8), 1.5))
    torch.testing.assert_close(warped[0, 0, 0, 2:], torch.arange(8.0)[2:] - 1.5)


def test_photometric_loss_is_lowest_at_the_true_disparity():
    left, right = _textured_pair(7)
    losses = {d: float(photometric_loss(left, right, torch.full((1, 1, 24, 64), float(d)))) for d in range(3, 12)}
    assert min(losses, key=losses.get) == 7 and losses[7] < 0.01 * min(v for d, v in losses.items() if d != 7)


def test_ssim_distance_bounds():
    a = torch.rand(1, 3, 16, 16)
    assert float(ssim_distance(a, a).max()) < 1e-5
    assert float(ssim_distance(a, 1 - a).mean()) > 0.3
    assert photometric_error(a, a).shape == (1, 1, 16, 16)


def test_visible_in_right_marks_the_occluded_background_and_out_of_view():
    # One row: background d = 2, a foreground block d = 6 at x = 10..14.
    d = torch.full((1, 1, 1, 20), 2.0)
    d[..., 10:15] = 6.0
    visible = visible_in_right(d)[0, 0, 0]
    # Background x lands at x - 2; the block's first pixel (x = 10) lands at 4, so background
    # pixels landing beyond 4 + eps (eps = 1: x = 8, 9 land at 6, 7) are covered by the block.
    assert not visible[:2].any()  # x - 2 < 0: out of view
    assert visible[2:8].all() and not visible[8:10].any() and visible[10:].all()


def test_edge_aware_smoothness_forgives_jumps_at_image_edges():
    d = torch.ones(1, 1, 8, 16)
    d[..., 8:] = 3.0
    flat, edged = torch.zeros(1, 3, 8, 16), torch.zeros(1, 3, 8, 16)
    edged[..., 8:] = 1.0
    assert float(edge_aware_smoothness(d, edged)) < 0.01 * float(edge_aware_smoothness(d, flat))
    assert float(edge_aware_smoothness(torch.ones(1, 1, 8, 16), flat)) == 0.0
