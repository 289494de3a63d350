"""model.slim: a narrower preset started from a trained network's weights (scripts/slim_init.py)."""

from __future__ import annotations

import torch

from mscv_viz.config import PRESETS
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.slim import channel_graph, kept_channels, slim_state


def test_lite_fast_starts_as_the_lite_with_its_weightiest_hidden_channels():
    torch.manual_seed(0)
    lite, fast = MSCVNet(PRESETS["mscvnet-lite"]), MSCVNet(PRESETS["mscvnet-lite-fast"])
    source = lite.state_dict()
    with torch.no_grad():  # make three hidden channels clearly the weightiest
        source["traditional.reduce.1.0.weight"][:, [5, 40, 63]] *= 100
    state, fresh = slim_state(source, fast)
    assert fresh == []
    idx = kept_channels(source, "traditional.reduce.0", [source["traditional.reduce.1.0.weight"]], 32)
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


def test_lite_thin_keeps_matching_channels_through_every_concatenation():
    torch.manual_seed(0)
    slim, thin = MSCVNet(PRESETS["mscvnet-lite-slim"]), MSCVNet(PRESETS["mscvnet-lite-thin"])
    source = slim.state_dict()
    with torch.no_grad():  # the correlation's projection: make channels 1 and 9 the weightiest
        source["corr_s2_proj.1.weight"][[1, 9]] = 50.0
        source["lift.1.weight"][[2, 3]] = 50.0  # and the lift's 2 and 3 (a transposed convolution)
    state, fresh = slim_state(source, thin)
    assert fresh == []
    thin.load_state_dict(state)
    proj = kept_channels(source, "corr_s2_proj", [source["hourglass2.stem.0.weight"][:, 16:]], 8)
    lift = kept_channels(source, "lift", [source["hourglass2.stem.0.weight"][:, :16]], 8)
    assert {1, 9} <= set(proj.tolist()) and {2, 3} <= set(lift.tolist())
    assert torch.equal(state["corr_s2_proj.0.weight"], source["corr_s2_proj.0.weight"][proj])
    assert torch.equal(state["lift.0.weight"], source["lift.0.weight"][:, lift])
    # hourglass 2's stem reads [lift, projection]: its input columns follow both selections
    rows = kept_channels(
        source,
        "hourglass2.stem",
        [source[w][:, :16] for w in ("hourglass2.down.0.conv1.0.weight", "hourglass2.down.0.skip.0.weight")]
        + [source["hourglass2.fuse.3.reduce.0.weight"][:, 16:32]],
        8,
    )
    columns = torch.cat([lift, 16 + proj])
    assert torch.equal(state["hourglass2.stem.0.weight"], source["hourglass2.stem.0.weight"][rows][:, columns])
    # the last fusion reads [up-sampled, skip, guidance]: 8 + 8 + 8 of the source's 16 + 16 + 16
    assert state["hourglass2.fuse.3.reduce.0.weight"].shape == (8, 24, 1, 1)
    untouched = [k for k in source if k.startswith(("features.", "hourglass1.", "guidance.blocks.1"))]
    assert untouched and all(torch.equal(state[k], source[k]) for k in untouched)


def test_channel_graph_names_only_layers_the_networks_have():
    for name in ("mscvnet", "mscvnet-fast", "mscvnet-lite", "mscvnet-lite-thin", "mscvnet-lite-lean"):
        model = MSCVNet(PRESETS[name])
        names = set(model.state_dict())
        producers, consumers = channel_graph(model.config)
        assert all(f"{p}.0.weight" in names and f"{p}.1.weight" in names for p in producers)
        assert all(w in names for w in consumers)
        state = model.state_dict()
        for weight, segments in consumers.items():
            widths = [s if isinstance(s, int) else state[f"{s}.0.weight"].shape[producers[s]] for s in segments]
            assert state[weight].shape[1] == sum(widths), weight


def test_lite_lean_keeps_the_unets_weightiest_features_without_weighted_readers():
    torch.manual_seed(0)
    thin, lean = MSCVNet(PRESETS["mscvnet-lite-thin"]), MSCVNet(PRESETS["mscvnet-lite-lean"])
    source = thin.state_dict()
    with torch.no_grad():  # the features the correlation reads: no weights, so the norm decides
        source["features.up2.conv.1.weight"][[0, 7, 15]] = 50.0
    state, fresh = slim_state(source, lean)
    assert fresh == []
    lean.load_state_dict(state)
    idx = kept_channels(source, "features.up2.conv", [], 8)
    assert {0, 7, 15} <= set(idx.tolist())
    assert torch.equal(state["features.up2.conv.1.weight"], source["features.up2.conv.1.weight"][idx])
    assert state["features.up2.reduce.0.weight"].shape == (8, 16, 1, 1)  # [up-sampled, skip]: 8 + 8
    assert torch.equal(state["features.stem.0.weight"], source["features.stem.0.weight"])  # full resolution: kept
