"""The traditional volume (paper III-A-1, figure 1 top left): census and AD-U / AD-V cost
volumes at 1/2, normalised by fixed constants (`Normalisation`), stacked to 288 channels and
reduced to the 32-channel ADCensus volume with the left image (TraditionalVolume)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from mscv_viz.model.blocks import ConvNormAct
from mscv_viz.ops.absdiff import ad_cost_volume
from mscv_viz.ops.census import census_cost_volume


@dataclass(frozen=True)
class Normalisation:
    """Fixed input and cost-volume normalisation, stored with the weights.

    Cost defaults are Fast DS-CS's published constants for inputs in [0, 1] (docs/design.md).
    """

    image_mean: float = 0.45
    image_std: float = 0.225
    census_mean: float = 11.08
    census_std: float = 1 / 0.195
    u_mean: float = 0.0218
    u_std: float = 1 / 35.9
    v_mean: float = 0.0268
    v_std: float = 1 / 26.8

    def to_dict(self) -> dict:
        return asdict(self)


class TraditionalVolume(nn.Module):
    """Census + AD-U + AD-V volumes at 1/2 -> 3 D channels -> 1x1 convs through `hidden` (144, 72,
    36) to `out` (32) -> + left image -> three 3x3 convs at `out`."""

    def __init__(
        self, num_disp: int, norm: str, exportable: bool, hidden: tuple[int, ...] = (144, 72, 36), out: int = 32
    ):
        super().__init__()
        self.num_disp, self.exportable = num_disp, exportable
        widths = [3 * num_disp, *hidden, out]
        self.reduce = nn.Sequential(*[ConvNormAct(a, b, 1, 1, norm) for a, b in zip(widths[:-1], widths[1:])])
        self.harvest = nn.Sequential(
            ConvNormAct(out + 3, out, 3, 1, norm), ConvNormAct(out, out, 3, 1, norm), ConvNormAct(out, out, 3, 1, norm)
        )

    def volumes(
        self, yuv_l: torch.Tensor, yuv_r: torch.Tensor, extent: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(census, ad_u, ad_v), each (B, D, H, W) fp32, of the (B, 3, H, W) fp32 YUV pair (the
        padded 1/2-resolution views), computed on the un-padded extent (h2, w2) and then
        replicate-padded to the network size, so their borders follow the census border rule."""
        h, w = extent
        yl, yr = yuv_l[..., :h, :w], yuv_r[..., :h, :w]
        census = census_cost_volume(yl[:, :1], yr[:, :1], self.num_disp, self.exportable)
        ad_u = ad_cost_volume(yl[:, 1:2], yr[:, 1:2], self.num_disp)
        ad_v = ad_cost_volume(yl[:, 2:3], yr[:, 2:3], self.num_disp)
        pad = (0, yuv_l.shape[-1] - w, 0, yuv_l.shape[-2] - h)
        return tuple(F.pad(v, pad, mode="replicate") for v in (census, ad_u, ad_v))

    def forward(self, census, ad_u, ad_v, left_s2_normalised, n: Normalisation) -> torch.Tensor:
        reduced = self.reduce(self.stack_normalised(census, ad_u, ad_v, n))
        return self.harvest(torch.cat([reduced, left_s2_normalised.to(reduced.dtype)], dim=1))

    @staticmethod
    def stack_normalised(census, ad_u, ad_v, n: Normalisation) -> torch.Tensor:
        """(B, 3D, H, W): channel 3 d + k interleaves census, U, V per disparity as the paper's C(x, y)."""
        stacked = torch.stack(
            ((census - n.census_mean) / n.census_std, (ad_u - n.u_mean) / n.u_std, (ad_v - n.v_mean) / n.v_std),
            dim=2,
        )  # (B, D, 3, H, W)
        return stacked.flatten(1, 2)
