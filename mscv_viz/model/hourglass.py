"""The cascaded hourglasses (paper III-B, figure 1): an encoder of strided ResNet blocks and a
decoder that fuses guidance and skips at each scale (Hourglass); `PooledContext` is the
project's pooled-context block at the 1/16 bottleneck (beyond the paper, docs/design.md)."""

from __future__ import annotations

import torch
from torch import nn

from mscv_viz.model.blocks import ConvNormAct, FuseBlock, ResBlock
from mscv_viz.ops.aggregate import box_filter


class PooledContext(nn.Module):
    """Beyond the paper (config.hourglass_context): x + proj(mean of x over a `window` x `window`
    box), the mean over the pixels inside the map only. Gives the 1/16 bottleneck a reach of
    `window` cells where its 3x3 convolutions see a few; `proj`'s last layer starts at zero, so
    the block starts as the identity (`mscv train --init-from` a checkpoint without it starts as
    that network exactly). No norm in `proj`: on a map narrower than the window the means are
    one constant, which a GroupNorm would zero (and with it every gradient of the block)."""

    def __init__(self, channels: int, window: int):
        super().__init__()
        self.window = window
        self.proj = nn.Sequential(ConvNormAct(channels, channels, 1, 1, "none"), nn.Conv2d(channels, channels, 1))
        nn.init.zeros_(self.proj[1].weight)
        nn.init.zeros_(self.proj[1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # the window means as two banded products (ops.aggregate), several times faster on a CPU
        # than avg_pool2d(count_include_pad=False), the same function
        return x + self.proj(box_filter(x, self.window // 2))


class Hourglass(nn.Module):
    """Strided ResNet encoder from `levels[0]` down to 1/16, decoder fusing skips and guidance.

    levels: indices into (1/2, 1/4, 1/8, 1/16) this hourglass spans, e.g. (1, 2, 3) for 1/4..1/16.
    context: > 0 adds PooledContext over that window at the bottleneck (not in the paper).
    """

    def __init__(
        self,
        cin: int,
        widths: tuple[int, ...],
        guide_widths: tuple[int, ...] | None,
        levels,
        norm: str,
        context: int = 0,
    ):
        super().__init__()
        self.levels = tuple(levels)
        w = [widths[i] for i in self.levels]
        g = [guide_widths[i] if guide_widths else 0 for i in self.levels]
        self.stem = ConvNormAct(cin, w[0], 3, 1, norm)
        self.down = nn.ModuleList(ResBlock(a, b, 2, norm) for a, b in zip(w[:-1], w[1:]))
        # Decoder, deepest first: fuse at the bottom (no up-sampling), then up-sample and fuse.
        self.fuse = nn.ModuleList([FuseBlock(w[-1], w[-1], 0, g[-1], upsample=False, norm=norm)])
        for i in range(len(w) - 2, -1, -1):
            self.fuse.append(FuseBlock(w[i + 1], w[i], w[i], g[i], upsample=True, norm=norm))
        self.context = PooledContext(w[-1], context) if context else None

    def forward(self, x: torch.Tensor, guidance: list[torch.Tensor] | None) -> torch.Tensor:
        skips = [self.stem(x)]
        for block in self.down:
            skips.append(block(skips[-1]))
        guides = [guidance[i] for i in self.levels] if guidance else [None] * len(self.levels)
        y = self.fuse[0](skips[-1], None, guides[-1])
        if self.context is not None:
            y = self.context(y)
        for k, block in enumerate(self.fuse[1:]):
            i = len(self.levels) - 2 - k
            y = block(y, skips[i], guides[i])
        return y
