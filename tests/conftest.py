"""Shared fixtures: `shared_data`, the real stereo samples in <repo>/../shared/data."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """<repo>/../shared/data (KITTI 2015/2012, FlyingThings3D, Middlebury cones and Aloe); skips if absent."""
    path = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()
    if not path.is_dir():
        pytest.skip(f"shared sample data not found at {path}")
    return path
