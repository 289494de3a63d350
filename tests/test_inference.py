"""The shipped weights, their aliases and the default (fast) path against the exact fp32 path."""

from pathlib import Path

import numpy as np
import pytest
import torch

from mscv_viz.bench import load_bench_pair
from mscv_viz.hardware import bf16_supported
from mscv_viz.inference import (
    FULL,
    FULL_WEIGHTS,
    GROUP_NORM,
    GROUP_NORM_WEIGHTS,
    LITE_THIN_WEIGHTS,
    UNTRAINED,
    disparity_to_numpy,
    load_model,
    run_model,
    weights_path,
)


def test_full_weights_are_the_pooled_context_preset_and_the_alias_loads_group_norm():
    from mscv_viz.config import PRESETS

    shipped, group_norm = load_model(FULL), load_model(GROUP_NORM)
    assert shipped.config == PRESETS["mscvnet-fast-context"] and group_norm.config.norm == "group"
    assert group_norm.config.hourglass_context == 0
    assert tuple(shipped.provenance["train_config"]["procedural"]["object_radius"]) == (0.04, 1.35)


def test_weights_names_resolve_to_their_files():
    assert weights_path(FULL) == FULL_WEIGHTS and FULL_WEIGHTS.is_file()
    assert weights_path(GROUP_NORM) == GROUP_NORM_WEIGHTS and GROUP_NORM_WEIGHTS.is_file()
    assert weights_path(UNTRAINED) == UNTRAINED
    assert weights_path("runs/x/best.pt") == Path("runs/x/best.pt")


@pytest.mark.skipif(not bf16_supported(), reason="the default is fp32 on CPUs without fast bf16")
@pytest.mark.parametrize("weights", [None, FULL, GROUP_NORM])
def test_default_path_stays_within_a_tenth_of_a_pixel_of_fp32(weights):
    # The bound on the real KITTI pair at full size; measured 0.0076 (network) / 0.018 px
    # (after the fill) for the full network's earlier weights, 0.0078 / 0.020 px for the GroupNorm
    # ones. None: the lighter network, the default on a CPU.
    left, right = load_bench_pair()
    model = load_model(weights)
    fast, exact = (run_model(model, left, right, precision=p) for p in ("auto", "fp32"))
    assert fast.disparity.dtype == torch.float32
    raw = (fast.disparity - exact.disparity).abs().mean().item()
    filled = np.abs(disparity_to_numpy(fast) - disparity_to_numpy(exact)).mean()
    assert 0 < raw < 0.1 and filled < 0.1, (raw, filled)  # > 0: the default really is the bf16 path


def test_the_default_is_the_thin_light_network_on_a_cpu_and_the_full_one_elsewhere():
    from mscv_viz.config import PRESETS
    from mscv_viz.inference import default_weights

    assert weights_path(None) == weights_path(None, "cpu") == default_weights() == LITE_THIN_WEIGHTS
    assert weights_path(None, "cuda") == default_weights(torch.device("cuda:0")) == FULL_WEIGHTS
    model = load_model()
    assert model.config == PRESETS["mscvnet-lite-thin"] and model.provenance["weights"] == str(LITE_THIN_WEIGHTS)


def test_named_weights_resolve_to_shipped_files():
    from mscv_viz.config import PRESETS
    from mscv_viz.inference import NAMED_WEIGHTS, weights_path

    for name, path in NAMED_WEIGHTS.items():
        assert weights_path(name) == path and path.is_file()
    model = load_model("mscvnet-real")
    assert model.config.norm == "group" and "real pairs" in model.provenance.get("data", "")
    lite = load_model("mscvnet-lite")
    assert lite.config == PRESETS["mscvnet-lite"]  # trained as the preset, shipped with its read-out
    assert load_model("mscvnet-lite-slim").config == PRESETS["mscvnet-lite-slim"]
    assert load_model("mscvnet-lite-thin").config == PRESETS["mscvnet-lite-thin"]
