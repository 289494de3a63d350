import logging

import numpy as np
import pytest

from mscv_viz.evaluation import VALIDATION_ROOT_ENV, default_validation_root, discover_datasets, evaluate_dataset


def test_validation_root_comes_only_from_the_environment(monkeypatch, tmp_path, caplog):
    monkeypatch.delenv(VALIDATION_ROOT_ENV, raising=False)
    assert default_validation_root() is None  # nothing guessed from where the checkout sits
    monkeypatch.setenv(VALIDATION_ROOT_ENV, str(tmp_path))
    assert default_validation_root() == tmp_path
    monkeypatch.setenv(VALIDATION_ROOT_ENV, str(tmp_path / "missing"))
    with caplog.at_level(logging.WARNING, logger="mscv_viz.evaluation"):
        assert default_validation_root() is None
    assert f"{VALIDATION_ROOT_ENV}={tmp_path / 'missing'} is not a folder" in caplog.text


def test_discover_and_score_a_folder_of_validation_pairs(sample_data):
    found = {label: (name, len(ds)) for label, name, ds in discover_datasets(sample_data)}
    assert found == {
        "kitti2015": ("kitti2015", 2),
        "kitti2012": ("kitti2012", 2),
        "middlebury2003": ("middlebury2014", 1),
        "middlebury2006-opencv": ("middlebury2014", 1),
        "sceneflow": ("sceneflow", 4),
    }
    _, _, kitti = discover_datasets(sample_data)[0]
    rows, summary = evaluate_dataset("kitti2015", kitti, predictions=lambda s: s.disparity, progress=False)
    assert [r["d1_all"] for r in rows] == [0.0, 0.0] and summary["pairs"] == 2
    rows, summary = evaluate_dataset("kitti2015", kitti, lambda left, right: np.zeros(left.shape[:2]), progress=False)
    assert summary["d1_all"] == pytest.approx(100.0)  # every KITTI ground truth here is >= 4.6 px
