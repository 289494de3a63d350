"""Rerun's native viewer, headless, on Mesa's lavapipe: every tab of the default blueprint is
drawn and looks like something (skipped with the reason where no Vulkan driver is installed)."""

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.rerun_sink import build_blueprint
from tests.sinks.rerun_screenshots import HeadlessViewer, screenshot_tabs, vulkan_driver

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        vulkan_driver() is None,
        reason="needs a Vulkan driver for the headless native viewer: apt-get install mesa-vulkan-drivers",
    ),
]


def test_every_tab_is_drawn(tmp_path):
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    frame = Pipeline(ViewerOptions(method="sgbm")).run(crop_sample(sample, 160, 480), "kitti2015")
    folder = Path(os.environ.get("MSCV_SCREENSHOTS") or tmp_path) / "rerun"
    with HeadlessViewer((1280, 800)) as viewer:
        paths = screenshot_tabs(viewer, [frame], folder)
    tabs = [t.name for t in build_blueprint(frame).root_container.contents]
    assert len(paths) == len(tabs) and "Mask" in tabs and "Cost curves" in tabs
    images = [cv2.imread(str(p)) for p in paths]
    for path, image in zip(paths, images):
        assert image is not None and image.std() > 8, f"{path.name} is blank"
        assert len(np.unique(image.reshape(-1, 3) // 16, axis=0)) > 40, f"{path.name} shows almost nothing"
    for a, b in zip(images, images[1:]):  # each tab shows something of its own
        assert a.shape != b.shape or (np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 24).mean() > 0.05
