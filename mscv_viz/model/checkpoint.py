"""One-file checkpoints: config, normalisation constants, state dict and provenance.

Training checkpoints add optimizer, step, RNG states and the training config under `training`.
Files are written atomically (temporary file in the same folder, then rename).
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from mscv_viz.config import MSCVConfig
from mscv_viz.errors import CheckpointError
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.traditional import Normalisation

FORMAT = "mscv_viz-checkpoint-v1"


def save_checkpoint(
    path: str | Path,
    model: MSCVNet,
    provenance: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write `model` (and optional training state) to `path` atomically. half=True stores fp16 weights."""
    state = {
        k: (v.half() if half and v.is_floating_point() else v).detach().cpu() for k, v in model.state_dict().items()
    }
    payload = {
        "format": FORMAT,
        "config": model.config.to_dict(),
        "normalisation": model.normalisation.to_dict(),
        "state_dict": state,
        "provenance": dict(provenance or {}),
    }
    if training is not None:
        payload["training"] = training
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and validate a checkpoint file; raise CheckpointError with one line on any problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many types for a damaged zip/pickle
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:120]})"
        ) from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(
            f"{path}: not an mscv_viz checkpoint "
            f"(format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r})"
        )
    for key in ("config", "normalisation", "state_dict"):
        if key not in payload:
            raise CheckpointError(f"{path}: checkpoint has no {key!r}")
    return payload


def model_from_checkpoint(
    path: str | Path,
    device: str | torch.device = "cpu",
    config: MSCVConfig | None = None,
    overrides: dict | None = None,
) -> tuple[MSCVNet, dict]:
    """Build the model a checkpoint describes and load its weights (fp16 weights become fp32).

    `config`, when given, must match the checkpoint's; otherwise the differing keys are named.
    `overrides` replaces fields of MSCVConfig.PARAMETER_FREE (e.g. {"head_window": "guided"}):
    the same weights computed another way.
    """
    payload = read_checkpoint(path)
    overrides = dict(overrides or {})
    if set(overrides) - set(MSCVConfig.PARAMETER_FREE):
        raise ValueError(
            f"overrides {sorted(set(overrides) - set(MSCVConfig.PARAMETER_FREE))} are not parameter-free "
            f"config fields ({', '.join(MSCVConfig.PARAMETER_FREE)})"
        )
    try:
        ckpt_config = MSCVConfig.from_dict({**payload["config"], **overrides})
        normalisation = Normalisation(**payload["normalisation"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad config in checkpoint: {e}") from e
    if config is not None and config != ckpt_config:
        diff = {k: (v, getattr(ckpt_config, k)) for k, v in config.to_dict().items() if ckpt_config.to_dict()[k] != v}
        raise CheckpointError(f"{path}: made for another configuration; differing keys (wanted, checkpoint): {diff}")
    model = MSCVNet(ckpt_config, normalisation)
    state = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shape_diff = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or shape_diff:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shape_diff)):
            if keys:
                parts.append(f"{label} {len(keys)} ({', '.join(keys[:4])}{', ...' if len(keys) > 4 else ''})")
        raise CheckpointError(f"{path}: weights do not fit the configuration: " + "; ".join(parts))
    model.load_state_dict(state)
    return model.to(device).eval(), payload
