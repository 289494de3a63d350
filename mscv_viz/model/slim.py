"""A narrower network started from a trained one's weights (`scripts/slim_init.py`): every tensor
the two share by name and shape is copied; a narrower hidden 1x1 convolution of the traditional
network keeps the source's channels that the next layer weighs most."""

from __future__ import annotations

import torch

from mscv_viz.model.mscvnet import MSCVNet


def hidden_channels(state: dict[str, torch.Tensor], layer: int, keep: int) -> torch.Tensor:
    """Indices (sorted) of the `keep` output channels of `traditional.reduce.{layer}` that the next
    1x1 convolution weighs most: (|scale| + |shift|) of its norm times the next weights' norm."""
    a = f"traditional.reduce.{layer}"
    nxt = state[f"traditional.reduce.{layer + 1}.0.weight"].float().flatten(1)  # (out, hidden)
    gain = state[f"{a}.1.weight"].float().abs() + state[f"{a}.1.bias"].float().abs()
    importance = gain * nxt.norm(dim=0)
    return importance.topk(keep).indices.sort().values


def slim_state(source: dict[str, torch.Tensor], target: MSCVNet) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The target's state dict filled from `source`, and the names left at their fresh values."""
    state = dict(target.state_dict())
    fresh = []
    src = {k: v.float() if v.is_floating_point() else v for k, v in source.items()}
    layers = len(target.config.traditional_widths)
    for layer in range(layers):
        a, b = f"traditional.reduce.{layer}", f"traditional.reduce.{layer + 1}"
        keep = state[f"{a}.0.weight"].shape[0]
        if f"{a}.0.weight" not in src or src[f"{a}.0.weight"].shape[0] == keep:
            continue
        if src[f"{a}.0.weight"].shape[1] != state[f"{a}.0.weight"].shape[1]:
            continue  # a different input (disparity range): left to the generic copy, which skips it
        idx = hidden_channels(src, layer, keep)
        src[f"{a}.0.weight"] = src[f"{a}.0.weight"][idx]
        src[f"{a}.1.weight"], src[f"{a}.1.bias"] = src[f"{a}.1.weight"][idx], src[f"{a}.1.bias"][idx]
        src[f"{b}.0.weight"] = src[f"{b}.0.weight"][:, idx]
    for name, value in state.items():
        if name in src and src[name].shape == value.shape:
            state[name] = src[name].to(value.dtype)
        else:
            fresh.append(name)
    return state, fresh
