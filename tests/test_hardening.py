"""Bad input gets exit code 2 and one line on stderr naming the file; good-but-odd input works."""

import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from mscv_viz import resources
from mscv_viz.cli import main
from mscv_viz.config import PRESETS
from mscv_viz.errors import InputError
from mscv_viz.model.checkpoint import save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet

SAMPLE = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015" / "training"


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    for sub, name in (("image_2", "left.png"), ("image_3", "right.png")):
        cv2.imwrite(str(d / name), cv2.imread(str(SAMPLE / sub / "000000_10.png"))[200:264, 500:628])
    return d


def run_cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("mscv: error")]
    return code, lines, err


def assert_refused(args, capsys, *fragments):
    code, lines, err = run_cli(args, capsys)
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def predict_args(pair, left=None, right=None, out=None, extra=()):
    return [
        "predict",
        "--left",
        str(left or pair / "left.png"),
        "--right",
        str(right or pair / "right.png"),
        "--output",
        str(out or pair / "out.pfm"),
        *extra,
    ]


def test_unreadable_images_are_refused(pair, tmp_path, capsys):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.png"
    truncated.write_bytes((pair / "left.png").read_bytes()[:200])
    text = tmp_path / "notes.png"
    text.write_text("hello, not an image")
    for bad in (empty, truncated, text, tmp_path / "missing.png"):
        assert_refused(
            predict_args(pair, left=bad, out=tmp_path / "o.pfm", extra=("--method", "sgbm")), capsys, bad.name
        )
    assert not list(tmp_path.glob("o.pfm*")) and not list(tmp_path.glob(".o.pfm*"))


def test_too_small_and_too_large(pair, tmp_path, capsys, monkeypatch):
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((8, 8, 3), np.uint8))
    assert_refused(
        predict_args(pair, left=tiny, right=tiny, out=tmp_path / "o.pfm", extra=("--weights", "untrained")),
        capsys,
        "tiny.png",
        "at least 16x16",
    )
    # 64 x 128 px at resources.BYTES_PER_PIXEL: about 6 MB; at half the size a quarter of it fits
    monkeypatch.setattr(resources, "available_bytes", lambda: 1_500_000)
    assert_refused(
        predict_args(pair, out=tmp_path / "o.pfm", extra=("--weights", "untrained")),
        capsys,
        "left.png",
        "needs about 5.7 MB",
        "run it at --scale 0.5 (about 1.4 MB) or use --method sgbm",
    )
    assert main(predict_args(pair, out=tmp_path / "o.pfm", extra=("--weights", "untrained", "--scale", "0.5"))) == 0
    monkeypatch.setattr(resources, "available_bytes", lambda: 360_000)  # the suggestion is of the pair as given
    code, lines, err = run_cli(predict_args(pair, extra=("--weights", "untrained", "--scale", "0.5")), capsys)
    assert code == 2 and "image at scale 0.5 is 64x32: " in lines[0] and "--scale 0.25 (about" in lines[0], err


def test_the_memory_estimate_follows_the_measured_rate():
    # Measured (docs/range.md): a 2872 x 1984 pair (5.7 Mpx) peaked at 2.8 GB for the thin light
    # network and 3.1 GB for the full one; the estimate keeps a margin without doubling it.
    assert 3.1e9 < resources.estimate_bytes(1984, 2872) < 5.6e9
    assert resources.estimate_bytes(6000, 9000) < 40e9  # not the 125.7 GiB it once claimed
    assert resources.fitting_scale(100, 25) == 0.5 and resources.fitting_scale(100, 24) == 0.45
    assert resources.fitting_scale(10_000, 1) == 0.0
    with pytest.MonkeyPatch.context() as m:  # the stages (the viewer, mscv stages) have no --scale
        m.setattr(resources, "available_bytes", lambda: 1_500_000)
        with pytest.raises(InputError, match=r"at 0\.5 of its size it fits \(about 1\.4 MB\): resize or crop it"):
            resources.check_memory(64, 90, stages=True)


def test_bad_ground_truth_files(pair, tmp_path, capsys):
    args = [
        "stages",
        "--left",
        str(pair / "left.png"),
        "--right",
        str(pair / "right.png"),
        "--output",
        str(tmp_path / "s.npz"),
        "--weights",
        "untrained",
        "--gt",
    ]
    bad_header = tmp_path / "bad.pfm"
    bad_header.write_bytes(b"P7\n128 64\n-1.0\n" + b"\0" * 128 * 64 * 4)
    short = tmp_path / "short.pfm"
    short.write_bytes(b"Pf\n128 64\n-1.0\n" + b"\0" * 100)
    nan = tmp_path / "nan.pfm"
    nan.write_bytes(b"Pf\n128 64\n-1.0\n" + struct.pack("<f", float("nan")) * 128 * 64)
    eight_bit = tmp_path / "eight.png"
    cv2.imwrite(str(eight_bit), np.full((64, 128), 7, np.uint8))
    for bad in (bad_header, short, nan, eight_bit):
        assert_refused(args + [str(bad)], capsys, bad.name)
    assert not (tmp_path / "s.npz").exists()


def test_checkpoints_corrupt_or_for_another_config(pair, tmp_path, capsys):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x80\x04garbage")
    assert_refused(predict_args(pair, out=tmp_path / "o.pfm", extra=("--weights", str(corrupt))), capsys, "corrupt.pt")
    ckpt = save_checkpoint(tmp_path / "other.pt", MSCVNet(PRESETS["mscvnet"]))
    payload = torch.load(ckpt, weights_only=False)
    payload["config"]["num_hourglass"] = 1  # weights of a two-hourglass net under a one-hourglass config
    torch.save(payload, ckpt)
    assert_refused(
        predict_args(pair, out=tmp_path / "o.pfm", extra=("--weights", str(ckpt))),
        capsys,
        "other.pt",
        "unexpected",
    )


def test_dataset_layout_and_manifest(tmp_path, capsys):
    (tmp_path / "wrong" / "images").mkdir(parents=True)
    assert_refused(
        ["eval", "--dataset", "kitti2015", "--root", str(tmp_path / "wrong"), "--method", "sgbm"],
        capsys,
        "image_2",
    )
    manifest = tmp_path / "pairs.csv"
    manifest.write_text("left,disparity\na.png,b.png\n")
    assert_refused(["eval", "--dataset", "pairs", "--root", str(manifest), "--method", "sgbm"], capsys, "right")


def test_debug_shows_the_traceback(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mscv_viz",
            "--debug",
            "predict",
            "--left",
            str(tmp_path / "no.png"),
            "--right",
            str(tmp_path / "no.png"),
            "--output",
            str(tmp_path / "o.pfm"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_odd_inputs_work(pair, tmp_path, capsys):
    left, right = cv2.imread(str(pair / "left.png")), cv2.imread(str(pair / "right.png"))
    cases = {
        "gray": (cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(right, cv2.COLOR_BGR2GRAY), ".png"),
        "rgba": (cv2.cvtColor(left, cv2.COLOR_BGR2BGRA), cv2.cvtColor(right, cv2.COLOR_BGR2BGRA), ".png"),
        "16bit": (left.astype(np.uint16) * 257, right.astype(np.uint16) * 257, ".png"),
        "jpeg": (left, right, ".jpg"),
        "odd": (left[:37, :99], right[:37, :99], ".png"),
    }
    for name, (lft, rgt, suffix) in cases.items():
        lp, rp = tmp_path / f"{name}_l{suffix}", tmp_path / f"{name}_r{suffix}"
        cv2.imwrite(str(lp), lft)
        cv2.imwrite(str(rp), rgt)
        out = tmp_path / f"{name}.npy"
        assert main(predict_args(None, left=lp, right=rp, out=out, extra=("--weights", "untrained"))) == 0, name
        assert np.load(out).shape == lft.shape[:2]
