"""model.slim: a narrower preset started from a trained network's weights (scripts/slim_init.py)."""

from __future__ import annotations

import torch

from mscv_viz.config import PRESETS
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.slim import hidden_channels, slim_state


def test_lite_fast_starts_as_the_lite_with_its_weightiest_hidden_channels():
    torch.manual_seed(0)
    lite, fast = MSCVNet(PRESETS["mscvnet-lite"]), MSCVNet(PRESETS["mscvnet-lite-fast"])
    source = lite.state_dict()
    with torch.no_grad():  # make three hidden channels clearly the weightiest
        source["traditional.reduce.1.0.weight"][:, [5, 40, 63]] *= 100
    state, fresh = slim_state(source, fast)
    assert fresh == []
    idx = hidden_channels(source, 0, 32)
    assert idx.tolist() == sorted(idx.tolist()) and {5, 40, 63} <= set(idx.tolist())
    assert torch.equal(state["traditional.reduce.0.0.weight"], source["traditional.reduce.0.0.weight"][idx])
    assert torch.equal(state["traditional.reduce.0.1.bias"], source["traditional.reduce.0.1.bias"][idx])
    assert torch.equal(state["traditional.reduce.1.0.weight"], source["traditional.reduce.1.0.weight"][:, idx])
    shared = [k for k in source if not k.startswith("traditional.reduce.")]
    assert shared and all(torch.equal(state[k], source[k]) for k in shared)
    fast.load_state_dict(state)
    assert fast.head.radii == (2,) and fast.head.fixed_gains == (1.0, 32.0)


def test_tensors_without_a_partner_keep_their_fresh_values():
    full, lite = MSCVNet(PRESETS["mscvnet"]), MSCVNet(PRESETS["mscvnet-lite"])
    state, fresh = slim_state(full.state_dict(), lite)
    assert "traditional.harvest.0.0.weight" in fresh  # other widths: not copied
    assert torch.equal(state["traditional.harvest.0.0.weight"], lite.state_dict()["traditional.harvest.0.0.weight"])


def test_lite_slim_keeps_the_lites_head_and_every_other_tensor():
    lite, slim = MSCVNet(PRESETS["mscvnet-lite"]), MSCVNet(PRESETS["mscvnet-lite-slim"])
    source = lite.state_dict()
    state, fresh = slim_state(source, slim)
    assert fresh == [] and slim.head.radii == lite.head.radii == (1, 2, 4)
    assert state["traditional.reduce.0.0.weight"].shape == (32, 288, 1, 1)
    assert all(torch.equal(state[k], source[k]) for k in source if not k.startswith("traditional.reduce."))
