"""Shared fixtures: the bundled KITTI 2015 sample, and that pair re-cut into every dataset layout."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sample_layouts import KITTI_SAMPLE, write_sample_layouts


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """mscv_viz/samples/kitti2015: pair 000000_10 with occ / noc ground truth and calibration (read-only)."""
    return KITTI_SAMPLE


@pytest.fixture(scope="session")
def sample_data(tmp_path_factory) -> Path:
    """A folder of real pairs in the KITTI 2015 / 2012, Scene Flow and Middlebury 2003 / 2006 layouts,
    all cut from the bundled pair (see tests/sample_layouts.py)."""
    return write_sample_layouts(tmp_path_factory.mktemp("sample_data"))
