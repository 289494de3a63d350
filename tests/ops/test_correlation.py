import torch

from mscv_viz.ops.correlation import Correlation, correlation_volume

from .. import reference


def test_matches_definition_for_x_ge_d():
    torch.manual_seed(0)
    fl, fr = torch.randn(2, 5, 6, 20), torch.randn(2, 5, 6, 20)
    vol = correlation_volume(fl, fr, 8)
    for d in (0, 3, 7):
        expect = (fl[..., d:] * fr[..., : 20 - d]).mean(1)
        torch.testing.assert_close(vol[:, d, :, d:], expect)
    torch.testing.assert_close(vol[:, 3, :, :3], (fl[..., :3] * fr[..., :1]).mean(1))  # clamped border


def test_one_row_hand_worked():
    fl = torch.tensor([[[[1.0, 2.0, 3.0]], [[1.0, 0.0, 1.0]]]])  # (1, 2, 1, 3)
    fr = torch.tensor([[[[2.0, 1.0, 0.0]], [[0.0, 1.0, 1.0]]]])
    vol = correlation_volume(fl, fr, 2)
    torch.testing.assert_close(vol[0, 0, 0], torch.tensor([1.0, 1.0, 0.5]))
    torch.testing.assert_close(vol[0, 1, 0, 1:], torch.tensor([2.0, 2.0]))


def test_known_shift_argmax():
    torch.manual_seed(2)
    fl = torch.randn(1, 256, 12, 64)
    fr = torch.roll(fl, -5, dims=-1)
    assert (Correlation(12)(fl, fr)[0, :, :, 12:-12].argmax(0) == 5).all()


def test_matmul_path_matches_loop_path():
    torch.manual_seed(4)
    fl, fr = torch.randn(2, 8, 5, 150), torch.randn(2, 8, 5, 150)
    for d in (1, 7, 96, 200):
        ref = reference.correlation_volume(fl, fr, d)
        torch.testing.assert_close(correlation_volume(fl, fr, d), ref)
        torch.testing.assert_close(correlation_volume(fl, fr, d, exportable=True), ref)


def test_gradients_flow():
    fl = torch.randn(1, 3, 4, 9, dtype=torch.float64, requires_grad=True)
    fr = torch.randn(1, 3, 4, 9, dtype=torch.float64, requires_grad=True)
    for exportable in (False, True):
        assert torch.autograd.gradcheck(lambda a, b, e=exportable: correlation_volume(a, b, 4, e), (fl, fr))
