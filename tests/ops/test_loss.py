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
