import torch

from mscv_viz.ops.absdiff import ad_cost_volume
from mscv_viz.ops.shift import windowed_volume

from ..reference import ad_volume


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


def test_gather_is_the_reference_loop():
    torch.manual_seed(1)
    left, right = torch.rand(2, 1, 6, 40), torch.rand(2, 1, 6, 40)
    for d in (1, 9, 50):
        assert torch.equal(ad_cost_volume(left, right, d), ad_volume(left, right, d))


def _windowed(left, right, d, out=None):
    return windowed_volume(left[:, 0], right[:, 0], d, lambda a, b: torch.sub(b, a).abs_(), out=out)


def test_window_path_identical_for_ranges_below_and_above_the_width():
    # The inference path (accel.operators.census_ad_planar's reference) writes U and V volumes
    # straight into one (B, H, W, 3, D) buffer this way.
    torch.manual_seed(5)
    left, right = torch.rand(2, 1, 5, 30), torch.rand(2, 1, 5, 30)
    for d in (1, 7, 30, 45):
        vol = _windowed(left, right, d)
        assert torch.equal(vol, ad_volume(left, right, d)), d
        assert d == 1 or vol.is_contiguous(memory_format=torch.channels_last)
    buffer = torch.zeros(2, 5, 30, 3, 7, dtype=torch.bfloat16)
    plane = buffer[:, :, :, 2].permute(0, 3, 1, 2)
    assert _windowed(left, right, 7, out=plane) is plane
    assert torch.equal(plane, ad_volume(left, right, 7).to(torch.bfloat16))
    assert not buffer[:, :, :, :2].any()  # the other planes are untouched
