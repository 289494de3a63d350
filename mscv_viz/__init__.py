"""mscv_viz: MSCVNet stereo matching with a stage-by-stage diagnostic viewer.

Core API (no viewer packages imported here):
    load_model(weights=None, device="cpu") -> MSCVNet
    predict(left, right, ...) -> (H, W) float32 disparity in pixels
"""

from mscv_viz.config import PRESETS, MSCVConfig, preset
from mscv_viz.inference import load_model, predict
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.stages import MSCVOutput, Stages

__all__ = ["MSCVConfig", "MSCVNet", "MSCVOutput", "PRESETS", "Stages", "load_model", "predict", "preset"]
__version__ = "0.1.0"
