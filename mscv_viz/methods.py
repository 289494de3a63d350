"""Every disparity method the product offers, behind one signature: (left, right) -> (H, W) float32."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
MethodFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
# Every method get_method returns also takes the pair's disparity range and name as keywords:
# fn(left, right, max_disparity=None, name="pair") (evaluation passes each pair's).


@dataclass(frozen=True)
class MethodInfo:
    """One entry of the method registry."""

    name: str
    kind: str  # "network": MSCVNet (--weights, --device, --precision apply); "sgbm": OpenCV SGBM; "classical": ours
    viewer: bool  # app.py can show its stages (the network's, or SGBM's own SAD / SGM volumes)
    summary: str  # what --help says about it


METHODS = {
    m.name: m
    for m in (
        MethodInfo("mscvnet", "network", True, "the network in PyTorch, default"),
        MethodInfo("mscvnet-onnx", "network", False, "the same network in ONNX Runtime"),
        MethodInfo("sgbm", "sgbm", True, "OpenCV SGBM, MODE_SGBM"),
        MethodInfo("sgbm3way", "sgbm", True, "OpenCV SGBM, MODE_SGBM_3WAY"),
        MethodInfo("sgbm-filtered", "sgbm", True, "OpenCV MODE_SGBM with uniqueness and speckle filters"),
        MethodInfo("census-sgm", "classical", True, "census 9x7 + 8-path SGM (adaptive P2) + left-right check"),
    )
}
METHOD_NAMES = tuple(METHODS)
NETWORK_METHODS = tuple(n for n, m in METHODS.items() if m.kind == "network")
SGBM_METHODS = tuple(n for n, m in METHODS.items() if m.kind == "sgbm")  # = baselines.sgbm.SGBM_MODES
VIEWER_METHODS = tuple(n for n, m in METHODS.items() if m.viewer)


def methods_help(names: tuple[str, ...] = METHOD_NAMES) -> str:
    """'name (summary), ...' of registry entries, for a --method flag's help."""
    return ", ".join(f"{n} ({METHODS[n].summary})" for n in names)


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
    (OpenCV; the last with uniqueness and speckle filters), 'census-sgm' (`baselines.census_sgm`).

    fill: MSCVNet's pixels that fail its left-right check are filled from their neighbours
    (True) or left NaN (False), the holes SGBM leaves where its own check fails.
    scale: 'mscvnet' only: run the network on the pair resized by this factor (`inference.predict`).
    max_disparity (a keyword of the returned function): the pair's disparity range, px; 'mscvnet'
    runs a range past its reach at a reduced scale (`inference.predict`); the others search 192
    px whatever it is, and say so when it is wider.
    """
    if scale != 1 and name != "mscvnet":
        from mscv_viz.errors import InputError

        raise InputError(f"--scale applies to --method mscvnet only, not {name}")
    if name == "mscvnet":
        from mscv_viz.inference import load_model, predict

        model = load_model(weights, device)

        def run(left: np.ndarray, right: np.ndarray, max_disparity: float | None = None, name: str = "pair"):
            return predict(left, right, model=model, precision=precision, fill=fill, scale=scale,
                           max_disparity=max_disparity, name=name)  # fmt: skip

        run.model = model  # type: ignore[attr-defined]
        return run
    if name == "mscvnet-onnx":
        from mscv_viz.export import OnnxPredictor, onnx_for_weights

        predictor = OnnxPredictor(onnx_for_weights(weights))
        return _fixed_range(name, lambda left, right: predictor(left, right, fill=fill))
    if name in SGBM_METHODS:
        from mscv_viz.baselines.sgbm import sgbm_disparity

        return _fixed_range(name, lambda left, right: sgbm_disparity(left, right, mode=name))
    if name == "census-sgm":
        from mscv_viz.baselines.census_sgm import census_sgm_disparity

        return _fixed_range(name, census_sgm_disparity)
    raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHOD_NAMES)}")


FIXED_RANGE_PX = 192  # what SGBM, census + SGM and the exported network search


def _fixed_range(method: str, fn: MethodFn):
    """`fn` taking the range keywords: a range past FIXED_RANGE_PX is said to be cut."""

    def run(left: np.ndarray, right: np.ndarray, max_disparity: float | None = None, name: str = "pair"):
        if max_disparity is not None and max_disparity > FIXED_RANGE_PX:
            log.warning(
                "%s: its disparities reach %g px; %s searches %d: farther ones are cut (only mscvnet follows "
                "the range, docs/range.md)", name, max_disparity, method, FIXED_RANGE_PX,
            )  # fmt: skip
        return fn(left, right)

    return run
