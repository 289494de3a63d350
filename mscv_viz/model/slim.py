"""A narrower network started from a trained one's weights (`scripts/slim_init.py`): every tensor
the two share by name and shape is copied; a layer whose output is narrower keeps the source's
channels that the layers reading it weigh most, and those layers keep the matching input columns.

Which layers read which (`channel_graph`) covers the 1/2-resolution part of the network: the
traditional network (the 1x1 convolutions after the census / AD stack, the three 3x3 ones
after them), the U-Net's layers at 1/2, the correlation's projection, the lift of hourglass 1,
hourglass 2's first and last scale and the head. A narrower layer elsewhere starts fresh (listed
by slim_state)."""

from __future__ import annotations

import torch

from mscv_viz.config import MSCVConfig
from mscv_viz.model.mscvnet import MSCVNet

# A segment of a convolution's input: a producer's name (its channels) or a fixed width (the image)
Segment = str | int


def channel_graph(config: MSCVConfig) -> tuple[dict[str, bool], dict[str, tuple[Segment, ...]]]:
    """(producers, consumers) of the 1/2-resolution layers of a network with `config`.

    producers: the ConvNormAct / UpConvNormAct prefix ("{p}.0" the convolution, "{p}.1" its
    norm) -> whether its convolution is transposed (weights (in, out, kh, kw)).
    consumers: a convolution weight's name -> its input as the concatenation of segments.
    """
    reduce = [f"traditional.reduce.{i}" for i in range(len(config.traditional_widths) + 1)]
    harvest = [f"traditional.harvest.{i}" for i in range(3)]
    hg, up, unet = "hourglass2", "hourglass2.fuse.3", "features.up2"
    plain = (*reduce, *harvest, "corr_s2_proj", f"{hg}.stem", f"{up}.reduce", f"{up}.conv")
    # the U-Net at 1/2; its last layer's output, the features, is read by the correlation alone (no weights)
    plain += ("features.down2", "features.conv2", f"{unet}.reduce", f"{unet}.conv")
    producers = {name: False for name in plain} | {"lift": True, f"{up}.up": True, f"{unet}.up": True}
    consumers: dict[str, tuple[Segment, ...]] = {f"{b}.0.weight": (a,) for a, b in zip(reduce, reduce[1:])}
    consumers |= {
        f"{harvest[0]}.0.weight": (reduce[-1], 3),  # the reduced volume and the left image
        f"{harvest[1]}.0.weight": (harvest[0],),
        f"{harvest[2]}.0.weight": (harvest[1],),
        "guidance.blocks.0.0.0.weight": (harvest[2],),
        f"{hg}.stem.0.weight": ("lift", "corr_s2_proj"),
        f"{hg}.down.0.conv1.0.weight": (f"{hg}.stem",),
        f"{hg}.down.0.skip.0.weight": (f"{hg}.stem",),
        f"{up}.reduce.0.weight": (f"{up}.up", f"{hg}.stem", harvest[2]),  # up-sampled, skip, guidance
        f"{up}.conv.0.weight": (f"{up}.reduce",),
        "features.conv2.0.weight": ("features.down2",),
        "features.down4.0.weight": ("features.conv2",),
        f"{unet}.reduce.0.weight": (f"{unet}.up", "features.conv2"),  # up-sampled, skip
        f"{unet}.conv.0.weight": (f"{unet}.reduce",),
    }
    if config.head != "soft_argmin":
        heads = ["head.conv"]
    else:
        heads = ["head.correction", *(["head.scale"] if config.head_radii and config.head_gains != "fixed" else [])]
    consumers |= {f"{h}.weight": (f"{up}.conv",) for h in heads}
    return producers, consumers


def _width(state: dict[str, torch.Tensor], producer: str, transposed: bool) -> int | None:
    weight = state.get(f"{producer}.0.weight")
    return None if weight is None else weight.shape[1 if transposed else 0]


def _segment_widths(state, segments, producers) -> list[int | None]:
    return [s if isinstance(s, int) else _width(state, s, producers[s]) for s in segments]


def kept_channels(
    state: dict[str, torch.Tensor], producer: str, readers: list[torch.Tensor], keep: int
) -> torch.Tensor:
    """Indices (sorted) of the `keep` output channels of `producer` that matter most: (|scale| +
    |shift|) of its norm times the norm of the weights that read each channel (`readers`, each
    (out, channels) columns of a consumer; none: the norm alone, as for the U-Net's features,
    which the correlation reads without weights)."""
    gain = state[f"{producer}.1.weight"].float().abs() + state[f"{producer}.1.bias"].float().abs()
    if readers:
        gain = gain * torch.stack([r.float().flatten(2).norm(dim=(0, 2)) ** 2 for r in readers]).sum(0).sqrt()
    return gain.topk(keep).indices.sort().values


def slim_state(source: dict[str, torch.Tensor], target: MSCVNet) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The target's state dict filled from `source`, and the names left at their fresh values."""
    state = dict(target.state_dict())
    src = {k: v.float() if v.is_floating_point() else v for k, v in source.items()}
    producers, consumers = channel_graph(target.config)
    # A consumer is sliced only where the source reads the same segments (else its input differs)
    layout = {}
    for weight, segments in consumers.items():
        widths = _segment_widths(src, segments, producers)
        if weight in src and weight in state and None not in widths and src[weight].shape[1] == sum(widths):
            layout[weight] = widths
    kept = {}
    for producer, transposed in producers.items():
        have, want = _width(src, producer, transposed), _width(state, producer, transposed)
        if have is None or want is None or have == want:
            continue
        readers = []
        for weight, segments in consumers.items():
            if weight in layout and producer in segments:
                i = segments.index(producer)
                start = sum(layout[weight][:i])
                readers.append(src[weight][:, start : start + have])
        kept[producer] = kept_channels(src, producer, readers, want)
    for weight, widths in layout.items():
        columns, start = [], 0
        for segment, width in zip(consumers[weight], widths):
            idx = kept.get(segment) if isinstance(segment, str) else None
            columns.append(start + (idx if idx is not None else torch.arange(width)))
            start += width
        src[weight] = src[weight][:, torch.cat(columns)]
    for producer, idx in kept.items():
        src[f"{producer}.0.weight"] = src[f"{producer}.0.weight"].index_select(1 if producers[producer] else 0, idx)
        for name in (f"{producer}.0.bias", f"{producer}.1.weight", f"{producer}.1.bias"):
            if name in src:
                src[name] = src[name][idx]
    fresh = []
    for name, value in state.items():
        if name in src and src[name].shape == value.shape:
            state[name] = src[name].to(value.dtype)
        else:
            fresh.append(name)
    return state, fresh
