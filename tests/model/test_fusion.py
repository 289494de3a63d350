import pytest
import torch

from mscv_viz.model.fusion import fold_batchnorm
from mscv_viz.model.mscvnet import MSCVNet

from .test_mscvnet import small


def test_folded_model_computes_the_same_disparity():
    torch.manual_seed(0)
    model = MSCVNet(small("mscvnet"))
    model.train()
    with torch.no_grad():  # give the BatchNorms non-trivial running statistics
        for _ in range(3):
            model(torch.rand(2, 3, 48, 96), torch.rand(2, 3, 48, 96))
    model.eval()
    left, right = torch.rand(1, 3, 48, 96), torch.rand(1, 3, 48, 96)
    with torch.no_grad():
        before = model(left, right).disparity
        n = fold_batchnorm(model)
        after = model(left, right).disparity
    assert n > 50 and not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    torch.testing.assert_close(after, before, atol=1e-3, rtol=1e-4)


def test_refuses_training_mode():
    with pytest.raises(ValueError, match="eval mode"):
        fold_batchnorm(MSCVNet(small("mscvnet")).train())
