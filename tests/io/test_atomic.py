import os

import pytest

from mscv_viz.errors import InputError
from mscv_viz.io.atomic import atomic_path, atomic_write


def test_atomic_write_replaces_on_success(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with atomic_write(target, "w") as f:
        f.write("new")
        assert target.read_text() == "old"  # not visible before the block ends
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_write(target) as f:
        f.write(b"partial")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_atomic_path_same_folder_and_suffix_then_renamed(tmp_path):
    target = tmp_path / "image.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp != target
        tmp.write_bytes(b"data")
    assert target.read_bytes() == b"data" and not tmp.exists()
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_path_deletes_temporary_on_error(tmp_path):
    with pytest.raises(ValueError), atomic_path(tmp_path / "x.npy") as tmp:
        tmp.write_bytes(b"data")
        raise ValueError
    assert list(tmp_path.iterdir()) == []


def test_missing_folder_is_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot write"), atomic_write(tmp_path / "nope" / "x.bin"):
        pass
