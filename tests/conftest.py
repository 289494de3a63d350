"""Shared fixtures: the bundled KITTI 2015 sample, and that pair re-cut into every dataset layout."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sample_layouts import KITTI_SAMPLE, write_sample_layouts


@pytest.fixture(autouse=True)
def _onednn_isa_as_it_was(monkeypatch):
    """`mscv train` / `mscv adapt` cap oneDNN through ONEDNN_MAX_CPU_ISA on AMD AVX-512 CPUs
    (hardware.cap_onednn_for_training); a test that runs them must not pass the cap on to the
    subprocesses of later tests, whose kernels would then differ from this process's."""
    import os

    if "ONEDNN_MAX_CPU_ISA" in os.environ:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", os.environ["ONEDNN_MAX_CPU_ISA"])
    else:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "unset")
        monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")  # recorded as absent: restored absent


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """mscv_viz/samples/kitti2015: pair 000000_10 with occ / noc ground truth and calibration (read-only)."""
    return KITTI_SAMPLE


@pytest.fixture(scope="session")
def sample_data(tmp_path_factory) -> Path:
    """A folder of real pairs in the KITTI 2015 / 2012, Scene Flow and Middlebury 2003 / 2006 layouts,
    all cut from the bundled pair (see tests/sample_layouts.py)."""
    return write_sample_layouts(tmp_path_factory.mktemp("sample_data"))
