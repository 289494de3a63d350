import math

import torch

from mscv_viz.ops.discontinuity import discontinuity_mask


def row(values):
    return torch.tensor([values], dtype=torch.float32)


def test_thin_pole_marks_both_edges():
    # Background d = 10, a pole of d = 20 at x = 4..6: Y = x - d drops at 4 and jumps back at 7.
    m = discontinuity_mask(row([10, 10, 10, 10, 20, 20, 20, 10, 10, 10, 10, 10, 10]))
    assert m[0].nonzero().flatten().tolist() == [3, 4, 6, 7]


def test_large_object_keeps_only_the_leading_pair():
    # Object of d = 20 from x = 4 on: the hidden run ends smoothly (Y rises by 1 px), pair dropped.
    m = discontinuity_mask(row([10, 10, 10, 10] + [20] * 9))
    assert m[0].nonzero().flatten().tolist() == [3, 4]


def test_smooth_row_has_no_discontinuity():
    assert not discontinuity_mask(row([5.0 + 0.3 * x for x in range(20)])).any()


def test_invalid_pixels_are_skipped():
    nan = math.nan
    m = discontinuity_mask(row([10, 10, nan, 10, nan, 20, 20, 20, nan, 10, 10, 10]))
    # Neighbours are the previous/next valid pixels: Ym = 3, y1 = 5, yn = 7, Yk = 9.
    assert m[0].nonzero().flatten().tolist() == [3, 5, 7, 9]
    assert not m[0, [2, 4, 8]].any()


def test_eps_threshold():
    # d jumps by 2: Y drops by exactly 1 px = eps, which is not a discontinuity (strict >).
    assert not discontinuity_mask(row([10, 10, 10, 12, 12, 12]), eps=1.0).any()
    assert discontinuity_mask(row([10, 10, 10, 12, 12, 12]), eps=0.5).any()


def test_batched_shape():
    d = torch.full((2, 1, 5, 13), 10.0)
    d[1, 0, 2, 4:7] = 20.0
    m = discontinuity_mask(d)
    assert m.shape == d.shape and m.dtype == torch.bool
    assert m[1, 0, 2].nonzero().flatten().tolist() == [3, 4, 6, 7] and m.sum() == 4
