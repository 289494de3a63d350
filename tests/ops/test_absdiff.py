import torch

from mscv_viz.ops.absdiff import ad_cost_volume


def test_one_row_hand_worked():
    left = torch.tensor([[[[0.1, 0.5, 0.9]]]])
    right = torch.tensor([[[[0.5, 0.9, 0.2]]]])
    vol = ad_cost_volume(left, right, 2)
    torch.testing.assert_close(vol[0, 0, 0], torch.tensor([0.4, 0.4, 0.7]))
    # d = 1: x = 0 pairs with right[0] (clamped border), then left[x] vs right[x - 1].
    torch.testing.assert_close(vol[0, 1, 0], torch.tensor([0.4, 0.0, 0.0]))


def test_known_shift():
    torch.manual_seed(0)
    left = torch.rand(1, 1, 10, 50)
    right = torch.roll(left, -4, dims=-1)
    assert (ad_cost_volume(left, right, 10)[0, :, :, 10:-10].argmin(0) == 4).all()
