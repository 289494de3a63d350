"""Every disparity method the product offers, behind one signature: (left, right) -> (H, W) float32."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

MethodFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
METHOD_NAMES = ("mscvnet", "mscvnet-onnx", "sgbm", "sgbm3way")


def get_method(
    name: str, weights: str | Path | None = None, device: str = "cpu", precision: str = "auto"
) -> MethodFn:
    """A method by name: 'mscvnet' (PyTorch), 'mscvnet-onnx' (ONNX Runtime; `weights` may be an
    .onnx file, else the checkpoint is exported once and cached), 'sgbm' / 'sgbm3way' (OpenCV)."""
    if name == "mscvnet":
        from mscv_viz.inference import load_model, predict

        model = load_model(weights, device)

        def run(left: np.ndarray, right: np.ndarray) -> np.ndarray:
            return predict(left, right, model=model, precision=precision)

        run.model = model  # type: ignore[attr-defined]
        return run
    if name == "mscvnet-onnx":
        from mscv_viz.export import OnnxPredictor, onnx_for_weights

        return OnnxPredictor(onnx_for_weights(weights))
    if name in ("sgbm", "sgbm3way"):
        from mscv_viz.baselines.sgbm import sgbm_disparity

        return lambda left, right: sgbm_disparity(left, right, mode=name)
    raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHOD_NAMES)}")
