"""Convolution building blocks shared by the U-Net, the guidance encoder and the hourglasses."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.ops import native
from mscv_viz.ops.hardware import onednn_fused_conv_supported


def norm_layer(kind: str, channels: int) -> nn.Module:
    """BatchNorm (the paper), GroupNorm (8 channels a group: batch-size independent) or nothing."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(max(1, channels // 8), channels)
    return nn.Identity()


class GroupNormAct(nn.GroupNorm):
    """GroupNorm, optionally + a residual, optionally then ReLU, as one fused pass at inference.

    `model.fusion.fuse_group_norm_act` swaps it in for a GroupNorm (and the ReLU after it) when
    a model is prepared for inference; parameters and state-dict keys are the GroupNorm's. Where
    the native kernel applies (ops.native.group_norm_act: CPU, channels-last, no autograd) the
    input is normalised in place, else it is F.group_norm (+ residual) (+ ReLU).
    """

    def __init__(self, num_groups: int, num_channels: int, eps: float = 1e-5, affine: bool = True, relu: bool = True):
        super().__init__(num_groups, num_channels, eps, affine)
        self.relu = relu

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None, relu: bool | None = None) -> torch.Tensor:
        relu = self.relu if relu is None else relu
        return native.group_norm_act(x, self.num_groups, self.weight, self.bias, self.eps, relu, residual)


def _onednn_inference(x: torch.Tensor) -> bool:
    """Whether a ReLU may run inside oneDNN's convolution: CPU inference outside graph capture,
    where this CPU's oneDNN has the fused operator for the compute dtype (its bf16 kernels need
    AVX-512 BW/VL/DQ or AVX-NE-CONVERT: an AVX2-only CPU takes the plain path under bf16)."""
    if torch.is_grad_enabled() or torch.jit.is_tracing() or torch.compiler.is_compiling():
        return False
    if x.device.type != "cpu":
        return False
    dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
    return onednn_fused_conv_supported(dtype)


def _in_compute_dtype(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> tuple:
    """x, weight, bias in the dtype autocast would run their convolution in (the custom oneDNN ops
    are not autocast-aware)."""
    dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
    return x.to(dtype), weight.to(dtype), None if bias is None else bias.to(dtype)


class ConvReLU(nn.Conv2d):
    """relu(conv(x)), the ReLU as a post-op inside oneDNN's convolution at CPU inference: one pass
    over the output instead of two. `model.fusion.fuse_conv_relu` swaps it in where a convolution
    is followed by a ReLU with nothing between (BatchNorm folded away, or no norm); parameters and
    state-dict keys are the Conv2d's. Elsewhere relu(conv2d(x))."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.with_weights(x, self.weight, self.bias)

    def with_weights(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        """relu(conv2d(x, weight, bias)) with this layer's geometry: for callers that fold more
        into the weights (TraditionalVolume's input normalisation)."""
        if not _onednn_inference(x) or self.padding_mode != "zeros" or isinstance(self.padding, str):
            return torch.relu(F.conv2d(x, weight, bias, self.stride, self.padding, self.dilation, self.groups))
        return torch.ops.mkldnn._convolution_pointwise(
            *_in_compute_dtype(x, weight, bias), list(self.padding), list(self.stride), list(self.dilation),
            self.groups, "relu", [None], "",
        )  # fmt: skip


class ConvTransposeReLU(nn.ConvTranspose2d):
    """ConvReLU's twin for the transposed convolution of the up-sampling blocks."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not _onednn_inference(x) or self.padding_mode != "zeros":
            return torch.relu(super().forward(x))
        return torch.ops.mkldnn._convolution_transpose_pointwise(
            *_in_compute_dtype(x, self.weight, self.bias), list(self.padding), list(self.output_padding),
            list(self.stride), list(self.dilation), self.groups, "relu", [None], "",
        )  # fmt: skip


class ConvNormAct(nn.Sequential):
    """Conv2d -> norm -> ReLU (the paper: BatchNorm and ReLU after each conv)."""

    def __init__(
        self, cin: int, cout: int, kernel: int = 3, stride: int = 1, norm: str = "batch", act: bool = True
    ):
        pad = (kernel - 1) // 2 if kernel % 2 else 0
        layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel, stride, pad, bias=norm == "none")]
        layers.append(norm_layer(norm, cout))
        if act:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class UpConvNormAct(nn.Sequential):
    """2x2 transposed conv with stride 2 (doubles H and W) -> norm -> ReLU."""

    def __init__(self, cin: int, cout: int, norm: str = "batch"):
        super().__init__(
            nn.ConvTranspose2d(cin, cout, 2, 2, bias=norm == "none"),
            norm_layer(norm, cout),
            nn.ReLU(inplace=True),
        )


class ResBlock(nn.Module):
    """ResNet basic block; stride 2 halves the resolution (1x1 strided projection on the skip)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, norm: str = "batch"):
        super().__init__()
        self.conv1 = ConvNormAct(cin, cout, 3, stride, norm)
        self.conv2 = ConvNormAct(cout, cout, 3, 1, norm, act=False)
        self.skip = (
            ConvNormAct(cin, cout, 1, stride, norm, act=False)
            if (stride != 1 or cin != cout)
            else nn.Identity()
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        norm = self.conv2[1]
        if isinstance(norm, GroupNormAct):  # inference: GroupNorm + skip + ReLU in one pass
            return norm(self.conv2[0](self.conv1(x)), residual=self.skip(x), relu=True)
        return self.act(self.conv2(self.conv1(x)) + self.skip(x))


class UNetUp(nn.Module):
    """U-Net up-sampling block: 2x2 deconv stride 2, concatenate the skip, 1x1 conv halving, 3x3 conv."""

    def __init__(self, cin: int, cout: int, norm: str = "batch"):
        super().__init__()
        self.up = UpConvNormAct(cin, cout, norm)
        self.reduce = ConvNormAct(2 * cout, cout, 1, 1, norm)
        self.conv = ConvNormAct(cout, cout, 3, 1, norm)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(self.reduce(native.cat_channels([self.up(x), skip])))


class FuseBlock(nn.Module):
    """Hourglass decoder block: optional 2x up-sampling, then fuse the encoder skip and the guidance.

    Concatenates [x (up-sampled), skip?, guidance?] -> 1x1 conv to `cout` -> 3x3 conv.
    """

    def __init__(self, cin: int, cout: int, skip_c: int, guide_c: int, upsample: bool, norm: str = "batch"):
        super().__init__()
        self.up = UpConvNormAct(cin, cout, norm) if upsample else None
        c = (cout if upsample else cin) + skip_c + guide_c
        self.reduce = ConvNormAct(c, cout, 1, 1, norm)
        self.conv = ConvNormAct(cout, cout, 3, 1, norm)

    def forward(
        self, x: torch.Tensor, skip: torch.Tensor | None, guidance: torch.Tensor | None
    ) -> torch.Tensor:
        if self.up is not None:
            x = self.up(x)
        parts = [x] + [t for t in (skip, guidance) if t is not None]
        return self.conv(self.reduce(native.cat_channels(parts)))
