import pytest
import torch

from mscv_viz.model.frozen_norm import freeze_group_norm
from mscv_viz.model.mscvnet import MSCVNet

from .test_mscvnet import small


def test_frozen_equals_group_norm_on_its_calibration_image():
    # Calibrated on one pair whose views are the same image, the BatchNorm statistics are that
    # image's group moments (the U-Net sees both views as a batch of two), so the frozen network
    # computes the GroupNorm network's function there; elsewhere it differs.
    torch.manual_seed(0)
    model = MSCVNet(small("mscvnet-fast")).eval()
    with torch.no_grad():
        for m in model.modules():  # non-trivial affine parameters
            if isinstance(m, torch.nn.GroupNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.2)
    left = torch.rand(1, 3, 48, 96)
    right = left.clone()
    frozen = freeze_group_norm(model, [(left, right)])
    assert frozen.config.norm == "batch" and not any(isinstance(m, torch.nn.GroupNorm) for m in frozen.modules())
    with torch.no_grad():
        expect, got = model(left, right).disparity, frozen(left, right).disparity
        other = torch.rand(1, 3, 48, 96), torch.rand(1, 3, 48, 96)
        apart = (model(*other).disparity - frozen(*other).disparity).abs().max()
    torch.testing.assert_close(got, expect, atol=2e-3, rtol=1e-4)
    assert apart > 1e-3


def test_freeze_refuses_other_norms_and_no_pairs():
    with pytest.raises(ValueError, match="GroupNorm model"):
        freeze_group_norm(MSCVNet(small("mscvnet")), [])
    with pytest.raises(ValueError, match="at least one"):
        freeze_group_norm(MSCVNet(small("mscvnet-fast")), [])
