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
        unrefined_wrong=kw.get("unrefined_wrong"),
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


def test_refinement_is_told_apart_from_regression():
    """The logits' best bin is the truth's (rule 8's case): with the disparity before the
    refinement right, the refinement made it wrong; with it wrong too, the read-out did."""
    right_before = np.zeros((H, W), bool)
    assert _cause_at(logits_at=10.0, census_at=10.0, corr_at=10.0) == "regression"
    assert _cause_at(logits_at=10.0, census_at=10.0, corr_at=10.0, unrefined_wrong=right_before) == "refinement"
    assert _cause_at(logits_at=10.0, census_at=10.0, corr_at=10.0, unrefined_wrong=~right_before) == "regression"
    # After post-processing: a network whose own disparity was right is the check's or fill's doing.
    assert _cause_at(network_wrong=np.zeros((H, W), bool), unrefined_wrong=right_before) == "post-processing"
    # Before the volumes: the refinement is blamed only where the disparity it was given was right.
    assert _cause_at(census_at=20.0, corr_at=20.0, unrefined_wrong=right_before) == "refinement"


def _why(noc=None, right=None, unrefined_wrong=None, mask=None):
    gt, volumes, logits = _case()
    wrong = np.zeros((H, W), bool)
    wrong[1, 30] = True
    return ww.why_wrong(
        wrong, gt, volumes, np.ones((H, W), bool), logits, 2 * D,
        ground_truth_noc=noc, ground_truth_right=right, unrefined_wrong=unrefined_wrong, mask=mask,
    )  # fmt: skip


def test_occlusion_is_not_testable_without_a_mask_or_the_right_views_truth():
    untested = _why()
    assert not untested.occlusion_tested and untested.untested() == ("occluded",)
    md = ww.why_markdown(untested, "kitti2015")
    assert "| occluded | not testable | not testable | - |" in md and "not testable on this pair" in md
    assert "| occluded | 0 |" not in md
    tested = _why(noc=np.full((H, W), 10.0, np.float32))
    assert tested.occlusion_tested and tested.untested() == ()
    assert "| occluded | 0 | 0.0 % |" in ww.why_markdown(tested, "kitti2015")
    assert _why(right=np.full((H, W), 10.0, np.float32)).occlusion_tested


def test_summaries_list_the_refinement_cause_only_for_a_refining_network():
    plain, refining = _why(), _why(unrefined_wrong=np.ones((H, W), bool))
    assert "refinement" not in plain.shown_causes() and "refinement" in refining.shown_causes()
    assert "| refinement |" not in ww.why_markdown(plain, "eth3d")
    assert "refinement (its disparity" not in ww.why_markdown(plain, "eth3d")
    assert "refinement (its disparity" in ww.why_markdown(refining, "eth3d")
    assert "| refinement | 0 |" in ww.why_markdown(refining, "eth3d")
    pink = ww.CAUSE_COLORS[ww.REFINEMENT]
    has_swatch = [
        bool((key == pink).all(axis=2).any()) for key in (ww.why_key(400, c) for c in (plain.shown_causes(), ww.CAUSES))
    ]
    assert has_swatch == [False, True]


def test_the_dataset_table_says_not_testable_and_names_the_pairs():
    from mscv_viz.attribution import PairWhy, WhyTally, why_table

    tally = WhyTally("kitti2015")
    for name, noc in (("000000_10", np.full((H, W), 10.0, np.float32)), ("000001_10", None)):
        tally.add(PairWhy(name, np.zeros((H, W)), np.zeros((H, W)), _why(noc=noc), [], None))
    report = tally.report()
    assert report["occlusion_untested_pairs"] == ["000001_10"] and report["pairs"][1]["occlusion"] == "not testable"
    table = why_table(report)
    assert "Occlusion is not testable on 1 of 2 pairs (000001_10)" in table and "| refinement |" not in table
    only_untested = WhyTally("kitti2015")
    only_untested.add(PairWhy("000001_10", np.zeros((H, W)), np.zeros((H, W)), _why(), [], None))
    assert "| occluded | not testable | - |" in why_table(only_untested.report())


def test_a_refining_network_is_read_before_and_after_its_refinement():
    """network_why on a network with `config.refinement` (its residual made nonzero): the causes
    read the disparity before the refinement, and `refinement_maps` gives both stages."""
    import torch

    refine = pytest.importorskip("mscv_viz.train.refine", reason="the refinement's training module")
    from mscv_viz.accel import accelerate
    from mscv_viz.attribution import network_why
    from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
    from mscv_viz.datasets.crop import crop_sample
    from mscv_viz.diagnostics.frame import refinement_maps
    from mscv_viz.inference import run_model

    torch.manual_seed(0)
    net = refine.refined_network("mscvnet-lite-thin")
    torch.nn.init.normal_(net.refine.out.weight, std=0.01)
    model = accelerate(net)
    sample = crop_sample(open_dataset("kitti2015", SAMPLE_ROOT)[0], 96, 256)
    result = network_why(model, sample, "kitti2015")
    assert result.why.refinement_tested and "refinement" in result.why.shown_causes()
    out = run_model(model, sample.left, sample.right, return_stages=True)
    maps = refinement_maps(out.stages, sample.shape)
    assert set(maps) == {"unrefined_disparity", "refinement_residual"}
    assert maps["unrefined_disparity"].shape == sample.shape and np.abs(maps["refinement_residual"]).max() > 0
    np.testing.assert_allclose(
        maps["unrefined_disparity"] + maps["refinement_residual"], out.disparity[0, 0].numpy(), atol=1e-3
    )


def test_on_the_mask_is_not_testable_where_the_mask_is_empty():
    marked = np.zeros((H, W), bool)
    marked[1, 30] = True
    tested = _why(noc=np.full((H, W), 10.0, np.float32), mask=marked)
    assert tested.mask_tested and "| no volume had it | 1 | 100.0 % | 100 % |" in ww.why_markdown(tested, "eth3d")
    empty = _why(noc=np.full((H, W), 10.0, np.float32), mask=np.zeros((H, W), bool))
    md = ww.why_markdown(empty, "eth3d")
    assert not empty.mask_tested and "| no volume had it | 1 | 100.0 % | not testable |" in md
    assert "| occluded | 0 | 0.0 % | not testable |" in md and '**"On the mask" is not testable on this pair**' in md
