import pytest
import torch
import torch.nn.functional

from mscv_viz.ops.census import (
    CENSUS_OFFSETS,
    CensusCostVolume,
    census_bits,
    census_cost_volume,
    hamming_cost_volume_matmul,
)

from ..reference import census_transform, census_volume_bits, census_volume_swar, popcount24, shifted_volume


def hamming_cost_volume(codes_left, codes_right, num_disp):
    return shifted_volume(codes_left, codes_right, num_disp, lambda a, b: popcount24(a ^ b).float())


def test_census_bits_hand_worked_centre():
    # 5x5 patch: the centre (value 5) is greater than exactly the neighbours of value 1.
    y = torch.full((1, 1, 5, 5), 9.0)
    y[0, 0, 2, 2] = 5.0
    y[0, 0, 0, 0] = 1.0  # offset (-2, -2) -> bit 0
    y[0, 0, 4, 4] = 1.0  # offset (2, 2) -> bit 23
    bits = census_bits(y)[0, :, 2, 2]
    assert bits.tolist() == [1.0] + [0.0] * 22 + [1.0]
    assert int(census_transform(y)[0, 2, 2]) == 1 + 2**23


def test_census_replicate_border():
    # A constant image has no neighbour smaller than its centre anywhere, borders included.
    assert int(census_transform(torch.ones(1, 1, 6, 7)).abs().sum()) == 0
    # Corner pixel of a ramp: replicated neighbours equal the corner, so they give 0 bits.
    ramp = torch.arange(7.0).expand(1, 1, 6, 7).contiguous()
    bits = census_bits(ramp)[0, :, 0, 0]
    left_neighbours = [i for i, (dy, dx) in enumerate(CENSUS_OFFSETS) if dx < 0]
    assert bits[left_neighbours].sum() == 0


def test_popcount_matches_python():
    x = torch.randint(0, 2**24, (1000,), dtype=torch.int32)
    assert popcount24(x).tolist() == [bin(int(v)).count("1") for v in x]


def test_hamming_paths_identical_and_range():
    torch.manual_seed(0)
    yl, yr = torch.rand(2, 1, 17, 41), torch.rand(2, 1, 17, 41)
    packed = hamming_cost_volume(census_transform(yl), census_transform(yr), 12)
    bits = census_volume_bits(census_bits(yl), census_bits(yr), 12)
    assert torch.equal(packed, bits)
    assert packed.shape == (2, 12, 17, 41) and packed.min() >= 0 and packed.max() <= 24


def test_hamming_one_row_hand_worked():
    # Hamming of the same code shifted: d where left(x) == right(x - d) costs 0.
    cl = torch.tensor([[[3, 5, 7, 0]]], dtype=torch.int32)
    cr = torch.tensor([[[5, 7, 0, 1]]], dtype=torch.int32)
    vol = hamming_cost_volume(cl, cr, 2)
    # d=0: popcount(3^5, 5^7, 7^0, 0^1) = (2, 1, 3, 1); d=1: x=0 uses right[0]: 3^5; then 5^5, 7^7, 0^0.
    assert vol[0, 0, 0].tolist() == [2, 1, 3, 1]
    assert vol[0, 1, 0].tolist() == [2, 0, 0, 0]


def test_known_shift_recovered():
    torch.manual_seed(1)
    k = 7
    left = torch.rand(1, 1, 24, 80)
    right = torch.roll(left, -k, dims=-1)  # right(x) = left(x + k), so left(x) = right(x - k)
    vol = census_cost_volume(left, right, 16)
    inner = (slice(None), slice(3, -3), slice(16, -16))
    assert (vol[0, k][inner[1:]] == 0).all()
    # Single census codes of noise can tie (a local maximum codes as all ones), so aggregate
    # over 5x5 as any matcher does: then the shift is the unique minimum everywhere.
    aggregated = torch.nn.functional.avg_pool2d(vol, 5, stride=1, padding=2)
    assert (aggregated[0][inner].argmin(dim=0) == k).all()


def test_both_bands_are_the_reference_volume():
    torch.manual_seed(3)
    yl, yr = torch.rand(2, 1, 19, 70), torch.rand(2, 1, 19, 70)
    ref = census_volume_swar(yl, yr, 40)
    for exportable in (False, True):
        assert torch.equal(census_cost_volume(yl, yr, 40, exportable), ref), exportable
    with torch.autocast("cpu", dtype=torch.bfloat16):  # exact under autocast too
        assert torch.equal(census_cost_volume(yl, yr, 40), ref)


def test_module_twin_agrees():
    yl, yr = torch.rand(1, 1, 9, 20), torch.rand(1, 1, 9, 20)
    assert torch.equal(CensusCostVolume(5)(yl, yr), census_cost_volume(yl, yr, 5))
    assert torch.equal(CensusCostVolume(5, exportable=True)(yl, yr), census_cost_volume(yl, yr, 5))


def test_width_below_disparity_range_is_defined():
    vol = census_cost_volume(torch.rand(1, 1, 8, 10), torch.rand(1, 1, 8, 10), 16)
    assert vol.shape == (1, 16, 8, 10) and torch.isfinite(vol).all()


def test_matmul_path_writes_into_a_bf16_plane_exactly():
    torch.manual_seed(6)
    yl, yr = torch.rand(1, 1, 9, 50), torch.rand(1, 1, 9, 50)
    buffer = torch.full((1, 9, 50, 3, 20), -1.0, dtype=torch.bfloat16)
    plane = buffer[:, :, :, 0].permute(0, 3, 1, 2)
    hamming_cost_volume_matmul(census_bits(yl), census_bits(yr), 20, out=plane)
    assert torch.equal(plane.float(), census_volume_swar(yl, yr, 20))  # 0..24 is exact in bf16
    assert (buffer[:, :, :, 1:] == -1).all()
    with pytest.raises(ValueError, match="out is"):
        hamming_cost_volume_matmul(census_bits(yl), census_bits(yr), 21, out=plane)
