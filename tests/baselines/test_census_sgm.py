import numpy as np
import pytest

from mscv_viz.baselines import census_sgm as cs
from mscv_viz.errors import InputError


def _textured_pair(shift: int, shape=(48, 260)):
    rng = np.random.default_rng(0)
    left = (rng.random((*shape, 3)) * 255).astype(np.uint8)
    right = np.roll(left, -shift, axis=1)  # left(x) = right(x - shift)
    return left, right


def test_census_code_bits_by_hand():
    """A 7 x 9 image with one bright centre: every neighbour is darker, all 62 bits are set; a dark
    centre sets none; bit 0 is the top-left neighbour."""
    bright = np.zeros((7, 9), np.uint8)
    bright[3, 4] = 200
    assert int(cs.census_codes(bright)[3, 4]) == 2**62 - 1
    assert int(cs.census_codes(255 - bright)[3, 4]) == 0
    corner = np.full((7, 9), 100, np.uint8)
    corner[0, 0] = 50  # only the top-left neighbour is darker than the centre
    assert int(cs.census_codes(corner)[3, 4]) == 1


def test_cost_volume_is_the_hamming_distance_and_neutral_out_of_view():
    left, right = _textured_pair(5)
    cost = cs.census_cost_volume(left, right, num_disp=16)
    assert cost.shape == (48, 260, 16) and cost.dtype == np.uint8
    assert cost.max() <= cs.CENSUS_BITS
    assert (cost[10, 100:-10, 5] == 0).all()  # the true shift matches exactly (inside the borders)
    assert (cost[:, :3, 3] == cs.OUT_OF_VIEW_COST).all()  # x - d < 0
    expected = np.bitwise_count(cs.census_codes(cs.grey(left))[7, 50] ^ cs.census_codes(cs.grey(right))[7, 41])
    assert cost[7, 50, 9] == expected


def test_p2_is_high_on_flat_paths_and_drops_across_edges():
    image = np.zeros((4, 6), np.uint8)
    image[:, 3:] = 80  # a vertical edge between columns 2 and 3
    p1, p2 = cs.penalties(image)
    left_to_right = 0  # DIRECTIONS[0] = (0, 1): the predecessor is the pixel to the left
    assert p2[1, 1, left_to_right] == cs.P2_FLAT
    assert p2[1, 3, left_to_right] == pytest.approx(max(cs.P1, cs.P2_FLAT / (1 + 80 / cs.P2_GRADIENT)))
    assert (p1 == cs.P1).all() and (p2 >= p1).all()


def test_subpixel_parabola_by_hand():
    volume = np.array([[[4.0, 1.0, 3.0, 9.0]]], np.float32)  # minimum at 1, cheaper on the left side
    assert cs.subpixel_argmin(volume)[0, 0] == pytest.approx(1 + (4 - 3) / (2 * (4 - 2 + 3)))
    edge = np.array([[[0.0, 5.0, 6.0]]], np.float32)  # a winner at the end is not refined
    assert cs.subpixel_argmin(edge)[0, 0] == 0


def test_right_view_disparity_reads_the_diagonals():
    H, W, D = 1, 6, 3
    agg = np.full((H, W, D), 10.0, np.float32)
    agg[0, 4, 2] = 0.0  # left pixel 4 matches right pixel 2 at d = 2
    assert cs.right_view_disparity(agg)[0, 2] == 2


def test_known_shift_recovered_with_occlusion_marked():
    left, right = _textured_pair(9)
    run = cs.census_sgm(left, right)
    inner = run.disparity[8:-8, 20:-16]
    assert np.nanmedian(inner) == pytest.approx(9, abs=0.1) and np.isfinite(inner).mean() > 0.95
    # np.roll wraps the right image: its last 9 columns are not what the left sees there
    assert np.isnan(run.disparity[:, :9]).mean() > 0.5  # x - 9 < 0: out of view, the check fails
    assert run.aggregated.shape == (48, 260, cs.NUM_DISP)


def test_inputs_are_checked():
    with pytest.raises(InputError, match="needs more"):
        cs.census_sgm(np.zeros((20, 150, 3), np.uint8), np.zeros((20, 150, 3), np.uint8))
    with pytest.raises(InputError, match="differ in size"):
        cs.census_sgm(np.zeros((20, 250, 3), np.uint8), np.zeros((20, 251, 3), np.uint8))


def test_registered_as_a_method_and_beats_sgbm_on_the_bundled_kitti_pair():
    from mscv_viz.baselines.sgbm import sgbm_disparity
    from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
    from mscv_viz.methods import METHODS, VIEWER_METHODS, get_method
    from mscv_viz.metrics import evaluate_pair

    assert METHODS["census-sgm"].viewer and "census-sgm" in VIEWER_METHODS
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    ours = evaluate_pair("kitti2015", get_method("census-sgm")(sample.left, sample.right), sample)["d1_all"]
    sgbm = evaluate_pair("kitti2015", sgbm_disparity(sample.left, sample.right, mode="sgbm3way"), sample)["d1_all"]
    assert ours < sgbm, (ours, sgbm)
