import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mscv_viz.datasets.manifest import PairsManifest
from mscv_viz.errors import InputError, MscvError
from tests.datasets.conftest import write_rgb


def test_relative_and_absolute_paths(sample_data, kitti_sample, tmp_path):
    write_rgb(tmp_path / "pairs" / "a_left.png")
    write_rgb(tmp_path / "pairs" / "a_right.png", seed=1)
    cones = sample_data / "middlebury2003" / "kitti"
    calib = kitti_sample / "training" / "calib_cam_to_cam" / "000000.txt"
    (tmp_path / "list.csv").write_text(
        "left, right ,disparity,scale,calib\n"
        "pairs/a_left.png,pairs/a_right.png,,,\n"
        f"{cones / 'im2.png'},{cones / 'im6.png'},{cones / 'disp2.png'},4,{calib}\n"
    )
    manifest = PairsManifest(tmp_path / "list.csv")
    assert manifest.name == "pairs" and len(manifest) == 2
    assert manifest.names[0] == "pairs/a_left"
    first, second = manifest[0], manifest[1]
    assert first.disparity is None and first.calib is None and first.left.shape == (6, 8, 3)
    assert np.nanmax(second.disparity) == 63.75 and second.calib.focal_px == pytest.approx(721.5377)
    assert second.meta["line"] == 3


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("left,disparity\na.png,b.png\n", "header needs columns 'left,right'"),
        ("left,right\n", "no pairs listed"),
        ("left,right\nnone.png,r.png\n", "line 2: left file 'none.png' not found"),
        ("left,right\n,r.png\n", "line 2: empty 'left' column"),
        ("left,right,scale\nl.png,l.png,-2\n", "line 2: scale must be a positive number, got '-2'"),
        ("left,right,disparity\nl.png,l.png,d.pfm\n", "line 2: disparity file 'd.pfm' not found"),
    ],
)
def test_bad_manifests(tmp_path, text, message):
    write_rgb(tmp_path / "l.png")
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(InputError, match=message) as info:
        PairsManifest(tmp_path / "m.csv")
    assert str(info.value).startswith(str(tmp_path / "m.csv"))


def _check(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        write_rgb(Path(folder) / "l.png")
        path = Path(folder) / "m.csv"
        path.write_bytes(content)
        try:
            manifest = PairsManifest(path)
        except MscvError:
            return
        assert len(manifest) >= 1


@settings(max_examples=50, deadline=None, database=None)
@given(st.binary(max_size=80))
def test_fuzz_random_bytes(content):
    _check(content)


VALID = "left,right,scale\nl.png,l.png,1\n"


@settings(max_examples=60, deadline=None, database=None)
@given(st.integers(0, len(VALID)), st.text(max_size=3))
def test_fuzz_mutated_valid_manifest(position, patch):
    _check((VALID[:position] + patch + VALID[position + len(patch) :]).encode("utf-8", "surrogatepass"))
