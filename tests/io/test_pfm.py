import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mscv_viz.errors import InputError, MscvError
from mscv_viz.io.pfm import read_pfm, write_pfm
from tests.sample_layouts import SCENEFLOW_FRAMES, SCENEFLOW_ROWS, crop


def _write(path: Path, header: bytes, values, fmt="<") -> Path:
    path.write_bytes(header + struct.pack(f"{fmt}{len(values)}f", *values))
    return path


def test_rows_are_flipped_to_top_down_little_endian(tmp_path):
    path = _write(tmp_path / "a.pfm", b"Pf\n3 2\n-1.0\n", [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(read_pfm(path), [[4, 5, 6], [1, 2, 3]])


def test_positive_scale_means_big_endian(tmp_path):
    path = _write(tmp_path / "b.pfm", b"Pf\n2 1\n1.0\n", [1.5, -2.25], fmt=">")
    out = read_pfm(path)
    assert out.dtype == np.float32 and out.shape == (1, 2)
    np.testing.assert_array_equal(out, [[1.5, -2.25]])


def test_colour_pfm_and_trailing_spaces(tmp_path):
    path = _write(tmp_path / "c.pfm", b"PF\n1 2 \n-1.0\n", [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(read_pfm(path), [[[4, 5, 6]], [[1, 2, 3]]])


@pytest.mark.parametrize("shape", [(4, 7), (3, 5, 3)])
def test_round_trip(tmp_path, shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    write_pfm(tmp_path / "r.pfm", array)
    np.testing.assert_array_equal(read_pfm(tmp_path / "r.pfm"), array)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"XX\n3 2\n-1.0\n", "bad PFM header 'XX' (expected 'PF' or 'Pf')"),
        (b"Pf\n3\n-1.0\n", "bad PFM dimensions line '3'"),
        (b"Pf\n3 0\n-1.0\n", "bad PFM dimensions line '3 0'"),
        (b"Pf\nthree two\n-1.0\n", "bad PFM dimensions line"),
        (b"Pf\n3 2\nabc\n", "bad PFM scale 'abc'"),
        (b"Pf\n3 2\n0\n", "bad PFM scale '0'"),
        (b"Pf\n3 2\n-1.0\n" + b"\0" * 23, "wrong byte count: 3x2x1 float32 needs 24 bytes of data, found 23"),
        (b"Pf", "bad PFM header"),
        (b"", "empty file"),
    ],
)
def test_malformed_files(tmp_path, content, message):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        read_pfm(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


def test_non_finite_values_need_permission(tmp_path):
    path = _write(tmp_path / "inf.pfm", b"Pf\n2 1\n-1.0\n", [np.inf, 1.0])
    with pytest.raises(InputError, match="1 non-finite"):
        read_pfm(path)
    assert np.isinf(read_pfm(path, allow_nonfinite=True)[0, 0])


def test_write_refuses_bad_shape(tmp_path):
    with pytest.raises(InputError, match="shape"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


def test_flyingthings_pfms(sample_data):
    """Scene Flow's own PFMs (rows bottom-up, little endian) of densified KITTI crops: where the
    KITTI ground truth has a value, the PFM holds exactly it, in top-down rows."""
    disparity = sample_data / "sceneflow" / "FlyingThings3D" / "disparity"
    assert len(list(disparity.rglob("*.pfm"))) == 4
    for frame, x0 in SCENEFLOW_FRAMES.items():
        folder, number = frame.rsplit("/", 1)
        disp = read_pfm(disparity / folder / "left" / f"{number}.pfm")
        assert disp.shape == (192, 480) and disp.dtype == np.float32 and (disp > 0).all()
        gt = crop(SCENEFLOW_ROWS, slice(x0, x0 + 480))[2]
        np.testing.assert_array_equal(disp[gt > 0], gt[gt > 0] / 256.0)


VALID = b"Pf\n3 2\n-1.0\n" + np.arange(6, dtype="<f4").tobytes()


def _check(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "f.pfm"
        path.write_bytes(content)
        try:
            out = read_pfm(path)
        except MscvError:
            return
        assert out.dtype == np.float32 and out.ndim in (2, 3)


@settings(max_examples=60, deadline=None, database=None)
@given(st.binary(max_size=64))
def test_fuzz_random_bytes(content):
    _check(content)


@settings(max_examples=80, deadline=None, database=None)
@given(st.integers(0, len(VALID) - 1), st.binary(min_size=0, max_size=4), st.integers(0, 3))
def test_fuzz_mutated_valid_file(position, patch, cut):
    _check(VALID[:position] + patch + VALID[position + len(patch) :][: len(VALID) - cut])
