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


def test_a_pair_that_cannot_be_read_is_left_out_and_named(sample_data, tmp_path, caplog):
    import shutil

    from mscv_viz.datasets import open_dataset
    from mscv_viz.errors import InputError

    for scene in ("broken", "good"):
        shutil.copytree(sample_data / "middlebury2006-opencv" / "kitti", tmp_path / scene)
    truth = tmp_path / "broken" / "kittiGT.png"
    truth.write_bytes(truth.read_bytes()[:300])  # truncated
    ds = open_dataset("middlebury2014", tmp_path)
    with caplog.at_level(logging.WARNING, logger="mscv_viz.evaluation"):
        rows, summary = evaluate_dataset("middlebury2014", ds, predictions=lambda s: s.disparity, progress=False)
    assert [r["name"] for r in rows] == ["middlebury2006/good"] and summary["pairs"] == 1
    assert summary["bad_2"] == 0.0
    [skipped] = summary["skipped"]
    assert skipped["name"] == "broken" and "kittiGT.png: truncated PNG" in skipped["error"]
    assert "broken: left out of the scores" in caplog.text
    shutil.rmtree(tmp_path / "good")
    with pytest.raises(InputError, match="no pair could be scored; the first: broken: .*truncated PNG"):
        evaluate_dataset("middlebury2014", open_dataset("middlebury2014", tmp_path), predictions=lambda s: s.disparity)


def test_each_pair_gets_its_range_and_name_when_asked(tmp_path):
    from mscv_viz.datasets import open_dataset
    from tests.datasets.test_middlebury import _scene_2014

    for scene, ndisp in (("Piano", 5), ("Wide", 8)):  # 8 px wide images
        _scene_2014(tmp_path / scene)
        calib = tmp_path / scene / "calib.txt"
        calib.write_text(calib.read_text().replace("ndisp=16", f"ndisp={ndisp}"))
    ds = open_dataset("middlebury2014", tmp_path)
    calls = []

    def method(left, right, **kwargs):
        calls.append(kwargs)
        return np.full(left.shape[:2], 3.5, np.float32)

    from mscv_viz.datasets.sample import sample_range

    evaluate_dataset("middlebury2014", ds, method, progress=False, pair_range=sample_range)
    assert calls == [
        {"max_disparity": 5.0, "name": "middlebury2014/Piano"},
        {"max_disparity": None, "name": "middlebury2014/Wide"},  # ndisp 8 = the width: no bound
    ]
    calls.clear()
    evaluate_dataset("middlebury2014", ds, method, progress=False)
    assert calls == [{}, {}]  # a plain (left, right) method as before
