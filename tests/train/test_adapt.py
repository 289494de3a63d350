"""`mscv adapt`: a checkpoint adapted to pairs without ground truth, resumable, with its report."""

import json
from pathlib import Path

import torch

from mscv_viz.cli import main
from mscv_viz.model.checkpoint import model_from_checkpoint, read_checkpoint

from .test_trainer import _unlabeled_manifest

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "mscv_viz" / "weights" / "mscvnet.pt"


def test_adapt_writes_weights_that_load_and_a_before_after_report(tmp_path, capsys):
    manifest = _unlabeled_manifest(tmp_path)
    out = tmp_path / "adapted"
    args = ["adapt", str(manifest), "--out", str(out), "--weights", str(SHIPPED), "--steps", "2",
            "--batch-size", "2", "--crop", "64x192", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert len(report["before"]) == len(report["after"]) == 2
    assert all(0 < r["photometric"] < 1 for r in report["before"] + report["after"])
    assert "photometric before" in capsys.readouterr().out
    payload = read_checkpoint(out / "last.pt")
    train_config = payload["training"]["train_config"]
    assert payload["training"]["step"] == 2
    # the user's pairs are the real 60 % beside procedural scenes with ground truth (the anchor)
    assert train_config["data"] == "procedural" and train_config["real_fraction"] == 0.6
    assert train_config["head_ce_weight"] == 0.2
    # BatchNorm statistics are held (frozen_norm) only for a BatchNorm checkpoint; the shipped one is GroupNorm.
    assert payload["training"]["train_config"]["frozen_norm"] == (payload["config"]["norm"] == "batch")
    model, _ = model_from_checkpoint(out / "last.pt")  # loads like any checkpoint (the viewer's --weights)
    shipped, _ = model_from_checkpoint(SHIPPED)
    assert list(model.state_dict()) == list(shipped.state_dict())
    changed = [k for k, v in model.state_dict().items() if not torch.equal(v, shipped.state_dict()[k].float())]
    assert changed and not any("running_mean" in k for k in changed)
    # Resume continues the same run to a new total.
    assert main(args[:-3] + ["--steps", "3", "--resume", "--no-progress"]) == 0
    assert read_checkpoint(out / "last.pt")["training"]["step"] == 3


def test_adapt_refuses_untrained_weights(tmp_path, capsys):
    manifest = _unlabeled_manifest(tmp_path)
    assert main(["adapt", str(manifest), "--out", str(tmp_path / "o"), "--weights", "untrained"]) == 2
    assert "trained checkpoint" in capsys.readouterr().err


def test_the_report_reads_as_a_person_would():
    from mscv_viz.train.adapt import compare_reports

    before = [
        {"name": "k/000", "dataset": "kitti2015", "photometric": 0.1234, "d1_all": 12.0, "epe": 2.0},
        {"name": "k/001", "dataset": "kitti2015", "photometric": 0.2, "d1_all": 8.0, "epe": 1.0},
        {"name": "mine/0", "dataset": "pairs", "photometric": 0.3},
    ]
    after = [dict(r, photometric=r["photometric"] - 0.01) for r in before]
    after[0]["d1_all"], after[1]["d1_all"] = 10.5, 8.5
    text = compare_reports(before, after, seconds=462)
    assert "| k/000 | D1-all % | 12.00 | 10.50 | -1.50 | 0.1234 | 0.1134 |" in text
    assert "| mine/0 | no ground truth | - | - | - | 0.3000 | 0.2900 |" in text
    assert "| kitti2015 | 2 | D1-all % | 10.00 | 9.50 | -0.50 |" in text  # the dataset's mean
    assert "Adaptation took 7.7 min" in text and "e+" not in text
