import torch

from mscv_viz.ops.color import rgb_to_yuv
from mscv_viz.ops.pooling import mean_pool2x2


def test_yuv_bt601_values():
    rgb = torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1)
    y, u, v = rgb_to_yuv(rgb).flatten().tolist()
    assert abs(y - 0.299) < 1e-6 and abs(u - 0.492 * -0.299) < 1e-6 and abs(v - 0.877 * 0.701) < 1e-6
    grey = torch.full((1, 3, 2, 2), 0.5)
    torch.testing.assert_close(rgb_to_yuv(grey)[:, 1:], torch.zeros(1, 2, 2, 2))


def test_mean_pool():
    x = torch.tensor([[1.0, 3.0, 5.0, 7.0], [1.0, 3.0, 5.0, 7.0]]).view(1, 1, 2, 4)
    assert mean_pool2x2(x).flatten().tolist() == [2.0, 6.0]
