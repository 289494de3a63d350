"""Every disparity method the product offers, behind one signature: (left, right) -> (H, W) float32."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

MethodFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
METHOD_NAMES = ("mscvnet", "mscvnet-onnx", "sgbm", "sgbm3way", "sgbm-filtered")


def get_method(
    name: str,
    weights: str | Path | None = None,
    device: str = "cpu",
    precision: str = "auto",
    fill: bool = True,
    scale: float = 1.0,
) -> MethodFn:
    """A method by name: 'mscvnet' (PyTorch), 'mscvnet-onnx' (ONNX Runtime; `weights` may be an
    .onnx file, else the checkpoint is exported once and cached), 'sgbm' / 'sgbm3way' / 'sgbm-filtered'
    (OpenCV; the last with uniqueness and speckle filters).

    fill: MSCVNet's pixels that fail its left-right check are filled from their neighbours
    (True) or left NaN (False), the holes SGBM leaves where its own check fails.
    scale: 'mscvnet' only: run the network on the pair resized by this factor (`inference.predict`).
    """
    if scale != 1 and name != "mscvnet":
        from mscv_viz.errors import InputError

        raise InputError(f"--scale applies to --method mscvnet only, not {name}")
    if name == "mscvnet":
        from mscv_viz.inference import load_model, predict

        model = load_model(weights, device)

        def run(left: np.ndarray, right: np.ndarray) -> np.ndarray:
            return predict(left, right, model=model, precision=precision, fill=fill, scale=scale)

        run.model = model  # type: ignore[attr-defined]
        return run
    if name == "mscvnet-onnx":
        from mscv_viz.export import OnnxPredictor, onnx_for_weights

        predictor = OnnxPredictor(onnx_for_weights(weights))
        return lambda left, right: predictor(left, right, fill=fill)
    if name in ("sgbm", "sgbm3way", "sgbm-filtered"):
        from mscv_viz.baselines.sgbm import sgbm_disparity

        return lambda left, right: sgbm_disparity(left, right, mode=name)
    raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHOD_NAMES)}")
