"""Inference-time rewrites that compute the same function in fewer passes (eval mode only):
BatchNorm folded into the convolution before it, GroupNorm fused with the ReLU after it, and a
ReLU right after a convolution run inside it."""

from __future__ import annotations

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from mscv_viz.model.blocks import ConvReLU, ConvTransposeReLU, GroupNormAct


def _sequentials(model: nn.Module, what: str) -> list[nn.Sequential]:
    """Every nn.Sequential in `model` (the rewrites work on neighbours inside one); eval mode only."""
    if model.training:
        raise ValueError(f"{what} needs a model in eval mode")
    return [m for m in model.modules() if isinstance(m, nn.Sequential)]


def fold_batchnorm(model: nn.Module) -> int:
    """Fold every (Conv2d | ConvTranspose2d, BatchNorm2d) pair inside an nn.Sequential, in place.

    The BatchNorm becomes an Identity and the convolution gains the folded scale and bias, which
    computes the same function in eval mode with one pass fewer over memory. Returns the number of
    pairs folded. Only for inference: the model must be in eval mode.
    """
    folded = 0
    for module in _sequentials(model, "fold_batchnorm"):
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(bn, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(conv, bn, transpose=isinstance(conv, nn.ConvTranspose2d))
                module[i + 1] = nn.Identity()
                folded += 1
    return folded


def fuse_group_norm_act(model: nn.Module) -> int:
    """Replace every GroupNorm inside an nn.Sequential by a `GroupNormAct` sharing its parameters,
    in place; a ReLU right after it is absorbed (becomes an Identity). Returns the number replaced.

    Same function, one pass fewer per ReLU where the native kernel runs (ops.native), and the
    ResBlocks' GroupNorm + skip + ReLU become one pass. For inference only (eval mode).
    """
    fused = 0
    for module in _sequentials(model, "fuse_group_norm_act"):
        for i, norm in enumerate(module):
            if type(norm) is not nn.GroupNorm:
                continue
            relu = i + 1 < len(module) and isinstance(module[i + 1], nn.ReLU)
            new = GroupNormAct(norm.num_groups, norm.num_channels, norm.eps, norm.affine, relu=relu)
            new.weight, new.bias = norm.weight, norm.bias
            module[i] = new
            if relu:
                module[i + 1] = nn.Identity()
            fused += 1
    return fused


def fuse_conv_relu(model: nn.Module) -> int:
    """Replace every Conv2d / ConvTranspose2d followed (past Identities only) by a ReLU inside an
    nn.Sequential with a ConvReLU / ConvTransposeReLU sharing its parameters, in place; the ReLU
    becomes an Identity. Returns the number replaced.

    After fold_batchnorm a BatchNorm model's ConvNormAct is [conv, Identity, ReLU]: this makes it
    one oneDNN call (the shipped BatchNorm weights on the KITTI pair: 213 -> 160 ms in one A/B
    run; every stage bit-identical). GroupNorm models keep their ReLU in GroupNormAct. For
    inference only (eval mode)."""
    fused = 0
    for module in _sequentials(model, "fuse_conv_relu"):
        for i, conv in enumerate(module):
            j = next((k for k in range(i + 1, len(module)) if not isinstance(module[k], nn.Identity)), None)
            if j is None or not isinstance(module[j], nn.ReLU):
                continue
            if type(conv) is nn.Conv2d:
                new = ConvReLU(
                    conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                    conv.dilation, conv.groups, conv.bias is not None, conv.padding_mode,
                )  # fmt: skip
            elif type(conv) is nn.ConvTranspose2d:
                new = ConvTransposeReLU(
                    conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                    conv.output_padding, conv.groups, conv.bias is not None, conv.dilation, conv.padding_mode,
                )  # fmt: skip
            else:
                continue
            new.weight, new.bias = conv.weight, conv.bias
            module[i], module[j] = new, nn.Identity()
            fused += 1
    return fused
