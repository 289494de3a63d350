"""What MSCVNet does to a pair before its first stage: replicate padding to a multiple of 16,
normalisation for the U-Net, and the 2 x 2 means (RGB, YUV) the traditional volume reads."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from mscv_viz.model.traditional import Normalisation
from mscv_viz.ops.color import rgb_to_yuv
from mscv_viz.ops.pooling import mean_pool2x2

PAD_MULTIPLE = 16
MIN_INPUT_SIZE = 16  # pixels, height and width: the smallest image the network accepts


class PreparedPair(NamedTuple):
    """The network's prepared pair (MSCVNet._prepare_inputs); Hp x Wp the padded size."""

    both_normalised: torch.Tensor  # (2B, 3, Hp, Wp): left views, then right, (x - mean) / std
    left_s2: torch.Tensor  # (B, 3, Hp/2, Wp/2) RGB in [0, 1], 2 x 2 means of the padded image
    right_s2: torch.Tensor
    yuv_left_s2: torch.Tensor  # (B, 3, Hp/2, Wp/2) fp32 YUV of left_s2
    yuv_right_s2: torch.Tensor
    left_s2_normalised: torch.Tensor  # (B, 3, Hp/2, Wp/2) (left_s2 - mean) / std


def padded_size(H: int, W: int) -> tuple[int, int]:
    """(Hp, Wp): H and W rounded up to a multiple of PAD_MULTIPLE."""
    return tuple((x + PAD_MULTIPLE - 1) // PAD_MULTIPLE * PAD_MULTIPLE for x in (H, W))


def prepare_pair(left: torch.Tensor, right: torch.Tensor, n: Normalisation) -> PreparedPair:
    """The pair replicate-padded to a multiple of PAD_MULTIPLE, normalised for the U-Net, and
    its 2 x 2 means (RGB, YUV, normalised left) for the traditional volume."""
    H, W = left.shape[-2:]
    # Non-negative integer arithmetic (ONNX integer division truncates) and unconditional pads
    # keep the exported graph valid for any size.
    Hp, Wp = padded_size(H, W)
    pad = (0, Wp - W, 0, Hp - H)
    left_p, right_p = F.pad(left, pad, mode="replicate"), F.pad(right, pad, mode="replicate")
    left_s2, right_s2 = mean_pool2x2(left_p), mean_pool2x2(right_p)
    return PreparedPair(
        both_normalised=(torch.cat([left_p, right_p], dim=0) - n.image_mean) / n.image_std,
        left_s2=left_s2,
        right_s2=right_s2,
        yuv_left_s2=rgb_to_yuv(left_s2.float()),
        yuv_right_s2=rgb_to_yuv(right_s2.float()),
        left_s2_normalised=(left_s2 - n.image_mean) / n.image_std,
    )
