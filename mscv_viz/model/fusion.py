"""Inference-time folding of BatchNorm into the convolution before it (eval mode only)."""

from __future__ import annotations

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def fold_batchnorm(model: nn.Module) -> int:
    """Fold every (Conv2d | ConvTranspose2d, BatchNorm2d) pair inside an nn.Sequential, in place.

    The BatchNorm becomes an Identity and the convolution gains the folded scale and bias, which
    computes the same function in eval mode with one pass fewer over memory. Returns the number of
    pairs folded. Only for inference: the model must be in eval mode.
    """
    if model.training:
        raise ValueError("fold_batchnorm needs a model in eval mode")
    folded = 0
    for module in model.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(bn, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(conv, bn, transpose=isinstance(conv, nn.ConvTranspose2d))
                module[i + 1] = nn.Identity()
                folded += 1
    return folded
