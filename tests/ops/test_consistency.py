"""Left-right consistency: the right view's logits and the check."""

import pytest
import torch

from mscv_viz.ops.consistency import (
    NEG_LOGIT,
    left_right_consistent,
    right_view_logits,
    soft_argmin_rows,
)


def reference_right_logits(logits: torch.Tensor) -> torch.Tensor:
    """R[d, y, x'] = L[d, y, x' + d] by a loop, as (B, h, w, D)."""
    B, D, h, w = logits.shape
    out = torch.full((B, D, h, w), NEG_LOGIT)
    for d in range(min(D, w)):
        out[:, d, :, : w - d] = logits[:, d, :, d:]
    return out.permute(0, 2, 3, 1)


@pytest.mark.parametrize("exportable", [False, True])
@pytest.mark.parametrize("channels_last", [False, True])
def test_right_view_logits_match_the_loop(exportable, channels_last):
    torch.manual_seed(0)
    logits = torch.randn(2, 12, 5, 9)  # w < D + some: the padding is exercised
    if channels_last:
        logits = logits.contiguous(memory_format=torch.channels_last)
    got = right_view_logits(logits, exportable)
    assert got.shape == (2, 5, 9, 12)
    torch.testing.assert_close(got, reference_right_logits(logits), rtol=0, atol=0)


def test_right_disparity_of_a_consistent_volume():
    # Logits peaked at d = 3 everywhere in the left view: each right pixel x' is matched by
    # left x' + 3, so the right view also says 3, except where x' + 3 is off the image.
    B, D, h, w = 1, 8, 2, 20
    logits = torch.full((B, D, h, w), -20.0)
    logits[:, 3] = 20.0
    d_right = soft_argmin_rows(right_view_logits(logits))
    torch.testing.assert_close(d_right[..., : w - 3], torch.full((B, h, w - 3), 3.0), rtol=0, atol=1e-4)
    assert (d_right[..., w - 3 :] < 3).all()  # the candidate d = 3 does not exist there


def test_check_flags_out_of_view_and_disagreeing_pixels():
    w = 12
    d_left = torch.full((1, 1, w), 4.0)
    d_right = torch.full((1, 1, w), 4.0)
    d_right[0, 0, 6] = 9.0  # left pixel 10 maps to right pixel 6, which disagrees
    ok = left_right_consistent(d_left, d_right, threshold=1.0)[0, 0]
    expect = torch.ones(w, dtype=torch.bool)
    expect[:4] = False  # x - 4 < 0: the partner is off the right image
    expect[10] = False
    assert torch.equal(ok, expect)
    d_right[0, 0, 6] = 4.9  # within the threshold
    assert left_right_consistent(d_left, d_right, threshold=1.0)[0, 0, 10]
