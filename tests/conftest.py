"""Shared fixtures: the bundled KITTI 2015 sample, and that pair re-cut into every dataset layout."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sample_layouts import KITTI_SAMPLE, write_sample_layouts


@pytest.fixture(autouse=True)
def _onednn_left_alone(monkeypatch):
    """`mscv train` / `mscv adapt` cap oneDNN at AVX2 on AMD AVX-512 CPUs
    (hardware.cap_onednn_for_training, whose own tests check it). Run in the test process, the cap
    would hold it there for every later test, if set before its first oneDNN primitive, while
    their subprocesses ran AVX-512 kernels (the sigkill-resume test compares the two): the CLI
    leaves oneDNN alone in tests."""
    monkeypatch.setattr("mscv_viz.cli._cap_onednn_for_training", lambda: None)


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """mscv_viz/samples/kitti2015: pair 000000_10 with occ / noc ground truth and calibration (read-only)."""
    return KITTI_SAMPLE


@pytest.fixture(scope="session")
def sample_data(tmp_path_factory) -> Path:
    """A folder of real pairs in the KITTI 2015 / 2012, Scene Flow and Middlebury 2003 / 2006 layouts,
    all cut from the bundled pair (see tests/sample_layouts.py)."""
    return write_sample_layouts(tmp_path_factory.mktemp("sample_data"))
