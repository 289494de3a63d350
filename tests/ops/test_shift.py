import torch

from mscv_viz.ops.shift import banded_dot_volume

from ..reference import shifted_volume


def test_banded_matches_loop_for_every_block_and_range():
    torch.manual_seed(0)
    left, right = torch.randn(2, 5, 7, 50, dtype=torch.float64), torch.randn(2, 5, 7, 50, dtype=torch.float64)
    for num_disp in (1, 2, 8, 60):
        ref = shifted_volume(left, right, num_disp, lambda a, b: (a * b).sum(1))
        for block in (16, 50, 128):
            torch.testing.assert_close(banded_dot_volume(left, right, num_disp, block=block), ref)


def test_border_rule_is_clamp_to_first_column():
    left = torch.ones(1, 1, 1, 4)
    right = torch.tensor([[[[5.0, 1.0, 2.0, 3.0]]]])
    vol = banded_dot_volume(left, right, 3)
    assert vol[0, 2, 0].tolist() == [5.0, 5.0, 5.0, 1.0]  # x - 2 < 0 -> right[0]
