"""The refinement stage's accelerated path: operators.refinement_inputs and refinement_output
compute model.refinement's functions, and the fast twin of SubpixelRefinement the plain stage."""

import pytest
import torch
import torch.nn.functional as F

from mscv_viz.accel import network, operators
from mscv_viz.accel.fusion import fold_batchnorm, fuse_conv_relu, use_winograd
from mscv_viz.model.refinement import MAPS, SubpixelRefinement, refined_disparity, refinement_inputs, replicate_past

CL = torch.channels_last


@pytest.fixture(params=[True, False], ids=["native", "reference"])
def native_on(request, monkeypatch):
    if not request.param:
        monkeypatch.setenv("MSCV_VIZ_NATIVE", "0")  # the operators' PyTorch references
    return request.param


def _case(B: int = 2, H: int = 12, W: int = 40, seed: int = 0):
    """A pair and a disparity whose samples land beyond both image edges (x - d < 0 and > W - 1),
    at whole and fractional pixels, on a non-square image."""
    gen = torch.Generator().manual_seed(seed)
    left, right = torch.rand(B, 3, H, W, generator=gen), torch.rand(B, 3, H, W, generator=gen)
    d = torch.rand(B, 1, H, W, generator=gen) * (W + 20) - 15
    d[:, :, ::3] = d[:, :, ::3].round()  # whole pixels: the bilinear weights 0 and 1
    d[:, :, 1, :4] = -3.0 * W  # far right of the right image
    return left, right, d


@pytest.mark.parametrize("grid", [2, 4])
@pytest.mark.parametrize("layout", ["contiguous", "channels_last"])
def test_refinement_inputs_is_the_reference(grid, layout, native_on):
    left, right, d = _case()
    expect = refinement_inputs(left, right, d, grid)
    if layout == "channels_last":
        left, right = left.contiguous(memory_format=CL), right.contiguous(memory_format=CL)
    with torch.inference_mode():
        got = operators.refinement_inputs(left, right, d, grid)
    assert got.shape == (2, MAPS * grid * grid, 12 // grid, 40 // grid) and got.is_contiguous(memory_format=CL)
    torch.testing.assert_close(got, expect, atol=1e-5, rtol=1e-5)


def test_refinement_inputs_warp_rounds_its_coordinates_as_grid_sample():
    # At x ~ 1000 a sample position computed any other way (x - d directly, or other roundings of
    # grid_sample's normalisation) moves by up to 1e-4 px: on a random image, a band 4e-4 off.
    left, right, d = _case(B=1, H=4, W=1248, seed=1)
    d = d.abs() * 0.3 + 0.37
    with torch.inference_mode():
        got = operators.refinement_inputs(left, right, d, 2)
    torch.testing.assert_close(got, refinement_inputs(left, right, d, 2), atol=2e-6, rtol=0)


@pytest.mark.parametrize("grid", [2, 4])
def test_refinement_inputs_reads_a_smaller_pair_replicate_padded(grid, native_on):
    left, right, d = _case(H=16, W=44)
    small_left, small_right = left[..., :13, :39], right[..., :13, :39]  # views: any strides
    padded = [F.pad(t, (0, 5, 0, 3), mode="replicate") for t in (small_left, small_right)]
    expect = refinement_inputs(*padded, d, grid)
    with torch.inference_mode():
        got = operators.refinement_inputs(small_left, small_right, d, grid)
    torch.testing.assert_close(got, expect, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("out_channels, relu", [(16, True), (8, False), (12, True)])  # 12: the reference
def test_refinement_inputs_with_the_first_1x1_convolution(out_channels, relu, native_on):
    left, right, d = _case()
    weight, bias = 0.1 * torch.randn(out_channels, MAPS * 16, 1, 1), torch.randn(out_channels)
    expect = F.conv2d(refinement_inputs(left, right, d, 4), weight, bias)
    with torch.inference_mode():
        got = operators.refinement_inputs(left, right, d, 4, weight, bias, relu)
    assert got.shape == (2, out_channels, 3, 10) and got.is_contiguous(memory_format=CL)
    torch.testing.assert_close(got, expect.relu() if relu else expect, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("grid", [2, 4])
@pytest.mark.parametrize("strided", [False, True])  # a channel slice of a wider channels-last output
def test_refinement_output_is_the_reference(grid, strided, native_on):
    _, _, d = _case(H=8, W=36)
    raw = 3 * torch.randn(2, 2 * grid * grid if strided else grid * grid, 8 // grid, 36 // grid)
    raw = raw.contiguous(memory_format=CL)[:, : grid * grid] if strided else raw
    expect = refined_disparity(raw, d, grid, 2.0)
    with torch.inference_mode():
        got = operators.refinement_output(raw, d, 2.0)
    for g, e in zip(got, expect):
        assert g.shape == (2, 1, 8, 36)
        torch.testing.assert_close(g, e, atol=1e-5, rtol=1e-6)
    assert not got[1][d - torch.arange(36.0) > 0].any()  # x - d < 0: left alone


def test_refinement_output_bound_follows_tanh_over_its_range():
    # The kernel's tanh is a rational function: within a few float ulps of torch.tanh from 0 through saturation.
    x = torch.cat([torch.linspace(-20, 20, 40_001), torch.tensor([0.0, 1e-6, -3e-4, 5e-4, 7.9, -8.0, 1e4])])
    x = F.pad(x, (0, 4 * 2 * 5_008 - x.numel()))
    raw, d = x.view(1, 4, 2, 5_008), torch.zeros(1, 1, 4, 10_016)
    with torch.inference_mode():
        _, residual = operators.refinement_output(raw, d, 1.5)
    _, expect = refined_disparity(raw, d, 2, 1.5)
    torch.testing.assert_close(residual, expect, atol=4e-7, rtol=4e-7)
    assert residual.abs().max() <= 1.5


def test_wrong_arguments_are_errors():
    left, right, d = _case()
    with pytest.raises(ValueError, match="must both be"):
        operators.refinement_inputs(left, right[:, :2], d, 2)
    with pytest.raises(ValueError, match="multiples of the grid 4"):
        operators.refinement_inputs(left[..., :10, :], right[..., :10, :], d[..., :10, :], 4)
    with pytest.raises(ValueError, match="exceed the disparity"):
        operators.refinement_inputs(left, right, d[..., :8, :], 2)
    with pytest.raises(ValueError, match=r"must be \(O, 32, 1, 1\)"):
        operators.refinement_inputs(left, right, d, 2, torch.zeros(16, 128, 1, 1))
    with pytest.raises(ValueError, match="raw must be"):
        operators.refinement_output(torch.zeros(2, 3, 6, 20), d, 2.0)
    with pytest.raises(ValueError, match=r"disparity \(2, 1, 12, 40\) must be \(2, 1, 12, 20\)"):
        operators.refinement_output(torch.zeros(2, 4, 6, 10), d, 2.0)


def test_the_refinement_operators_trace_with_their_fake_kernels():
    from torch._subclasses.fake_tensor import FakeTensorMode

    with FakeTensorMode():
        pair = torch.empty(1, 3, 30, 39), torch.empty(1, 3, 30, 39)
        x = operators.refinement_inputs(*pair, torch.empty(1, 1, 32, 40), 4)
        folded = operators.refinement_inputs(
            torch.empty(1, 3, 32, 40), torch.empty(1, 3, 32, 40), torch.empty(1, 1, 32, 40), 4,
            torch.empty(16, 128, 1, 1), None, True,
        )  # fmt: skip
        refined, residual = operators.refinement_output(torch.empty(1, 4, 16, 20), torch.empty(1, 1, 32, 40), 2.0)
    assert x.shape == (1, 128, 8, 10) and folded.shape == (1, 16, 8, 10)
    assert refined.shape == residual.shape == (1, 1, 32, 40)


def _stage(grid: int, seed: int = 0, channels: int = 16) -> SubpixelRefinement:
    """A refinement stage with a non-zero last convolution (a fresh one adds nothing)."""
    torch.manual_seed(seed)
    stage = SubpixelRefinement(channels, grid=grid).eval()
    torch.nn.init.normal_(stage.out.weight, std=0.3)
    torch.nn.init.normal_(stage.out.bias, std=0.1)
    return stage


def _accelerated(stage: SubpixelRefinement) -> SubpixelRefinement:
    """`stage` as accelerate leaves it: the ReLUs fused, Winograd where it pays, the twin."""
    fold_batchnorm(stage), fuse_conv_relu(stage), use_winograd(stage)
    stage.__class__ = network.FastSubpixelRefinement
    return stage.to(memory_format=CL)


@pytest.mark.parametrize("grid, channels", [(2, 16), (4, 16), (2, 8), (4, 24)])  # the widths trained
@pytest.mark.parametrize("capability", ["AVX2", "AVX512"])  # Winograd's convolutions / oneDNN's
def test_the_accelerated_stage_is_the_plain_one(grid, channels, capability, native_on, monkeypatch):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    calls = []
    for name in ("refinement_inputs", "refinement_output"):
        op = getattr(operators, name)
        monkeypatch.setattr(operators, name, lambda *a, op=op, name=name, **k: calls.append(name) or op(*a, **k))
    left, right, d = _case(H=24, W=40)
    small_left, small_right = left[..., :21, :37], right[..., :21, :37]
    stage = _stage(grid, channels=channels)
    with torch.no_grad():
        expect = stage(d, left, right)
        expect_smaller = stage(d, small_left, small_right)
        # the plain stage reads a smaller pair replicate-padded, and d past it as its own edge
        pad = (0, 3, 0, 3)
        padded = stage(
            replicate_past(d, 21, 37, (24, 40)),
            F.pad(small_left, pad, mode="replicate"),
            F.pad(small_right, pad, mode="replicate"),
        )
        for a, b in zip(expect_smaller, padded):
            torch.testing.assert_close(a, b)
    fast = _accelerated(stage)
    with torch.inference_mode():
        got = fast(d, left, right)
        smaller = fast(d, small_left, small_right)  # read replicate-padded
    assert expect[1].std() > 0.02  # the stage does something here
    kernels = operators.native_enabled()  # off (MSCV_VIZ_NATIVE=0, the fixture): the plain forward
    assert calls == (["refinement_inputs", "refinement_output"] * 2 if kernels else [])
    for g, e in (*zip(got, expect), *zip(smaller, expect_smaller)):
        torch.testing.assert_close(g, e, atol=1e-5, rtol=1e-5)


def test_the_accelerated_stage_trains_as_the_plain_one():
    # With autograd on (mscv train-refinement) the twin runs the plain forward: gradients reach
    # the convolutions, none of the inference-only operators in the graph.
    left, right, d = _case(H=24, W=40)
    fast = _accelerated(_stage(2))
    refined, _ = fast(d, left[..., :22, :], right[..., :22, :])
    refined.sum().backward()
    assert refined.grad_fn is not None and fast.out.weight.grad.abs().sum() > 0
