"""Comparing two methods: the who-is-right map on hand-made cases, the sort order, the specs and the CLI."""

import json

import numpy as np
import pytest

from mscv_viz.cli import main
from mscv_viz.comparison import (
    BOTH_RIGHT,
    NEITHER_RIGHT,
    NO_GROUND_TRUTH,
    ONLY_A_RIGHT,
    ONLY_B_RIGHT,
    ComparisonTable,
    MethodSpec,
    compare_dataset,
    parse_compare,
    parse_method_spec,
    pixel_errors,
    score_pair,
    who_is_right,
)
from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import InputError


def _sample(gt: np.ndarray, name: str = "hand") -> StereoSample:
    image = np.zeros((*gt.shape, 3), np.uint8)
    return StereoSample(name=name, left=image, right=image, disparity=gt)


def test_who_is_right_on_a_hand_made_kitti_case():
    # one row, five pixels: no ground truth, both right, only A right, only B right, neither
    gt = np.array([[0.0, 100.0, 100.0, 100.0, 100.0]], np.float32)  # KITTI: 0 = no ground truth
    a = np.array([[7.0, 101.0, 103.0, 108.0, 120.0]], np.float32)  # errors -, 1, 3, 8, 20
    b = np.array([[7.0, 99.0, 110.0, 104.0, 80.0]], np.float32)  # errors -, 1, 10, 4, 20
    sample = _sample(gt)
    has_gt, wrong_a = pixel_errors("kitti2015", a, sample)
    _, wrong_b = pixel_errors("kitti2015", b, sample)
    # D1 needs > 3 px *and* > 5 %: 8 px on 100 is wrong, 4 px on 100 is right (4 %), 3 px is right
    assert wrong_a.tolist() == [[False, False, False, True, True]]
    assert wrong_b.tolist() == [[False, False, True, False, True]]
    who = who_is_right(has_gt, wrong_a, wrong_b)
    assert who.tolist() == [[NO_GROUND_TRUTH, BOTH_RIGHT, ONLY_A_RIGHT, ONLY_B_RIGHT, NEITHER_RIGHT]]


def test_each_family_uses_its_own_error_rule():
    gt = np.array([[10.0, 10.0, np.inf]], np.float32)
    pred = np.array([[12.5, 13.5, 10.0]], np.float32)  # errors 2.5, 3.5, (no ground truth)
    has_gt, wrong = pixel_errors("middlebury2014", pred, _sample(gt))  # bad-2, inf = no ground truth
    assert has_gt.tolist() == [[True, True, False]] and wrong.tolist() == [[True, True, False]]
    _, wrong = pixel_errors("kitti2012", pred, _sample(np.array([[10.0, 10.0, 0.0]], np.float32)))
    assert wrong.tolist() == [[False, True, False]]  # Out-3: > 3 px, no relative term
    has_gt, wrong = pixel_errors("sceneflow", pred, _sample(np.array([[10.0, 10.0, 200.0]], np.float32)))
    assert has_gt.tolist() == [[True, True, False]] and wrong.tolist() == [[False, True, False]]  # >= 192 px out


class _Pairs:
    def __init__(self, samples):
        self.samples = samples

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]


def test_pairs_where_b_got_worse_come_first():
    gt = np.full((8, 8), 50.0, np.float32)
    samples = [_sample(gt, "b-better"), _sample(gt, "b-much-worse"), _sample(gt, "b-worse")]
    b_errors = {"b-better": 0.0, "b-much-worse": 20.0, "b-worse": 10.0}
    a = lambda left, right: np.full(left.shape[:2], 55.0, np.float32)  # noqa: E731 - 5 px off: all wrong
    order = iter(["b-better", "b-much-worse", "b-worse"])

    def b(left, right):
        err = b_errors[next(order)]
        out = np.full(left.shape[:2], 50.0, np.float32)
        out[: int(err) // 4] = 99.0  # rows of outliers: 0, 5 and 2 of 8
        return out

    rows, summary = compare_dataset("kitti2015", _Pairs(samples), a, b, progress=False)
    assert [r["name"] for r in rows] == ["b-much-worse", "b-worse", "b-better"]
    assert rows[0]["difference"] == pytest.approx(5 / 8 * 100 - 100)
    assert rows[-1]["only B right"] == pytest.approx(100.0) and rows[-1]["only A right"] == 0.0
    assert summary["metric"] == "d1_all" and summary["a"]["d1_all"] == pytest.approx(100.0)
    assert summary["difference"] == pytest.approx(summary["b"]["d1_all"] - 100.0)


def test_the_table_as_markdown_puts_b_s_losses_first():
    gt = np.full((4, 4), 50.0, np.float32)
    table = ComparisonTable("kitti2015")
    for name, b in (("same", 50.0), ("b-worse", 60.0)):
        table.add(score_pair("kitti2015", _sample(gt, name), np.full((4, 4), 50.0, np.float32), np.full((4, 4), b)))
    lines = table.markdown("old", "new").splitlines()
    assert lines[0].startswith("**A = old, B = new**: d1_all per pair")
    assert lines[4].startswith("| b-worse | 0.000 | 100.000 | 100.000 | 100.000 | 0.000 | 0.000 | 0.000 |")
    assert lines[5].startswith("| same |") and lines[-1].startswith("| **summary** | 0.000 | 50.000 | 50.000 |")


def test_method_specs(tmp_path):
    assert parse_method_spec("sgbm") == MethodSpec("sgbm", "sgbm")
    assert parse_method_spec("untrained") == MethodSpec("untrained", "mscvnet", "untrained")
    spec = "mscvnet@mscvnet-lite-thin"
    assert parse_method_spec(spec) == MethodSpec(spec, "mscvnet", "mscvnet-lite-thin")
    checkpoint = tmp_path / "adapted.pt"
    checkpoint.write_bytes(b"")
    assert parse_method_spec(str(checkpoint)) == MethodSpec(str(checkpoint), "mscvnet", str(checkpoint))
    with pytest.raises(InputError, match="neither a method"):
        parse_method_spec("sgm")
    with pytest.raises(InputError, match="network method before the @"):
        parse_method_spec("sgbm@untrained")
    with pytest.raises(InputError, match="two methods as A,B"):
        parse_compare("sgbm")
    with pytest.raises(InputError, match="the same"):
        parse_compare("sgbm, sgbm")


def test_eval_compare_prints_and_writes_the_sorted_table(sample_data, tmp_path, capsys):
    out = tmp_path / "cmp.json"
    root = sample_data / "kitti2015"
    assert main(["eval", "--dataset", "kitti2015", "--root", str(root), "--compare", "sgbm,sgbm-filtered",
                 "--json", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "A = sgbm, B = sgbm-filtered" in text and "only A right" in text and "summary" in text
    report = json.loads(out.read_text())
    diffs = [r["difference"] for r in report["pairs"]]
    assert len(diffs) == 2 and diffs == sorted(diffs, reverse=True)
    for r in report["pairs"]:
        shares = [r[k] for k in ("both right", "only A right", "only B right", "neither right")]
        assert sum(shares) == pytest.approx(100.0)
    assert report["summary"]["difference"] == pytest.approx(
        report["summary"]["b"]["d1_all"] - report["summary"]["a"]["d1_all"]
    )


def test_eval_compare_refuses_a_bad_spec_in_one_line(sample_data, capsys):
    root = str(sample_data / "kitti2015")
    assert main(["eval", "--dataset", "kitti2015", "--root", root, "--compare", "sgbm,nope"]) == 2
    assert "'nope' is neither a method" in capsys.readouterr().err
