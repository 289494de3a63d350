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


class _DisparityOnly(torch.nn.Module):
    def __init__(self, model: MSCVNet):
        super().__init__()
        self.model = model

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.model(left, right).disparity


def exportable_copy(model: MSCVNet) -> MSCVNet:
    """The same network and weights with the ONNX-friendly volume paths, in eval mode, on the CPU."""
    copy = MSCVNet(replace(model.config, exportable=True), model.normalisation)
    copy.load_state_dict({k: v.detach().cpu() for k, v in model.state_dict().items()})
    return copy.eval()


def export_onnx(model: MSCVNet, path: str | Path, provenance: dict | None = None) -> Path:
    """Write `model` as ONNX with inputs `left`, `right` (1, 3, H, W) float32 RGB in [0, 1] and
    output `disparity` (1, 1, H, W) pixels; H and W are dynamic. Written atomically."""
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as e:
        raise MissingDependencyError(
            f"ONNX export needs onnx and onnxscript: pip install 'mscv-viz[onnx]' ({e.name} missing)"
        ) from e
    from mscv_viz.io.atomic import atomic_path

    net = _DisparityOnly(exportable_copy(model))
    example = (torch.rand(1, 3, 96, 320), torch.rand(1, 3, 96, 320))
    H = torch.export.Dim("H", min=16, max=4096)
    W = torch.export.Dim("W", min=16, max=8192)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            net,
            example,
            dynamo=True,
            optimize=False,
            verbose=False,
            input_names=["left", "right"],
            output_names=["disparity"],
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
    """Runs an exported MSCVNet with ONNX Runtime on (H, W, 3) uint8 RGB pairs."""

    def __init__(self, path: str | Path, threads: int = 0):
        try:
            import onnxruntime as ort
        except ImportError as e:
            raise MissingDependencyError(
                "--method mscvnet-onnx needs onnxruntime: pip install 'mscv-viz[onnx]'"
            ) from e
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as e:  # ORT raises its own Fail / InvalidGraph types
            raise InputError(f"{path}: not a loadable ONNX model ({str(e).splitlines()[0][:120]})") from e
        self.path = Path(path)

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        from mscv_viz.inference import validate_pair

        validate_pair(left, right)
        to = lambda im: np.ascontiguousarray(im.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0  # noqa: E731
        return self.session.run(None, {"left": to(left), "right": to(right)})[0][0, 0]


def onnx_for_weights(weights: str | Path | None) -> Path:
    """An .onnx file for `weights`: the file itself if it is one, else an export cached by content hash."""
    if weights is not None and str(weights).endswith(".onnx"):
        if not Path(weights).is_file():
            raise InputError(f"{weights}: ONNX file not found")
        return Path(weights)
    from mscv_viz.inference import SHIPPED_WEIGHTS, load_model

    untrained = str(weights) == "untrained" or (weights is None and not SHIPPED_WEIGHTS.is_file())
    source = Path(weights) if weights is not None and not untrained else SHIPPED_WEIGHTS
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
