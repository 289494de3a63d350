"""The shipped weights, their aliases and the default (fast) path against the exact fp32 path."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from mscv_viz.bench import load_bench_pair
from mscv_viz.config import PRESETS
from mscv_viz.hardware import bf16_supported
from mscv_viz.inference import (
    FULL,
    FULL_WEIGHTS,
    LITE_THIN,
    LITE_THIN_WEIGHTS,
    RETIRED_WEIGHTS,
    UNTRAINED,
    disparity_to_numpy,
    load_model,
    run_model,
    weights_path,
)

# The CPU default: the preset it was trained as, with the grid-2, 8-channel refinement stage.
LITE_THIN_CONFIG = replace(PRESETS["mscvnet-lite-thin"], refinement=True, refinement_grid=2, refinement_channels=8)


def test_full_weights_are_the_pooled_context_preset_with_the_refinement():
    shipped = load_model(FULL)
    expected = replace(PRESETS["mscvnet-fast-context"], refinement=True, refinement_grid=2, refinement_channels=16)
    assert shipped.config == expected and shipped.config.norm == "group"
    assert tuple(shipped.provenance["train_config"]["procedural"]["object_radius"]) == (0.04, 1.35)


def test_weights_names_resolve_to_their_files():
    assert weights_path(FULL) == FULL_WEIGHTS and FULL_WEIGHTS.is_file()
    assert weights_path(LITE_THIN) == LITE_THIN_WEIGHTS and LITE_THIN_WEIGHTS.is_file()
    assert weights_path(UNTRAINED) == UNTRAINED
    assert weights_path("runs/x/best.pt") == Path("runs/x/best.pt")


@pytest.mark.skipif(not bf16_supported(), reason="the default is fp32 on CPUs without fast bf16")
@pytest.mark.parametrize("weights", [None, FULL])
def test_default_path_stays_within_a_tenth_of_a_pixel_of_fp32(weights):
    # The bound on the real KITTI pair at full size; measured 0.0076 (network) / 0.018 px
    # (after the fill) for the full network's earlier weights. None: the thin light network, the
    # default on a CPU.
    left, right = load_bench_pair()
    model = load_model(weights)
    fast, exact = (run_model(model, left, right, precision=p) for p in ("auto", "fp32"))
    assert fast.disparity.dtype == torch.float32
    raw = (fast.disparity - exact.disparity).abs().mean().item()
    filled = np.abs(disparity_to_numpy(fast) - disparity_to_numpy(exact)).mean()
    assert 0 < raw < 0.1 and filled < 0.1, (raw, filled)  # > 0: the default really is the bf16 path


def test_the_default_is_the_thin_light_network_on_a_cpu_and_the_full_one_elsewhere():
    from mscv_viz.inference import default_weights

    assert weights_path(None) == weights_path(None, "cpu") == default_weights() == LITE_THIN_WEIGHTS
    assert weights_path(None, "cuda") == default_weights(torch.device("cuda:0")) == FULL_WEIGHTS
    model = load_model()
    assert model.config == LITE_THIN_CONFIG and model.provenance["weights"] == str(LITE_THIN_WEIGHTS)


def test_named_weights_resolve_to_shipped_files():
    from mscv_viz.inference import NAMED_WEIGHTS, weights_path

    assert set(NAMED_WEIGHTS) == {FULL, LITE_THIN}  # with "untrained", what a user chooses between
    for name, path in NAMED_WEIGHTS.items():
        assert weights_path(name) == path and path.is_file()
    assert load_model(LITE_THIN).config == LITE_THIN_CONFIG  # trained as the preset, then the stage


@pytest.mark.parametrize("name", sorted(RETIRED_WEIGHTS))
def test_a_retired_name_says_in_one_line_which_commit_has_its_file(name):
    from mscv_viz.errors import InputError

    commit = RETIRED_WEIGHTS[name]
    assert len(commit) >= 7 and not (FULL_WEIGHTS.parent / f"{name}.pt").exists()
    with pytest.raises(InputError) as raised:
        load_model(name)
    assert str(raised.value) == (
        f"--weights {name} was retired; its file is in commit {commit}: "
        f"git show {commit}:mscv_viz/weights/{name}.pt > {name}.pt, then --weights {name}.pt"
    )
    repo = FULL_WEIGHTS.parents[2]
    if (repo / ".git").exists():  # in a clone: the commit named has the file (a shallow one may lack it)
        import subprocess

        known = subprocess.run(["git", "-C", repo, "cat-file", "-e", f"{commit}^{{commit}}"], capture_output=True)
        if known.returncode == 0:
            subprocess.run(["git", "-C", repo, "cat-file", "-e", f"{commit}:mscv_viz/weights/{name}.pt"], check=True)


def test_range_scale_and_the_share_at_the_range_end():
    from mscv_viz.errors import InputError
    from mscv_viz.inference import range_end_share, range_scale, reach_px

    assert reach_px(load_model(None)) == 190.0  # max_disp 192: the read-out's last bin
    assert range_scale(None, 190) == range_scale(150, 190) == range_scale(190, 190) == 1.0
    assert range_scale(380, 190) == 0.5 and range_scale(292, 190) == pytest.approx(0.6507, abs=1e-4)
    with pytest.raises(InputError, match="positive number of pixels"):
        range_scale(-4, 190)
    d = np.array([[189.0, 10.0], [188.5, np.nan]], np.float32)
    assert range_end_share(d, 190.0) == pytest.approx(2 / 3)  # within 2 px of the reach, of the finite ones
    assert range_end_share(np.full((2, 2), np.nan, np.float32), 190.0) == 0.0


def test_a_range_past_the_reach_runs_at_the_scale_where_it_fits(caplog):
    """The bundled KITTI pair's near car (up to 60 px) enlarged 4x: truth up to 240 px, past the
    network's 190. Cut at 190 every pixel past 200 px is wrong; given the range, the network runs
    where it fits (at the crop's own size, since the enlarged picture holds no finer detail), its
    disparity goes past 200 and most of those pixels are right."""
    import logging

    import cv2

    from mscv_viz.inference import predict
    from mscv_viz.io.images import read_image
    from mscv_viz.io.kitti_png import read_kitti_disparity

    sample = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015" / "training"
    box = (slice(180, 340), slice(0, 400))
    left, right = (
        cv2.resize(read_image(sample / sub / "000000_10.png")[box], None, fx=4, fy=4, interpolation=cv2.INTER_CUBIC)
        for sub in ("image_2", "image_3")
    )
    gt = read_kitti_disparity(sample / "disp_occ_0" / "000000_10.png")[box]
    far = np.isfinite(gt) & (4 * gt > 200)
    assert far.sum() > 400
    model = load_model(None)

    def wrong_far(prediction):  # |error| > 3 px at the pair's own (unenlarged) size
        small = cv2.resize(prediction, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_AREA) / 4
        return float(np.mean(np.abs(small - gt)[far] > 3))

    with caplog.at_level(logging.INFO, logger="mscv_viz.inference"):
        cut = predict(left, right, model=model, name="car")
        assert "car: " in caplog.text and "% of the pixels sit at the network's range end (190 px" in caplog.text
        caplog.clear()
        followed = predict(left, right, model=model, max_disparity=320.0, name="car")
    assert (
        "car: its disparities reach 320 px, past the network's 190 px: running it at 0.25 scale (400x160); its range "
        "fits at 0.594, but the picture looks enlarged about 4x and loses nothing here and up-sampling" in caplog.text
    )  # the crop was enlarged 4x: it runs at its own size (ops.detail)
    assert "range end" not in caplog.text
    assert followed.shape == cut.shape == left.shape[:2]
    reach = 190.01 + (model.refine.max_delta_px if model.config.refinement else 0.0)  # the stage moves d by <= 2 px
    assert np.nanmax(cut) <= reach and wrong_far(cut) == 1.0
    assert np.nanmax(followed) > 200 and wrong_far(followed) < 0.5  # 207 px and 0.30 measured
