"""accelerate(model) computes what the plain model computes: every twin, and the whole network."""

import copy

import pytest
import torch

from mscv_viz.accel import accelerate, network
from mscv_viz.config import PRESETS
from mscv_viz.model.mscvnet import MSCVNet

from ..model.test_mscvnet import small


def _trained_statistics(model: MSCVNet) -> MSCVNet:
    """Non-trivial BatchNorm running statistics, so that folding them is tested."""
    model.train()
    with torch.no_grad():
        for _ in range(2):
            model(torch.rand(2, 3, 48, 96), torch.rand(2, 3, 48, 96))
    return model.eval()


def test_the_traditional_twin_reads_the_planar_buffer_with_the_normalisation_folded():
    torch.manual_seed(5)
    model = MSCVNet(small("mscvnet-fast")).eval()
    t, n, D = model.traditional, model.normalisation, model.config.num_disp_s2
    census = torch.randint(0, 25, (2, D, 12, 20)).float()
    ad_u, ad_v = torch.rand(2, D, 12, 20) * 0.1, torch.rand(2, D, 12, 20) * 0.1
    image = torch.randn(2, 3, 12, 20)
    channels = t.stack_normalised(census, ad_u, ad_v, n)
    torch.testing.assert_close(channels[:, 3 * 7 + 1], (ad_u[:, 7] - n.u_mean) / n.u_std)  # channel 3d + k
    with torch.no_grad():
        expect = t(census, ad_u, ad_v, image, n)
    accelerate(model)
    assert isinstance(t, network.FastTraditionalVolume)
    with torch.inference_mode():
        got = t(census, ad_u, ad_v, image, n)  # volumes from elsewhere: copied into a planar buffer
    torch.testing.assert_close(got, expect, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("size", [(45, 83), (32, 64)])  # odd sizes exercise the in-place replicate padding
def test_the_planar_volumes_are_the_plain_volumes(size):
    torch.manual_seed(8)
    model = MSCVNet(small("mscvnet-fast")).eval()
    left, right = torch.rand(1, 3, *size), torch.rand(1, 3, *size)
    with torch.no_grad():
        plain = model(left, right, return_stages=True).stages
    with torch.inference_mode():
        fast = accelerate(model)(left, right, return_stages=True).stages
    assert fast.census_cost_s2.stride()[1] == 1  # a view of the planar buffer
    for name in ("census_cost_s2", "ad_u_cost_s2", "ad_v_cost_s2"):
        assert torch.equal(getattr(fast, name), getattr(plain, name)), name
    for name in ("traditional_s2", "disparity"):
        torch.testing.assert_close(getattr(fast, name), getattr(plain, name), rtol=1e-4, atol=1e-4)


def test_calls_without_stages_skip_the_census_ad_and_correlation_volumes(monkeypatch):
    torch.manual_seed(3)
    model = accelerate(MSCVNet(small("mscvnet-lite-thin")))
    calls = []
    for name in ("census_ad_reduce", "correlation_head"):
        op = getattr(network.operators, name)
        monkeypatch.setattr(network.operators, name, lambda *a, op=op, name=name: calls.append(name) or op(*a))
    with torch.no_grad():  # a correction that is not zero, so that the head's every term counts
        for p in model.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    left, right = torch.rand(2, 3, 45, 83), torch.rand(2, 3, 45, 83)  # a batch: per-pair offsets
    with torch.inference_mode():
        staged = model(left, right, return_stages=True)  # the viewer's call: the volumes kept
        assert not calls and staged.stages.census_cost_s2 is not None and staged.stages.corr_s2 is not None
        assert staged.stages.cost_mix_s2 is None and staged.stages.cost_mix_s4 is None
        lean = model(left, right)
        # without the kernels the volumes' path is the faster one, and is taken
        fused = ["census_ad_reduce", "correlation_head"] if network.operators.native_enabled() else []
        assert calls == fused
        model.fuse_volumes = False
        unfused = model(left, right)
    assert calls == fused
    torch.testing.assert_close(lean.disparity, staged.disparity, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(lean.disparity, unfused.disparity, rtol=1e-4, atol=1e-4)
    assert torch.equal(lean.consistent, unfused.consistent)


VARIANTS = [(name, {}) for name in sorted(PRESETS)] + [("mscvnet-fast", {"head_window": "guided"})]


@pytest.mark.parametrize("native_on", [True, False])
@pytest.mark.parametrize(
    "name, overrides", VARIANTS, ids=[n + "".join(f"-{v}" for v in o.values()) for n, o in VARIANTS]
)
def test_the_accelerated_model_gives_the_plain_outputs(name, overrides, native_on, monkeypatch):
    if not native_on:
        monkeypatch.setenv("MSCV_VIZ_NATIVE", "0")  # every operator's PyTorch reference
    torch.manual_seed(2)
    plain = _trained_statistics(MSCVNet(small(name, **overrides)))
    with torch.no_grad():  # a correction that is not zero, so that the head's every term counts
        for p in plain.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    fast = accelerate(copy.deepcopy(plain))
    left, right = torch.rand(1, 3, 45, 83), torch.rand(1, 3, 45, 83)
    with torch.no_grad():
        expect = plain(left, right, return_stages=True)
    with torch.inference_mode():
        got = fast(left, right, return_stages=True)
        lean = fast(left, right)
    assert [n for n, _ in got.stages.items()] == [n for n, _ in expect.stages.items()]  # logits_s2 kept for the viewer
    for stage, value in expect.stages.items():
        if stage == "consistent":  # rounding flips a verdict only at a near-tie with the threshold
            assert float((got.stages.consistent != value).float().mean()) <= 0.005
            continue
        torch.testing.assert_close(getattr(got.stages, stage).float(), value.float(), rtol=1e-3, atol=2e-3)
    torch.testing.assert_close(lean.disparity, expect.disparity, rtol=1e-3, atol=2e-3)
    assert (lean.consistent is None) == (expect.consistent is None)


def test_accelerate_keeps_the_state_dict_keys_of_group_norm_models_and_refuses_exportable_ones():
    model = MSCVNet(small("mscvnet-fast"))
    keys = list(model.state_dict())
    assert list(accelerate(model).state_dict()) == keys and not model.training
    assert type(model) is network.FastMSCVNet and isinstance(model, MSCVNet)
    with pytest.raises(ValueError, match="exportable"):
        accelerate(MSCVNet(small("mscvnet-fast", exportable=True)))


def test_the_accelerated_model_runs_without_autograd():
    model = accelerate(MSCVNet(small("mscvnet-fast")))
    out = model(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64))
    assert not out.disparity.requires_grad


def test_the_stem_normalisation_is_applied_as_the_first_down_sampling_reads_it():
    torch.manual_seed(4)
    model = MSCVNet(small("mscvnet-lite-thin")).eval()
    features = model.features
    with torch.no_grad():
        for m in features.modules():  # non-trivial GroupNorm parameters
            if isinstance(m, torch.nn.GroupNorm):
                m.weight.uniform_(0.5, 1.5), m.bias.normal_()
    image = torch.rand(2, 3, 24, 40).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        expect = features.level2(image)
    accelerate(model)
    assert isinstance(features, network.FastUNetFeatures)
    calls = []
    real = network.operators.conv2x2_affine
    with torch.inference_mode():
        network.operators.conv2x2_affine = lambda *a: calls.append(1) or real(*a)
        try:
            got = features.level2(image)
        finally:
            network.operators.conv2x2_affine = real
    assert calls == ([1] if network.operators.native_enabled() else [])
    torch.testing.assert_close(got, expect, rtol=1e-4, atol=1e-4)
    with torch.no_grad():  # autograd off but not inference mode: the same path; with it on, the plain one
        torch.testing.assert_close(features.level2(image), expect, rtol=1e-4, atol=1e-4)
