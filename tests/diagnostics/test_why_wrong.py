"""Each cause of a wrong pixel is the answer in a case built for it by hand."""

import numpy as np
import pytest

from mscv_viz.diagnostics import why_wrong as ww
from mscv_viz.diagnostics.volumes import Volume

H, W, D = 4, 40, 16  # volumes at stride 2: disparities 0, 2, ..., 30 px


def _cost_volume(best_px: float, second_px: float | None = None) -> np.ndarray:
    """A (D, H, W) cost whose single (or two) minima lie at the given disparities, everywhere."""
    k = np.arange(D, dtype=np.float32)[:, None, None]
    cost = np.abs(k - best_px / 2) + 10.0
    if second_px is not None:
        cost = np.minimum(cost, np.abs(k - second_px / 2) * 3 + 11.0)
    return np.broadcast_to(cost, (D, H, W)).copy()


def _case(truth=10.0, census_at=20.0, corr_at=20.0, logits_at=20.0, second=None):
    gt = np.full((H, W), truth, np.float32)
    volumes = [
        Volume("census", _cost_volume(census_at, second), 2, "cost", "census"),
        Volume("corr_s2", -_cost_volume(corr_at), 2, "similarity", "corr"),
    ]
    logits = Volume("logits_s2", -_cost_volume(logits_at), 2, "similarity", "logits")
    return gt, volumes, logits


def _cause_at(x=30, y=1, **kw) -> str:
    gt, volumes, logits = _case(
        **{k: v for k, v in kw.items() if k in ("truth", "census_at", "corr_at", "logits_at", "second")}
    )
    wrong = np.zeros((H, W), bool)
    wrong[y, x] = True
    why = ww.why_wrong(
        wrong,
        kw.get("gt", gt),
        volumes,
        network_wrong=kw.get("network_wrong", np.ones((H, W), bool)),
        logits=logits,
        max_disp=2 * D,
        ground_truth_noc=kw.get("noc"),
        ground_truth_right=kw.get("right"),
    )
    assert why.counts()[ww.CAUSES[why.causes[y, x]]] == 1
    return ww.CAUSES[why.causes[y, x]]


def test_beyond_range_and_out_of_view():
    assert _cause_at(truth=33.0) == "beyond range"  # >= 32 px, the volumes' range
    assert _cause_at(x=5, truth=10.0) == "out of view"  # 5 - 10 < 0


def test_occluded_by_the_mask_or_by_the_truths_own_left_right_test():
    noc = np.full((H, W), 10.0, np.float32)
    noc[1, 30] = np.nan
    assert _cause_at(noc=noc) == "occluded"
    right = np.full((H, W), 10.0, np.float32)
    right[1, 20] = 4.0  # the right view's truth at x - d = 20 says 4 px, not 10
    assert _cause_at(right=right) == "occluded"
    right[1, 20] = 10.5  # agrees within 1 px: not occluded, the next rule decides
    assert _cause_at(right=right) == "no volume had it"


def test_post_processing_when_the_network_was_right():
    assert _cause_at(network_wrong=np.zeros((H, W), bool)) == "post-processing"


def test_no_volume_had_it_the_cascade_lost_it_and_regression():
    assert _cause_at(census_at=20.0, corr_at=24.0) == "no volume had it"
    assert _cause_at(census_at=10.0, logits_at=20.0) == "the cascade lost it"  # census's best was the truth
    assert _cause_at(census_at=20.0, second=10.0, logits_at=20.0) == "the cascade lost it"  # a runner-up
    assert _cause_at(census_at=10.0, logits_at=10.0) == "regression"  # the logits' best bin was right


def test_candidates_are_local_optima_best_first():
    cost = np.array([5, 1, 4, 0.5, 3, 2, 6], np.float32)[:, None, None]
    v = Volume("census", cost, 2, "cost", "c")
    got = ww.candidates(v, np.array([0]), np.array([0]), count=4)[0]
    np.testing.assert_array_equal(got[:3], [6.0, 2.0, 10.0])  # minima at 3, 1, 5: 6, 2, 10 px
    assert np.isnan(got[3])


def test_shares_flags_and_story():
    gt, volumes, logits = _case(census_at=10.0, logits_at=20.0)
    wrong = np.zeros((H, W), bool)
    wrong[:, 30:34] = True
    mask = np.zeros((H, W), bool)
    mask[:, 30] = True
    why = ww.why_wrong(wrong, gt, volumes, np.ones((H, W), bool), logits, 2 * D, mask=mask)
    assert why.shares()["the cascade lost it"] == 1.0 and why.counts()["regression"] == 0
    assert why.discontinuity_shares()["the cascade lost it"] == pytest.approx(0.25)
    assert why.volume_best[wrong].all() and not why.volume_best[~wrong].any()
    from mscv_viz.diagnostics.cost_curves import CostCurve, PixelCurves

    curves = PixelCurves(
        30, 1, tuple(CostCurve(v.name, v.label, v.polarity, np.arange(D) * 2.0, v.data[:, 1, 15]) for v in volumes),
        true_disparity=10.0, predicted_disparity=20.0,
    )  # fmt: skip
    story = ww.pixel_story(why, curves, logits_best_px=20.0, network_px=19.5)
    assert "true 10.0 px, predicted 20.0 px" in story and "- census: best 10 px, +0.0 from the truth" in story
    assert (
        "- head's logits: best 20 px, +10.0" in story and "**the cascade lost it**, on the discontinuity mask" in story
    )
    assert "before its left-right check: 19.5 px" in story
    rgb = why.class_rgb()
    assert tuple(rgb[1, 31]) == ww.CAUSE_COLORS[ww.CASCADE] and tuple(rgb[1, 0]) == (0, 0, 0)
