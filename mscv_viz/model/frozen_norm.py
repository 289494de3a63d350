"""GroupNorm frozen into BatchNorm: the same weights with fixed normalisation statistics.

GroupNorm normalises each image by its own group moments, which costs a statistics pass and a
normalising pass over every activation at inference; BatchNorm's fixed statistics fold into the
convolution before it, and its ReLU then runs inside that convolution (accel.fusion). Freezing
sets each BatchNorm channel's running mean and variance to its GroupNorm group's per-image mean
and (biased) variance averaged over calibration pairs, so the BatchNorm network equals the
GroupNorm one on an image whose group moments are those averages, and approximates it elsewhere.

A different model, not a rounding of the same one: measured on the real validation pairs
its disparities were 0.23-1.37 px (mean 0.72) from the GroupNorm model's, mostly where the
left-right verdicts flip (median under 0.004 px where both keep a pixel), and its scores within
half a point, better on some pairs and worse on others (docs/log/weights-record.md; the probe
scripts that measured it are retired, scripts/README.md says where they are). No shipped weights
are made this way now.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

import torch
from torch import nn

from mscv_viz.model.mscvnet import MSCVNet


def freeze_group_norm(model: MSCVNet, pairs: Iterable[tuple[torch.Tensor, torch.Tensor]]) -> MSCVNet:
    """A norm="batch" copy of the GroupNorm `model` (its weights; BatchNorm's affine parameters =
    GroupNorm's), the running statistics calibrated on `pairs` of (1, 3, H, W) RGB in [0, 1]."""
    if model.config.norm != "group":
        raise ValueError(f"freeze_group_norm needs a GroupNorm model, got norm={model.config.norm!r}")
    frozen = MSCVNet(replace(model.config, norm="batch"), model.normalisation)
    frozen.load_state_dict(model.state_dict(), strict=False)  # adds only the running statistics
    norms = {name: m for name, m in model.named_modules() if isinstance(m, nn.GroupNorm)}
    moments: dict[str, list[torch.Tensor]] = {name: [] for name in norms}

    def record(name: str):
        def hook(module: nn.GroupNorm, inputs, _output) -> None:
            x = inputs[0].float().reshape(inputs[0].shape[0], module.num_groups, -1)
            moments[name].append(torch.stack([x.mean(-1), x.var(-1, unbiased=False)], dim=-1))  # (N, G, 2)

        return hook

    handles = [m.register_forward_hook(record(name)) for name, m in norms.items()]
    was_training = model.training
    try:
        model.eval()
        count = 0
        with torch.no_grad():
            for left, right in pairs:
                model(left, right)
                count += 1
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    if count == 0:
        raise ValueError("freeze_group_norm needs at least one calibration pair")
    modules = dict(frozen.named_modules())
    for name, norm in norms.items():
        mean, var = torch.cat(moments[name]).mean(dim=0).unbind(-1)  # (G,) each
        per_group = norm.num_channels // norm.num_groups
        bn = modules[name]
        bn.running_mean.copy_(mean.repeat_interleave(per_group))
        bn.running_var.copy_(var.repeat_interleave(per_group))
        bn.eps = norm.eps
    return frozen.eval()
