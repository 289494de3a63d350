"""The `mscv` command line, run as a user would (in-process for speed, one real subprocess)."""

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from mscv_viz.cli import main
from mscv_viz.io.disparity import read_disparity
from mscv_viz.io.kitti_png import read_kitti_disparity, write_kitti_disparity
from mscv_viz.ops.discontinuity import discontinuity_mask

from .reference import census_transform, popcount24

SAMPLE = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015" / "training"


@pytest.fixture(scope="module")
def small_pair(tmp_path_factory):
    """The bundled KITTI pair cropped to 128 x 320 (left, right, occ ground truth)."""
    d = tmp_path_factory.mktemp("pair")
    box = (slice(200, 328), slice(500, 820))
    for sub, name in (("image_2", "left.png"), ("image_3", "right.png")):
        cv2.imwrite(str(d / name), cv2.imread(str(SAMPLE / sub / "000000_10.png"))[box])
    gt = read_kitti_disparity(SAMPLE / "disp_occ_0" / "000000_10.png")[box]
    write_kitti_disparity(d / "gt.png", gt)
    return d


def _pair_args(pair_dir) -> list[str]:
    return ["--left", str(pair_dir / "left.png"), "--right", str(pair_dir / "right.png")]


def test_predict_every_output_format(small_pair, tmp_path, capsys):
    for suffix in (".pfm", ".npy", ".png"):
        out = tmp_path / f"d{suffix}"
        args = ["predict", *_pair_args(small_pair), "--output", str(out), "--weights", "untrained"]
        assert main(args + (["--color", str(tmp_path / "c.png")] if suffix == ".png" else [])) == 0
        d = read_disparity(out)
        assert d.shape == (128, 320) and np.isfinite(d).all()
    colour = cv2.imread(str(tmp_path / "c.png"))
    from mscv_viz.diagnostics.colors import color_bar

    bar = color_bar(320, 0.0, 1.0, "turbo", "disparity (px)").shape[0]
    assert colour.shape == (128 + bar, 320, 3) and colour.std() > 0  # the image and its colour bar


def test_predict_color_with_a_fixed_range(small_pair, tmp_path):
    # The same disparity gets the same colour whichever method and image: SGBM and MSCVNet at 0..96.
    paths = {}
    for method in ("sgbm", "mscvnet"):
        paths[method] = tmp_path / f"{method}.png"
        args = ["predict", *_pair_args(small_pair), "--output", str(tmp_path / f"{method}.npy"), "--method", method]
        assert main(args + ["--color", str(paths[method]), "--color-range", "0,96"]) == 0
    bars = [cv2.imread(str(p))[128:] for p in paths.values()]
    np.testing.assert_array_equal(bars[0], bars[1])  # one key for both
    with pytest.raises(SystemExit):
        main(["predict", *_pair_args(small_pair), "--output", str(tmp_path / "x.npy"), "--color-range", "9,3"])


def test_predict_holes_leaves_the_left_right_check_failures_empty(small_pair, tmp_path):
    # The shipped model checks left-right consistency; --holes keeps what fails it empty.
    filled, holes = tmp_path / "filled.npy", tmp_path / "holes.npy"
    assert main(["predict", *_pair_args(small_pair), "--output", str(filled)]) == 0
    assert main(["predict", *_pair_args(small_pair), "--output", str(holes), "--holes"]) == 0
    filled, holes = np.load(filled), np.load(holes)
    empty = np.isnan(holes)
    assert np.isfinite(filled).all() and 0.01 < empty.mean() < 0.5
    assert empty[:, :10].mean() > 0.5  # the left border: the right camera does not see it
    np.testing.assert_array_equal(filled[~empty], holes[~empty])


def test_predict_at_half_scale(small_pair, tmp_path):
    # The speed knob: the network runs on a 160 x 64 pair and its disparity comes back at
    # 320 x 128 in full-resolution pixels, close to the full-scale prediction on the road.
    full, half = tmp_path / "full.npy", tmp_path / "half.npy"
    assert main(["predict", *_pair_args(small_pair), "--output", str(full)]) == 0
    assert main(["predict", *_pair_args(small_pair), "--output", str(half), "--scale", "0.5"]) == 0
    full, half = np.load(full), np.load(half)
    assert half.shape == full.shape == (128, 320) and np.isfinite(half).all()
    assert np.median(np.abs(half - full)[64:, 100:]) < 1.5
    assert main(["predict", *_pair_args(small_pair), "--output", str(half), "--scale", "0.05"]) == 2
    assert main(["predict", *_pair_args(small_pair), "--output", str(half), "--method", "sgbm", "--scale", "0.5"]) == 2


def test_predict_sgbm(small_pair, tmp_path):
    out = tmp_path / "sgbm.npy"
    assert main(["predict", *_pair_args(small_pair), "--output", str(out), "--method", "sgbm"]) == 0
    assert np.isnan(np.load(out)[:, :100]).all()  # SGBM cannot search the leftmost 192 columns


def test_stages_dump_matches_an_independent_computation(small_pair, tmp_path):
    out = tmp_path / "stages.npz"
    assert (
        main(
            [
                "stages",
                *_pair_args(small_pair),
                "--gt",
                str(small_pair / "gt.png"),
                "--output",
                str(out),
                "--weights",
                "untrained",
            ]
        )
        == 0
    )
    z = np.load(out)
    for key in (
        "census_cost_s2",
        "ad_u_cost_s2",
        "ad_v_cost_s2",
        "yuv_left_s2",
        "yuv_right_s2",
        "features_s2_left",
        "features_s4_right",
        "corr_s2",
        "corr_s4",
        "guidance_s2",
        "guidance_s16",
        "hourglass1_s4",
        "hourglass2_s2",
        "disparity",
        "discontinuity_mask",
        "error",
    ):
        assert key in z and z[key].dtype == np.float32, key
    assert z["census_cost_s2"].shape == (96, 64, 160) and z["corr_s4"].shape == (48, 32, 80)
    cl = census_transform(torch.from_numpy(z["yuv_left_s2"][None, :1]))
    cr = census_transform(torch.from_numpy(z["yuv_right_s2"][None, :1]))
    for d in (0, 17, 95):
        np.testing.assert_array_equal(
            z["census_cost_s2"][d, :, d:], popcount24(cl[..., d:] ^ cr[..., : 160 - d])[0].numpy()
        )
        np.testing.assert_allclose(
            z["ad_v_cost_s2"][d, :, d:],
            np.abs(z["yuv_left_s2"][2, :, d:] - z["yuv_right_s2"][2, :, : 160 - d]),
            atol=1e-6,
        )
        fl, fr = z["features_s2_left"], z["features_s2_right"]
        np.testing.assert_allclose(
            z["corr_s2"][d, :, d:], (fl[:, :, d:] * fr[:, :, : 160 - d]).mean(0), rtol=1e-4, atol=1e-5
        )
    gt = read_kitti_disparity(small_pair / "gt.png")
    np.testing.assert_array_equal(z["discontinuity_mask"], discontinuity_mask(torch.from_numpy(gt)).numpy())
    np.testing.assert_allclose(z["error"], z["disparity"][0] - gt, equal_nan=True)


def _d1_reference(pred, gt):
    """Independent KITTI 2015 D1 on pixels with ground truth (dense predictions: no interpolation)."""
    valid = np.isfinite(gt)
    err = np.abs(pred - gt)[valid]
    return (err > 3) & (err > 0.05 * gt[valid])


def test_eval_pred_dir_matches_independent_d1(tmp_path, capsys):
    import shutil

    root = tmp_path / "kitti"
    shutil.copytree(SAMPLE.parent, root)
    gt = read_kitti_disparity(root / "training" / "disp_occ_0" / "000000_10.png")
    rng = np.random.default_rng(0)
    pred = np.where(np.isfinite(gt), gt, 30.0) + rng.normal(0, 4, gt.shape).astype(np.float32)
    pred = np.clip(pred, 0.5, None)
    preds = tmp_path / "preds"
    preds.mkdir()
    write_kitti_disparity(preds / "000000_10.png", pred)
    pred_read = read_kitti_disparity(preds / "000000_10.png")
    outliers = _d1_reference(pred_read, gt)
    assert (
        main(
            [
                "eval",
                "--dataset",
                "kitti2015",
                "--root",
                str(root),
                "--pred-dir",
                str(preds),
                "--json",
                str(tmp_path / "m.json"),
            ]
        )
        == 0
    )
    import json

    summary = json.loads((tmp_path / "m.json").read_text())["summary"]
    assert abs(summary["d1_all"] - 100 * outliers.mean()) < 1e-6
    valid = np.isfinite(gt)
    assert (
        abs(json.loads((tmp_path / "m.json").read_text())["pairs"][0]["epe"] - np.abs(pred_read - gt)[valid].mean())
        < 1e-4
    )


def test_eval_goes_on_past_a_pair_it_cannot_read_and_names_it(sample_data, tmp_path, capsys):
    import json
    import shutil

    for scene in ("broken", "good"):
        shutil.copytree(sample_data / "middlebury2006-opencv" / "kitti", tmp_path / "m" / scene)
    (tmp_path / "m" / "broken" / "kittiR.jpg").write_bytes(b"not a JPEG")
    args = ["eval", "--dataset", "middlebury2014", "--root", str(tmp_path / "m"), "--method", "sgbm"]
    assert main(args + ["--json", str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "middlebury2006/good" in out and "left out (not scored): broken: " in out and "kittiR.jpg" in out
    report = json.loads((tmp_path / "m.json").read_text())
    assert [r["name"] for r in report["pairs"]] == ["middlebury2006/good"]
    assert [s["name"] for s in report["summary"]["skipped"]] == ["broken"]


def test_predict_follows_the_range_its_calib_txt_states_or_the_flag(small_pair, tmp_path, caplog):
    import logging
    import shutil

    scene = tmp_path / "Adirondack"
    scene.mkdir()
    shutil.copy(small_pair / "left.png", scene / "im0.png")
    shutil.copy(small_pair / "right.png", scene / "im1.png")
    calib = "cam0=[100 0 160; 0 100 64; 0 0 1]\nbaseline=100\nndisp={}\n"
    (scene / "calib.txt").write_text(calib.format(304))
    args = ["predict", "--left", str(scene / "im0.png"), "--right", str(scene / "im1.png")]
    args += ["--output", str(tmp_path / "d.pfm"), "--weights", "untrained"]
    with caplog.at_level(logging.INFO, logger="mscv_viz"):
        assert main(args) == 0
        assert f"Adirondack: disparity range 304 px (ndisp of {scene / 'calib.txt'})" in caplog.text
        scaled = "Adirondack: its disparities reach 304 px, past the network's 190 px: running it at 0.625 scale"
        assert f"{scaled} (200x80)" in caplog.text
        assert read_disparity(tmp_path / "d.pfm").shape == (128, 320)
        assert "wrote " in caplog.text and "(Adirondack, 320x128, mscvnet)" in caplog.text
        caplog.clear()
        assert main(args + ["--max-disparity", "150"]) == 0  # the flag over calib.txt: it fits
        assert "running it at" not in caplog.text
        (scene / "calib.txt").write_text(calib.format(320))  # ETH3D's way: ndisp = the width, no bound
        assert main(args) == 0
        assert "disparity range" not in caplog.text and "running it at" not in caplog.text
    with pytest.raises(SystemExit):
        main(args + ["--max-disparity", "-3"])


def test_a_method_with_a_fixed_range_says_a_wider_one_is_cut(small_pair, tmp_path, caplog):
    import logging

    args = ["predict", *_pair_args(small_pair), "--output", str(tmp_path / "d.npy"), "--method", "sgbm"]
    with caplog.at_level(logging.INFO, logger="mscv_viz"):
        assert main(args + ["--max-disparity", "250"]) == 0
        cut = f"{small_pair.name}: its disparities reach 250 px; sgbm searches 192: farther ones are cut"
        assert cut in caplog.text
        caplog.clear()
        assert main(args + ["--max-disparity", "150"]) == 0
        assert "cut" not in caplog.text


def test_predict_refuses_a_bad_output_before_the_network_runs(small_pair, tmp_path, monkeypatch, capsys):
    import mscv_viz.methods

    def never(*args, **kwargs):
        raise AssertionError("the method was built before --output was checked")

    monkeypatch.setattr(mscv_viz.methods, "get_method", never)
    (tmp_path / "d.pfm").mkdir()
    cases = [
        ([str(tmp_path / "missing" / "d.pfm")], f"folder {tmp_path / 'missing'} does not exist"),
        ([str(tmp_path / "d.tif")], "unknown disparity suffix '.tif'"),
        ([str(tmp_path / "d.pfm")], "is a folder"),
        ([str(tmp_path / "d.npy"), "--color", str(tmp_path / "c.jpg")], "--color writes a PNG"),
        ([str(tmp_path / "d.npy"), "--color", str(tmp_path / "no" / "c.png")], "does not exist"),
    ]
    for output, fragment in cases:
        assert main(["predict", *_pair_args(small_pair), "--output", *output]) == 2
        err = capsys.readouterr().err
        assert err.count("mscv: error") == 1 and fragment in err, err


def test_user_errors_exit_2_with_one_line(small_pair, tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((64, 64, 3), np.uint8))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mscv_viz",
            "predict",
            "--left",
            str(small_pair / "left.png"),
            "--right",
            str(small),
            "--output",
            str(tmp_path / "x.pfm"),
            "--method",
            "sgbm",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("mscv: error")]
    assert len(lines) == 1 and "small.png" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.pfm").exists()


def test_help_explains_every_command():
    for cmd in ("predict", "stages", "eval", "train"):
        proc = subprocess.run(
            [sys.executable, "-m", "mscv_viz", cmd, "--help"], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0 and "--" in proc.stdout


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present: --device cuda is valid here")
@pytest.mark.parametrize("command", ["predict", "app"])
def test_cuda_without_cuda_is_one_line_exit_2(command, small_pair, tmp_path, capsys):
    if command == "predict":
        code = main(["predict", *_pair_args(small_pair), "--output", str(tmp_path / "d.pfm"), "--device", "cuda"])
    else:
        from app import main as app_main

        code = app_main(["--device", "cuda", "--no-serve", "--rrd", str(tmp_path / "x.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "has no CUDA; use --device cpu" in err[0]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (runs wherever a GPU is visible)")
def test_predict_on_cuda_matches_the_cpu(small_pair, tmp_path):
    outs = {}
    for device in ("cpu", "cuda"):
        out = tmp_path / f"{device}.pfm"
        assert (
            main(["predict", *_pair_args(small_pair), "--output", str(out), "--device", device, "--precision", "fp32"])
            == 0
        )
        outs[device] = read_disparity(out)
    assert np.nanmean(np.abs(outs["cpu"] - outs["cuda"])) < 0.05


def test_train_flags_named_like_config_fields_reach_the_config(monkeypatch, tmp_path):
    import dataclasses

    import mscv_viz.train.trainer as trainer
    from mscv_viz.cli import TRAIN_CONFIG_FLAGS
    from mscv_viz.train.recipe import RECIPES

    seen = {}
    monkeypatch.setattr(trainer, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and out)
    default = RECIPES["synthetic-cpu"]
    values = {}
    for name in TRAIN_CONFIG_FLAGS:  # a value unlike the recipe's, of the field's type
        kind = type(getattr(default, name))
        values[name] = {int: 7, float: 0.25, str: "x"}[kind]
    argv = [a for name, v in values.items() for a in (f"--{name.replace('_', '-')}", str(v))]
    assert main(["train", "--out", str(tmp_path), *argv]) == 0
    assert {k: v for k, v in dataclasses.asdict(seen["cfg"]).items() if k in values} == values


def test_train_reinit_and_lr_scale_flags(monkeypatch, tmp_path):
    import mscv_viz.train.trainer as trainer

    seen = {}
    monkeypatch.setattr(trainer, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and out)
    args = ["train", "--recipe", "real-mix-cpu", "--out", str(tmp_path), "--reinit", "head.mix",
            "--reinit", "features.", "--lr-scale", "features.=5", "--unlabeled", "pairs.csv"]  # fmt: skip
    assert main(args) == 0
    cfg = seen["cfg"]
    assert cfg.reinit == ("head.mix", "features.") and cfg.lr_scales == {"features.": 5.0}
    assert cfg.unlabeled == ("pairs.csv",)


def test_train_no_reinit_keeps_every_weight_of_init_from(monkeypatch, tmp_path):
    import mscv_viz.train.trainer as trainer

    seen = {}
    monkeypatch.setattr(trainer, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and out)
    assert main(["train", "--recipe", "real-mix-cpu", "--out", str(tmp_path), "--no-reinit"]) == 0
    assert seen["cfg"].reinit == ()  # the recipe's ("features.",) is dropped
    seen.clear()
    assert main(["train", "--recipe", "real-mix-cpu", "--out", str(tmp_path)]) == 0
    assert seen["cfg"].reinit == ("features.",)


def test_eval_why_prints_and_writes_the_causes(tmp_path, capsys):
    import json

    from mscv_viz import attribution

    out = tmp_path / "why.json"
    passes = []
    real = attribution.network_why
    with pytest.MonkeyPatch.context() as m:
        m.setattr(attribution, "network_why", lambda *a, **k: passes.append(1) or real(*a, **k))
        assert main(["eval", "--dataset", "kitti2015", "--root", str(SAMPLE), "--why", "--json", str(out)]) == 0
    assert len(passes) == 1  # one forward pass for the pair: scored and explained
    printed = capsys.readouterr().out
    assert "# why wrong: kitti2015" in printed and "| the cascade lost it |" in printed
    report = json.loads(out.read_text())
    why = report["why"]
    plain = tmp_path / "plain.json"
    assert main(["eval", "--dataset", "kitti2015", "--root", str(SAMPLE), "--json", str(plain)]) == 0
    scores = [
        {k: v for k, v in r["summary"].items() if k != "seconds_per_pair"}
        for r in (json.loads(plain.read_text()), report)
    ]
    assert scores[0] == pytest.approx(scores[1])  # the same figures as without --why
    assert why["wrong_pixels"] == sum(why["pairs"][0]["counts"].values()) > 0
    assert sum(why["share_percent"].values()) == pytest.approx(100.0)
    assert main(["eval", "--dataset", "kitti2015", "--root", str(SAMPLE), "--why", "--method", "sgbm"]) == 2
    assert "--why walks the network's stages" in capsys.readouterr().err


def test_every_train_flag_has_its_fields_help():
    import dataclasses

    from mscv_viz.cli import TRAIN_CONFIG_FLAGS
    from mscv_viz.train.recipe import TrainConfig

    helps = {f.name: f.metadata.get("help", "") for f in dataclasses.fields(TrainConfig)}
    assert all(helps[name] for name in TRAIN_CONFIG_FLAGS), [n for n in TRAIN_CONFIG_FLAGS if not helps[n]]
