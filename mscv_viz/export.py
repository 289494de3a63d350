"""ONNX export of MSCVNet (dynamic height and width) and an ONNX Runtime predictor.

The exported graph is the model built with `exportable=True`: the same weights, with the cost
volumes' disparity bands gathered by index instead of read as strided views, so that the graph
holds a handful of MatMul/GatherElements nodes and accepts any image size of at least 16 px.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from mscv_viz.errors import InputError, MissingDependencyError
from mscv_viz.model.mscvnet import MSCVNet

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """Where exports of checkpoints are cached: $MSCV_VIZ_CACHE, else ~/.cache/mscv_viz."""
    return Path(os.environ.get("MSCV_VIZ_CACHE", Path.home() / ".cache" / "mscv_viz"))


class _Outputs(torch.nn.Module):
    """The model's output as plain tensors: disparity, then the consistency mask where it checks."""

    def __init__(self, model: MSCVNet):
        super().__init__()
        self.model = model

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model(left, right)
        return (out.disparity,) if out.consistent is None else (out.disparity, out.consistent)


def exportable_copy(model: MSCVNet) -> MSCVNet:
    """The same network and weights with the ONNX-friendly volume paths, in eval mode, on the CPU."""
    from mscv_viz.accel.fusion import fold_batchnorm

    copy = MSCVNet(replace(model.config, exportable=True), model.normalisation).eval()
    if model.config.norm == "batch" and not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()):
        fold_batchnorm(copy)  # `model` came from load_model (BatchNorm folded): the same structure
    copy.load_state_dict({k: v.detach().cpu() for k, v in model.state_dict().items()})
    return copy


def export_onnx(model: MSCVNet, path: str | Path, provenance: dict | None = None) -> Path:
    """Write `model` as ONNX with inputs `left`, `right` (1, 3, H, W) float32 RGB in [0, 1] and
    outputs `disparity` (1, 1, H, W) pixels and, where the model checks left-right consistency,
    `consistent` (1, 1, H, W) bool; H and W are dynamic. Written atomically."""
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as e:
        raise MissingDependencyError(
            f"ONNX export needs onnx and onnxscript: pip install 'mscv-viz[onnx]' ({e.name} missing)"
        ) from e
    from mscv_viz.io.atomic import atomic_path

    net = _Outputs(exportable_copy(model))
    output_names = ["disparity", "consistent"] if net.model.checks_consistency else ["disparity"]
    example = (torch.rand(1, 3, 96, 320), torch.rand(1, 3, 96, 320))
    H = torch.export.Dim("H", min=16, max=4096)
    W = torch.export.Dim("W", min=16, max=8192)
    # Their pass-by-pass INFO lines and torchvision notices are not the user's concern.
    for chatty, level in (("onnx_ir", logging.WARNING), ("onnxscript", logging.WARNING), ("torch.onnx", logging.ERROR)):
        logging.getLogger(chatty).setLevel(level)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            net,
            example,
            dynamo=True,
            optimize=False,
            verbose=False,
            input_names=["left", "right"],
            output_names=output_names,
            dynamic_shapes={"left": {2: H, 3: W}, "right": {2: H, 3: W}},
        )
    import onnx

    proto = program.model_proto
    for key, value in (
        ("mscv_config", json.dumps(model.config.to_dict())),
        ("mscv_provenance", json.dumps(provenance or getattr(model, "provenance", {}), default=str)),
    ):
        proto.metadata_props.add(key=key, value=value)
    with atomic_path(path) as tmp:
        onnx.save(proto, str(tmp))
    return Path(path)


class OnnxPredictor:
    """Runs an exported MSCVNet with ONNX Runtime on (H, W, 3) uint8 RGB pairs.

    Calling it returns what `inference.predict` returns (inconsistent pixels filled, or NaN with
    fill=False); `raw` returns the graph's outputs.
    """

    def __init__(self, path: str | Path, threads: int = 0):
        try:
            import onnxruntime as ort
        except ImportError as e:
            raise MissingDependencyError("--method mscvnet-onnx needs onnxruntime: pip install 'mscv-viz[onnx]'") from e
        options = ort.SessionOptions()
        options.log_severity_level = 3  # errors only: its constant-folding notices are harmless
        if threads:
            options.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as e:  # ORT raises its own Fail / InvalidGraph types
            raise InputError(f"{path}: not a loadable ONNX model ({str(e).splitlines()[0][:120]})") from e
        self.path = Path(path)

    def raw(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(H, W) float32 disparity of every pixel and the (H, W) bool consistency mask (None
        for graphs exported without the check)."""
        from mscv_viz.inference import validate_pair

        validate_pair(left, right)
        to = lambda im: np.ascontiguousarray(im.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0  # noqa: E731
        outputs = self.session.run(None, {"left": to(left), "right": to(right)})
        return outputs[0][0, 0], (outputs[1][0, 0].astype(bool) if len(outputs) > 1 else None)

    def __call__(self, left: np.ndarray, right: np.ndarray, fill: bool = True) -> np.ndarray:
        from mscv_viz.inference import consistent_disparity

        return consistent_disparity(*self.raw(left, right), fill)


def parity(predictor: OnnxPredictor, model: MSCVNet, left: np.ndarray, right: np.ndarray) -> dict[str, float]:
    """ONNX Runtime against PyTorch fp32 on one pair: max / mean |delta d| of the raw disparities,
    the fraction of pixels whose consistency verdict agrees (1.0 without the check), and the
    fraction of final (filled) disparities within 0.05 px. A verdict can flip where the two
    views' disparities differ by almost exactly the threshold; its filled value then differs."""
    from mscv_viz.inference import consistent_disparity, disparity_to_numpy, run_model

    d_onnx, c_onnx = predictor.raw(left, right)
    out = run_model(model, left, right, precision="fp32")
    d_torch = out.disparity[0, 0].float().numpy()
    delta = np.abs(d_onnx - d_torch)
    agree = 1.0
    if c_onnx is not None and out.consistent is not None:
        agree = float((c_onnx == out.consistent[0, 0].numpy()).mean())
    final = np.abs(consistent_disparity(d_onnx, c_onnx) - disparity_to_numpy(out))
    return {
        "max_delta_px": float(delta.max()),
        "mean_delta_px": float(delta.mean()),
        "consistency_agreement": agree,
        "final_within_0.05px": float((final < 0.05).mean()),
    }


def onnx_for_weights(weights: str | Path | None) -> Path:
    """An .onnx file for `weights`: the file itself if it is one, else an export cached by content hash."""
    if weights is not None and str(weights).endswith(".onnx"):
        if not Path(weights).is_file():
            raise InputError(f"{weights}: ONNX file not found")
        return Path(weights)
    from mscv_viz.inference import UNTRAINED, load_model, weights_path

    source = weights_path(weights)
    untrained = source == UNTRAINED
    if not untrained and not source.is_file():
        raise InputError(f"{weights}: checkpoint not found")
    digest = "untrained" if untrained else hashlib.sha256(source.read_bytes()).hexdigest()[:16]
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"mscvnet-{digest}.onnx"
    if not path.is_file() or untrained:  # random weights differ every time: always export
        log.info(
            "exporting %s to ONNX (once; cached at %s)",
            "the untrained model" if untrained else source,
            path,
        )
        export_onnx(load_model(weights), path)  # loaded only when there is no cached export
    return path
