"""Training curves and sample predictions to a Rerun recording.

The recording is streamed to a temporary file beside its target and renamed into place on
`close()`, so an interrupted run never leaves a half-written .rrd under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import torch

from mscv_viz.diagnostics.colors import colorize_disparity


class TrainingRecorder:
    def __init__(self, path: str | Path, application_id: str = "mscv_viz_train"):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.partial")
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(str(self.tmp))
        self._series: set[str] = set()

    def log_scalars(self, step: int, values: dict[str, float]) -> None:
        self.rec.set_time("step", sequence=step)
        for name, value in values.items():
            if value is None or not np.isfinite(value):
                continue
            self.rec.log(f"train/{name}", rr.Scalars(float(value)))

    def log_sample(self, step: int, left: torch.Tensor, gt: torch.Tensor, pred: torch.Tensor) -> None:
        """left (3, H, W) in [0, 1]; gt, pred (H, W) pixels."""
        self.rec.set_time("step", sequence=step)
        rgb = (left.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
        vmax = float(np.nanmax(gt.float().cpu().numpy())) if torch.isfinite(gt).any() else 192.0
        self.rec.log("samples/left", rr.Image(rgb))
        self.rec.log("samples/ground_truth", rr.Image(colorize_disparity(gt.float().cpu().numpy(), 0, vmax)))
        self.rec.log("samples/prediction", rr.Image(colorize_disparity(pred.float().cpu().numpy(), 0, vmax)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self.tmp, self.path)
