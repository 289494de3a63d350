"""The inference read-out: the mode's expectation and the edge-aware up-sampling."""

import torch
import torch.nn.functional as F

from mscv_viz.ops.readout import edge_aware_upsample, mode_disparity


def two_mode_logits(D: int = 32) -> torch.Tensor:
    """(1, D, 1, 3): pixel 0 one mode at 5.3, pixel 1 two modes (10: 0.6, 25: 0.4), pixel 2 a
    mode at bin 0 (the window clipped by the range's start)."""
    prob = torch.full((1, D, 1, 3), 1e-6)
    prob[0, 5, 0, 0], prob[0, 6, 0, 0] = 0.7, 0.3
    prob[0, 10, 0, 1], prob[0, 25, 0, 1] = 0.6, 0.4
    prob[0, 0, 0, 2], prob[0, 1, 0, 2] = 0.5, 0.5
    return prob.log()


def test_mode_disparity_is_one_surface_where_soft_argmin_averages_two():
    logits = two_mode_logits()
    d = torch.arange(32.0).view(1, 32, 1, 1)
    soft = (torch.softmax(logits, 1) * d).sum(1)[0, 0]
    mode = mode_disparity(logits, radius=2)[0, 0, 0]
    assert mode.shape == (3,)
    torch.testing.assert_close(mode[0], soft[0], atol=1e-3, rtol=0)  # one mode: the same value
    assert 15 < soft[1] < 17  # between the surfaces, on neither
    torch.testing.assert_close(mode[1], torch.tensor(10.0), atol=1e-3, rtol=0)  # the stronger one
    torch.testing.assert_close(mode[2], torch.tensor(0.5), atol=1e-3, rtol=0)  # bins -2, -1 dropped


def test_edge_aware_upsample_keeps_steps_and_interpolates_slopes():
    # Left half a ramp (0.2 px a pixel at 1/2), right half a step of 10 px.
    w = 16
    ramp = torch.arange(w, dtype=torch.float32) * 0.2
    ramp[w // 2 :] += 10
    d2 = ramp.view(1, 1, 1, w).expand(1, 1, 6, w).contiguous()
    up = edge_aware_upsample(d2, None)[0, 0, 4]
    bilinear = 2 * F.interpolate(d2, scale_factor=2, mode="bilinear", align_corners=False)[0, 0, 4]
    nearest = 2 * F.interpolate(d2, scale_factor=2, mode="nearest")[0, 0, 4]
    assert up.shape == (2 * w,)
    torch.testing.assert_close(up[2:12], bilinear[2:12])  # the ramp: smooth, interpolated
    # the step between half-resolution columns 7 and 8: copied, no value between the two sides
    torch.testing.assert_close(up[14:18], nearest[14:18])
    low, high = 2 * ramp[7].item(), 2 * ramp[8].item()
    assert not ((up > low + 0.5) & (up < high - 0.5)).any()
    assert ((bilinear > low + 0.5) & (bilinear < high - 0.5)).any()  # where bilinear blends them


def test_edge_aware_upsample_keeps_inconsistent_values_out_of_their_neighbours():
    d2 = torch.full((1, 1, 6, 6), 4.0)
    d2[0, 0, 2, 2] = 40.0  # a mismatch the left-right check rejected
    consistent = torch.ones(1, 1, 6, 6, dtype=torch.bool)
    consistent[0, 0, 2, 2] = False
    # a tiny outlier the span rule alone lets through: only the verdicts keep it out
    d2[0, 0, 2, 2] = 4.5
    up = edge_aware_upsample(d2, consistent)[0, 0]
    assert up.shape == (12, 12)
    assert torch.all(up[4:6, 4:6] == 9.0)  # the rejected pixel keeps its own (the fill replaces it)
    outside = torch.ones(12, 12, dtype=torch.bool)
    outside[4:6, 4:6] = False
    assert torch.all(up[outside] == 8.0)  # its neighbours: none of its value
    blended = edge_aware_upsample(d2, None)[0, 0]
    assert (blended[outside] != 8.0).any()  # without the verdicts, bilinear spreads it
