"""ONNX export: dynamic sizes and parity with PyTorch on a real pair (one export, ~25 s)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from mscv_viz.cli import main
from mscv_viz.config import PRESETS
from mscv_viz.io.images import read_pair
from mscv_viz.model.checkpoint import save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")
SAMPLE = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015" / "training"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("onnx")
    torch.manual_seed(0)
    ckpt = save_checkpoint(d / "seeded.pt", MSCVNet(PRESETS["mscvnet-fast"]))
    assert main(["export", "--onnx", str(d / "mscvnet.onnx"), "--weights", str(ckpt)]) == 0
    return ckpt, d / "mscvnet.onnx"


def test_parity_on_a_real_pair_of_another_size(exported):
    from mscv_viz.export import OnnxPredictor, parity
    from mscv_viz.inference import load_model

    ckpt, onnx_path = exported
    left, right = read_pair(SAMPLE / "image_2" / "000000_10.png", SAMPLE / "image_3" / "000000_10.png")
    left, right = left[100:375, 300:941], right[100:375, 300:941]  # 641 x 275: odd, not the export size
    predictor = OnnxPredictor(onnx_path)
    d_onnx, consistent = predictor.raw(left, right)
    assert d_onnx.shape == consistent.shape == (275, 641)
    assert 0.3 < consistent.mean() < 1.0  # the exported graph checks left-right consistency
    p = parity(predictor, load_model(ckpt), left, right)
    assert p["max_delta_px"] < 0.05
    assert p["consistency_agreement"] > 0.999
    assert p["final_within_0.05px"] > 0.99


def test_method_in_predict(exported, tmp_path):
    out = tmp_path / "d.npy"
    assert (
        main(
            [
                "predict",
                "--left",
                str(SAMPLE / "image_2" / "000000_10.png"),
                "--right",
                str(SAMPLE / "image_3" / "000000_10.png"),
                "--output",
                str(out),
                "--method",
                "mscvnet-onnx",
                "--weights",
                str(exported[1]),
            ]
        )
        == 0
    )
    assert np.load(out).shape == (375, 1242)


@pytest.mark.parametrize("folded", [False, True])
def test_exportable_copy_of_a_batchnorm_model_computes_the_same(folded):
    # The shipped weights are BatchNorm, folded into the convolutions by load_model: the copy the
    # export traces must take those weights too (it once failed with missing BatchNorm keys).
    from mscv_viz.accel import accelerate
    from mscv_viz.export import exportable_copy

    from .model.test_mscvnet import small

    torch.manual_seed(0)
    model = MSCVNet(small("mscvnet-fast-bn")).eval()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.normal_(0, 0.1)
                m.running_var.uniform_(0.5, 2)
    left, right = torch.rand(1, 3, 48, 96), torch.rand(1, 3, 48, 96)
    with torch.no_grad():
        expect = model(left, right).disparity
        source = accelerate(model) if folded else model
        got = exportable_copy(source)(left, right).disparity
    torch.testing.assert_close(got, expect, atol=1e-3, rtol=1e-4)


def test_a_missing_checkpoint_says_so():
    from mscv_viz.errors import InputError
    from mscv_viz.export import onnx_for_weights

    with pytest.raises(InputError, match="no-such.pt: checkpoint not found"):
        onnx_for_weights("no-such.pt")
