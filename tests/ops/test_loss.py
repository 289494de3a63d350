import math

import torch

from mscv_viz.ops.loss import mscv_loss, smooth_l1_loss


def test_hand_worked_values():
    pred = torch.tensor([10.0, 10.0, 10.0, 10.0]).view(1, 1, 1, 4)
    gt = torch.tensor([10.5, 12.0, 26.0, math.nan]).view(1, 1, 1, 4)
    # |e| = 0.5 -> max(1, .) = 1; 2 -> 2; 16 -> 16; NaN ignored.
    expect = (1 + 2**0.125 + 16**0.125) / 3
    torch.testing.assert_close(mscv_loss(pred, gt, lam=0.0), torch.tensor(expect))
    mask = torch.tensor([False, False, True, False]).view(1, 1, 1, 4)
    expect_masked = (1 + 2**0.125 + 8**0.125) / 3  # 16 * (1 - 0.5)
    torch.testing.assert_close(mscv_loss(pred, gt, mask, lam=0.5), torch.tensor(expect_masked))


def test_invalid_range_excluded_and_empty():
    pred = torch.zeros(1, 1, 1, 3)
    gt = torch.tensor([0.0, 200.0, math.nan]).view(1, 1, 1, 3)  # none in 0 < d < 192
    assert float(mscv_loss(pred, gt)) == 0.0 and float(smooth_l1_loss(pred, gt)) == 0.0


def test_gradient_only_above_tau():
    pred = torch.tensor([10.0, 10.0]).view(1, 1, 1, 2).requires_grad_()
    gt = torch.tensor([10.5, 20.0]).view(1, 1, 1, 2)
    mscv_loss(pred, gt, lam=0.0).backward()
    assert pred.grad[0, 0, 0, 0] == 0 and pred.grad[0, 0, 0, 1] < 0


def test_volume_matching_loss_prefers_a_volume_peaked_at_the_target():
    from mscv_viz.ops.loss import volume_matching_loss

    D, h, w, stride = 16, 4, 12, 2
    target = torch.full((1, 1, h * stride, w * stride), 2 * 5.25)  # 5.25 at 1/2 resolution
    target[..., :, :4] = math.nan
    right = torch.zeros(1, D, h, w)
    right[:, 5], right[:, 6] = 8.0, 8.0 * 0.25 / 0.75  # mass near 5 and 6
    wrong = torch.zeros(1, D, h, w)
    wrong[:, 12] = 8.0
    good, bad = volume_matching_loss(right, target, stride), volume_matching_loss(wrong, target, stride)
    assert float(good) < float(bad) and torch.isfinite(good)
    # Two-hot: the exact optimum puts 0.75 on bin 5 and 0.25 on bin 6; its cross-entropy is the entropy.
    logits = torch.full((1, D, h, w), -1e4)
    logits[:, 5], logits[:, 6] = math.log(0.75), math.log(0.25)
    entropy = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    torch.testing.assert_close(volume_matching_loss(logits, target, stride), torch.tensor(entropy))


def test_volume_matching_loss_ignores_unlabelled_and_out_of_view_pixels():
    from mscv_viz.ops.loss import volume_matching_loss

    vol = torch.randn(1, 8, 3, 5, requires_grad=True)
    nothing = torch.full((1, 1, 6, 10), math.nan)
    assert float(volume_matching_loss(vol, nothing, 2)) == 0.0
    off_view = torch.full((1, 1, 6, 10), 12.0)  # 6 at 1/2 resolution: x - 6 < 0 on every column of 5
    assert float(volume_matching_loss(vol, off_view, 2)) == 0.0
    volume_matching_loss(vol, torch.full((1, 1, 6, 10), 2.0), 2).backward()
    assert vol.grad is not None and float(vol.grad.abs().sum()) > 0
