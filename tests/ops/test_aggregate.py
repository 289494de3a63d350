import pytest
import torch
import torch.nn.functional as F

from mscv_viz.ops.aggregate import box_band, box_filter, guided_filter


@pytest.mark.parametrize("radius", [1, 2, 4, 8])
@pytest.mark.parametrize("size", [(7, 11), (20, 33), (5, 64)])
def test_matches_clipped_average_pooling(radius, size):
    torch.manual_seed(radius)
    x = torch.randn(2, 6, *size, dtype=torch.float64)
    expect = F.avg_pool2d(x, 2 * radius + 1, 1, radius, count_include_pad=False) if min(size) > 2 * radius else None
    got = box_filter(x, radius)
    if expect is None:  # avg_pool2d refuses padding over half the kernel: sum by hand instead
        H, W = size
        expect = torch.empty_like(x)
        for i in range(H):
            for j in range(W):
                win = x[..., max(0, i - radius) : i + radius + 1, max(0, j - radius) : j + radius + 1]
                expect[..., i, j] = win.mean(dim=(-2, -1))
    torch.testing.assert_close(got, expect)


def test_one_row_hand_worked():
    x = torch.tensor([[[[3.0, 0.0, 6.0, 0.0]]]])
    torch.testing.assert_close(box_filter(x, 1), torch.tensor([[[[1.5, 3.0, 2.0, 3.0]]]]))


def test_radius_zero_is_identity_and_negative_is_refused():
    x = torch.randn(1, 2, 4, 5)
    assert box_filter(x, 0) is x
    with pytest.raises(ValueError, match="radius"):
        box_filter(x, -1)


def test_band_columns_average():
    band = box_band(10, 3, torch.float32, torch.device("cpu"))
    torch.testing.assert_close(band.sum(0), torch.ones(10))
    assert (band[:, 0] > 0).sum() == 4 and (band[:, 5] > 0).sum() == 7


def test_bf16_stays_close():
    torch.manual_seed(0)
    x = torch.randn(1, 4, 30, 50)
    err = (box_filter(x.bfloat16(), 4).float() - box_filter(x, 4)).abs().max()
    assert err < 0.02


def test_gradient_is_the_adjoint():
    torch.manual_seed(1)
    x = torch.randn(1, 1, 6, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: box_filter(t, 2), (x,))


def test_channels_last_volume_gives_the_same_mean_and_keeps_its_layout():
    torch.manual_seed(2)
    x = torch.randn(2, 7, 9, 13, dtype=torch.float64)
    cl = x.contiguous(memory_format=torch.channels_last)
    out = box_filter(cl, 2)
    torch.testing.assert_close(out, box_filter(x, 2))
    assert out.is_contiguous(memory_format=torch.channels_last)


def test_guided_filter_keeps_a_cost_edge_that_follows_the_image():
    # A left half dark and a right half bright; one disparity slice's cost steps where the image
    # does. The box mean smears the step over the window, the guided filter keeps it.
    guide = torch.zeros(1, 1, 12, 24)
    guide[..., 12:] = 1.0
    volume = torch.cat([guide, 1 - guide], dim=1) * 5.0  # two slices, the step both ways
    guided = guided_filter(volume, guide, radius=2)
    boxed = box_filter(volume, 2)
    assert guided.shape == volume.shape and guided.dtype == torch.float32
    torch.testing.assert_close(guided, volume, atol=0.05, rtol=0)
    assert (boxed - volume).abs().max() > 1.0


def test_guided_filter_on_a_flat_guide_is_the_mean_of_box_means():
    torch.manual_seed(0)
    volume = torch.randn(1, 3, 9, 14, dtype=torch.float64)
    guide = torch.full((1, 1, 9, 14), 0.4, dtype=torch.float64)
    expect = box_filter(box_filter(volume, 1), 1).float()
    torch.testing.assert_close(guided_filter(volume, guide, radius=1), expect, atol=1e-5, rtol=0)
