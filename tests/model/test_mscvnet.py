from dataclasses import replace

import pytest
import torch

from mscv_viz.config import PRESETS, MSCVConfig
from mscv_viz.model.heads import initial_temperatures
from mscv_viz.model.mscvnet import MSCVNet, count_parameters
from mscv_viz.model.stages import MSCVOutput, Stages
from mscv_viz.ops.aggregate import box_filter

from ..reference import census_transform, popcount24

SMALL = dict(max_disp=32, feature_channels=(8, 8, 8, 8), hourglass_channels=(8, 8, 8, 8))


def small(name: str = "mscvnet", **kw) -> MSCVConfig:
    """The preset narrowed for tests; its volume width (guidance_channels[0]) kept."""
    width = PRESETS[name].volume_channels
    return replace(PRESETS[name], **SMALL, guidance_channels=(width, 8, 8, 8), **kw)


@pytest.mark.parametrize("name", [n for n in PRESETS])
def test_every_preset_builds_and_runs(name):
    model = MSCVNet(small(name)).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, 40, 72), torch.rand(1, 3, 40, 72), return_stages=True)
    assert isinstance(out, MSCVOutput) and isinstance(out.stages, Stages)
    assert out.disparity.shape == (1, 1, 40, 72) and torch.isfinite(out.disparity).all()
    cfg = model.config
    assert (out.stages.census_cost_s2 is not None) == cfg.use_traditional
    assert (out.stages.corr_s4 is not None) == cfg.use_correlation
    assert (out.stages.hourglass2_s2 is not None) == (cfg.num_hourglass == 2)


@pytest.mark.parametrize("hw", [(375, 1242), (376, 1241), (370, 1226), (33, 47)])
def test_any_input_size(hw):
    H, W = hw
    model = MSCVNet(small()).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, H, W), torch.rand(1, 3, H, W), return_stages=True)
    s = out.stages
    h2, w2, h4, w4 = -(-H // 2), -(-W // 2), -(-H // 4), -(-W // 4)
    assert out.disparity.shape == (1, 1, H, W)
    assert s.census_cost_s2.shape == (1, 16, h2, w2) and s.corr_s2.shape == (1, 16, h2, w2)
    assert s.corr_s4.shape == (1, 8, h4, w4) and s.guidance_s16.shape[-2:] == (-(-H // 16), -(-W // 16))
    assert s.disparity.shape == (1, 1, H, W)


def test_stages_match_an_independent_computation():
    torch.manual_seed(0)
    model = MSCVNet(small()).eval()
    left = torch.rand(1, 3, 37, 90)
    right = torch.roll(left, -6, dims=-1)
    with torch.no_grad():
        s = model(left, right, return_stages=True).stages
    yl, yr = s.yuv_left_s2, s.yuv_right_s2
    cl, cr = census_transform(yl[:, :1]), census_transform(yr[:, :1])
    W = cl.shape[-1]
    for d in (0, 5, 15):
        torch.testing.assert_close(s.census_cost_s2[:, d, :, d:], popcount24(cl[..., d:] ^ cr[..., : W - d]).float())
        torch.testing.assert_close(s.ad_u_cost_s2[:, d, :, d:], (yl[:, 1, :, d:] - yr[:, 1, :, : W - d]).abs())
        fl, fr = s.features_s2_left, s.features_s2_right
        torch.testing.assert_close(s.corr_s2[:, d, :, d:], (fl[..., d:] * fr[..., : W - d]).mean(1))


def test_full_model_parameter_count_is_stable():
    # README states the parameter count; this keeps it honest.
    assert count_parameters(MSCVNet(PRESETS["mscvnet"])) == 1_606_537
    assert count_parameters(MSCVNet(PRESETS["mscvnet-fast"])) == 1_609_676  # fixed window gains: no parameters
    assert count_parameters(MSCVNet(PRESETS["mscvnet-lite"])) == 483_860  # docs/runs.md, the lite rule


def test_the_lite_preset_narrows_the_volumes_it_says():
    model = MSCVNet(PRESETS["mscvnet-lite"])
    assert [m[0].out_channels for m in model.traditional.reduce] == [64, 16]
    assert model.lift[0].out_channels == model.corr_s2_proj[0].out_channels == 16
    assert model.hourglass2.stem[0].in_channels == 32  # lift + correlation projection


def test_the_volume_width_and_the_guidance_it_feeds_must_agree():
    with pytest.raises(ValueError, match=r"guidance_channels\[0\] \(32\) is the ADCensus volume's width"):
        MSCVConfig(volume_channels=16)


def test_gradients_reach_every_learned_stage():
    # The soft-argmin correction starts at zero, so one step is needed before gradients reach
    # the volumes behind it.
    model = MSCVNet(small("mscvnet-fast")).train()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    for _ in range(2):
        opt.zero_grad()
        model(torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)).disparity.mean().backward()
        opt.step()
    for name in (
        "traditional.reduce.0.0.weight",
        "features.stem.0.weight",
        "hourglass1.stem.0.weight",
        "head.mix",
    ):
        assert dict(model.named_parameters())[name].grad.abs().sum() > 0, name


def test_per_pixel_window_gains_learn():
    model = MSCVNet(small("mscvnet-fast", head_gains="per_pixel")).train()
    assert count_parameters(model) - count_parameters(MSCVNet(small("mscvnet-fast"))) == 9 * 4  # 8 ch + bias
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    for _ in range(2):
        opt.zero_grad()
        model(torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)).disparity.mean().backward()
        opt.step()
    assert model.head.scale.weight.grad.abs().sum() > 0


def test_bad_inputs_are_refused():
    model = MSCVNet(small()).eval()
    with pytest.raises(ValueError, match="must both be"):
        model(torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 40))
    with pytest.raises(ValueError, match="smaller than the minimum"):
        model(torch.rand(1, 3, 8, 64), torch.rand(1, 3, 8, 64))


def test_config_validation():
    with pytest.raises(ValueError, match="at least one"):
        MSCVConfig(use_traditional=False, use_correlation=False)
    assert MSCVConfig.from_dict(PRESETS["mscvnet-fast"].to_dict()) == PRESETS["mscvnet-fast"]


def test_windowed_head_starts_as_fixed_window_aggregation():
    # Correction and gain weights start at zero, so the untrained logits are the temperatures
    # times the cost at 1/2 plus up-sampled box-filtered costs at 1/4: recompute them by hand.
    cfg = small("mscvnet-fast", head_window="box")
    assert cfg.head_radii == (1, 2, 4)
    model = MSCVNet(cfg).eval()
    torch.manual_seed(3)
    left, right = torch.rand(1, 3, 48, 96), torch.rand(1, 3, 48, 96)
    with torch.no_grad():
        s = model(left, right, return_stages=True).stages
    n, mix = model.normalisation, model.head.mix.detach()
    base = (
        mix[0] * s.census_cost_s2 / n.census_std
        + mix[1] * s.ad_u_cost_s2 / n.u_std
        + mix[2] * s.ad_v_cost_s2 / n.v_std
        + mix[3] * s.corr_s2
    )
    temps = initial_temperatures(cfg.head_radii)
    assert temps == [1.0, 1.0, 32.0, 1.0]
    quarter = torch.nn.functional.avg_pool2d(base, 2, 2)
    coarse = sum(t * box_filter(quarter, r) for t, r in zip(temps[1:], cfg.head_radii))
    expect = temps[0] * base + torch.nn.functional.interpolate(coarse, size=base.shape[-2:], mode="bilinear")
    torch.testing.assert_close(s.logits_s2, expect, rtol=1e-4, atol=1e-4)


def test_configs_saved_before_head_radii_build_the_first_head():
    old = PRESETS["mscvnet-fast"].to_dict()
    for key in ("head_radii", "head_window", "readout", "upsample"):  # none of them was there yet
        del old[key]
    model = MSCVNet(MSCVConfig.from_dict(old))
    assert model.config.head_radii == () and not hasattr(model.head, "scale")
    assert count_parameters(model) == 1_609_676


def test_head_radii_validation():
    with pytest.raises(ValueError, match="soft_argmin head only"):
        MSCVConfig(head_radii=(2,))
    with pytest.raises(ValueError, match="distinct"):
        MSCVConfig(head="soft_argmin", head_radii=(2, 2))
    with pytest.raises(ValueError, match="head_gains"):
        MSCVConfig(head="soft_argmin", head_radii=(2,), head_gains="nope")
    with pytest.raises(ValueError, match=">= 1"):
        MSCVConfig(head="soft_argmin", head_radii=(0, 2))


def test_left_right_check_finds_the_out_of_view_border():
    # Right = left shifted by 12 px: left columns x < 12 have no partner in the right image. The
    # untrained fast model (fixed-window census + AD) matches the rest, and its left-right check
    # flags the border and keeps the interior.
    cfg = small("mscvnet-fast")
    assert cfg.lr_check_px == 2.0
    model = MSCVNet(cfg).eval()
    g = torch.Generator().manual_seed(0)
    wide = torch.nn.functional.interpolate(torch.rand(1, 3, 32, 80, generator=g), scale_factor=2, mode="nearest")
    left, right = wide[..., 12:140], wide[..., 24:152]  # left(x) = right(x - 12)
    with torch.no_grad():
        out = model(left, right, return_stages=True)
    ok = out.consistent[0, 0]
    assert out.consistent.shape == out.disparity.shape and ok.dtype == torch.bool
    assert ok[:, :8].float().mean() < 0.2
    assert ok[:, 24:-8].float().mean() > 0.9
    assert (out.disparity[0, 0, :, 24:-8][ok[:, 24:-8]] - 12).abs().median() < 1
    assert out.stages.disparity_right_s2.shape == out.stages.disparity_s2.shape == (1, 1, 32, 64)


def test_left_right_check_only_at_inference_and_only_where_configured():
    left, right = torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)
    model = MSCVNet(small("mscvnet-fast"))
    assert model.train()(left, right).consistent is None
    assert model.eval()(left, right).consistent is not None
    assert MSCVNet(small("mscvnet-fast", lr_check_px=0.0)).eval()(left, right).consistent is None
    with pytest.raises(ValueError, match="lr_check_px"):
        MSCVConfig(lr_check_px=2.0)  # the regression head has no logits to check


def test_pooled_context_starts_as_the_identity_and_learns():
    # mscvnet-fast-context: a checkpoint of mscvnet-fast loads into it (the context blocks added
    # fresh) and computes the same disparities until the blocks have learned something.
    torch.manual_seed(0)
    plain = MSCVNet(small("mscvnet-fast")).eval()
    wider = MSCVNet(small("mscvnet-fast-context")).eval()
    added = [k for k in wider.state_dict() if k not in plain.state_dict()]
    assert added and all(".context." in k for k in added)
    wider.load_state_dict({**wider.state_dict(), **plain.state_dict()})
    left, right = torch.rand(1, 3, 40, 72), torch.rand(1, 3, 40, 72)
    with torch.no_grad():
        assert torch.equal(wider(left, right).disparity, plain(left, right).disparity)
    wider.train()  # (the untrained head's correction is zero: the gradient is taken at the refined volume)
    wider(left, right, return_stages=True).stages.refined_s2.square().mean().backward()
    last = wider.hourglass1.context.proj[1]
    assert last.weight.grad is not None and last.weight.grad.abs().sum() > 0  # the zero layer gets a gradient


def test_pooled_context_means_over_the_pixels_inside_the_map_only():
    from mscv_viz.model.hourglass import PooledContext

    block = PooledContext(1, 3)
    x = torch.arange(4.0).view(1, 1, 1, 4)  # one row 0 1 2 3: window means 0.5 1 2 2.5
    assert torch.equal(block(x), x)  # zero projection: the identity
    block.proj = torch.nn.Identity()  # x + the window means themselves
    assert torch.allclose(block(x) - x, torch.tensor([0.5, 1.0, 2.0, 2.5]).view(1, 1, 1, 4))
    wide = PooledContext(1, 25)  # a window wider than the map: every cell gets the map's mean
    wide.proj = torch.nn.Identity()
    assert torch.allclose(wide(x) - x, torch.full((1, 1, 1, 4), 1.5))
    with pytest.raises(ValueError, match="odd window"):
        small("mscvnet-fast", hourglass_context=4)


def test_edge_readout_at_inference_only_and_from_the_same_logits():
    # readout / upsample change how eval mode reads the head's logits, never training's target,
    # and never the weights (a shipped checkpoint takes them as config fields).
    torch.manual_seed(0)
    assert (PRESETS["mscvnet-fast"].readout, PRESETS["mscvnet-fast"].upsample) == ("mode", "edge_aware")
    plain = MSCVNet(small("mscvnet-fast", readout="soft_argmin", upsample="bilinear"))
    edges = MSCVNet(small("mscvnet-fast"))
    edges.load_state_dict(plain.state_dict(), strict=True)
    with torch.no_grad():
        for p in plain.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
        edges.load_state_dict(plain.state_dict())
    left, right = torch.rand(1, 3, 40, 72), torch.rand(1, 3, 40, 72)
    with torch.no_grad():
        torch.testing.assert_close(edges.train()(left, right).disparity, plain.train()(left, right).disparity)
        a, b = plain.eval()(left, right, return_stages=True), edges.eval()(left, right, return_stages=True)
    torch.testing.assert_close(b.consistent, a.consistent)  # the verdicts stay the soft-argmin's
    torch.testing.assert_close(b.stages.logits_s2, a.stages.logits_s2)
    assert b.disparity.shape == a.disparity.shape == (1, 1, 40, 72)
    assert not torch.allclose(b.disparity, a.disparity)
    with pytest.raises(ValueError, match="soft_argmin head only"):
        MSCVConfig(readout="mode")
    with pytest.raises(ValueError, match="upsample"):
        small("mscvnet-fast", upsample="bicubic")


def test_guided_windows_follow_the_left_image_and_need_it():
    # head_window="guided": the same parameters (a checkpoint loads strict), other windows.
    torch.manual_seed(0)
    assert PRESETS["mscvnet-fast"].head_window == "guided"
    box = MSCVNet(small("mscvnet-fast", head_window="box")).eval()
    guided = MSCVNet(small("mscvnet-fast")).eval()
    guided.load_state_dict(box.state_dict(), strict=True)
    left, right = torch.rand(1, 3, 40, 72), torch.rand(1, 3, 40, 72)
    with torch.no_grad():
        a, b = box(left, right, return_stages=True), guided(left, right, return_stages=True)
    assert b.disparity.shape == a.disparity.shape
    assert not torch.allclose(b.stages.logits_s2, a.stages.logits_s2)
    with pytest.raises(ValueError, match="left_s2"):
        guided.head(b.stages.refined_s2, [(b.stages.census_cost_s2, 1.0), None, None, None])
    with pytest.raises(ValueError, match="head_window"):
        MSCVConfig(head="soft_argmin", head_window="guided")  # no windows to guide
