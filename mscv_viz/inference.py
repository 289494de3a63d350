"""Loading models and running them on numpy images: the Python API behind `mscv predict`."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from mscv_viz.accel import accelerate
from mscv_viz.accel.operators import fill_inconsistent
from mscv_viz.config import MSCVConfig, preset
from mscv_viz.errors import InputError
from mscv_viz.hardware import bf16_supported, check_device
from mscv_viz.model.checkpoint import model_from_checkpoint
from mscv_viz.model.inputs import MIN_INPUT_SIZE
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.stages import MSCVOutput
from mscv_viz.ops.hole_filling import apply_consistency

log = logging.getLogger(__name__)

# The two trained networks a user chooses between (docs/weights.md has their figures and rules):
# the full network (`--weights mscvnet`, the default off a CPU), the mscvnet-fast-context preset
# trained here on procedural scenes and real pairs without ground truth; and the thin light network
# (`--weights mscvnet-lite-thin`, the default on a CPU: under half the full one's time there).
FULL = "mscvnet"
FULL_WEIGHTS = Path(__file__).resolve().parent / "weights" / "mscvnet.pt"
LITE_THIN = "mscvnet-lite-thin"
LITE_THIN_WEIGHTS = FULL_WEIGHTS.with_name("mscvnet-lite-thin.pt")
NAMED_WEIGHTS = {FULL: FULL_WEIGHTS, LITE_THIN: LITE_THIN_WEIGHTS}
# Names that shipped once (steps of the history, docs/log/weights-record.md), each with the last
# commit whose mscv_viz/weights/ has its file.
RETIRED_WEIGHTS = dict.fromkeys(("mscvnet-gn", "mscvnet-real", "mscvnet-lite", "mscvnet-lite-slim"), "247ac55")
UNTRAINED = "untrained"
UNTRAINED_SEED = 0  # random initialisation of "untrained": reproducible figures


def load_model(
    weights: str | Path | None = None, device: str | torch.device = "cpu", config: MSCVConfig | None = None
) -> MSCVNet:
    """MSCVNet in eval mode on `device`, prepared for inference by `accel.accelerate` (BatchNorm
    folded into the convolutions, fused kernels swapped in: the same function). No process-wide setting is
    touched: `mscv` and app.py opt into `hardware.keep_freed_memory` themselves (faster
    predictions, docs/speed.md). `device` must exist here (else InputError, one line).
    weights: a checkpoint path;
    None = the default for `device` (default_weights: the thin light network on a CPU, the full
    one elsewhere); a NAMED_WEIGHTS name = that shipped file (the full and the thin light network,
    docs/weights.md; a RETIRED_WEIGHTS name is an InputError saying how to get its file back);
    "untrained" = random weights, the same every time (seed UNTRAINED_SEED; with a loud warning:
    its disparities are meaningless).
    Until shipped weights exist, None also falls back to an untrained model with that warning.
    """
    device = check_device(device)
    weights = weights_path(weights, device)
    if weights == UNTRAINED:
        msg = "UNTRAINED MSCVNet: no weights given or shipped; its disparities are meaningless"
        warnings.warn(msg, stacklevel=2)
        log.warning(msg)
        with torch.random.fork_rng(devices=[]):  # the same random weights every time, global RNG untouched
            torch.manual_seed(UNTRAINED_SEED)
            model = MSCVNet(config or preset("mscvnet-fast"))
        model.provenance = {"weights": UNTRAINED, "seed": UNTRAINED_SEED}
        return accelerate(model.to(device))
    model, payload = model_from_checkpoint(weights, device, config)
    model.provenance = dict(payload.get("provenance", {}), weights=str(weights))
    return accelerate(model)


def default_weights(device: str | torch.device = "cpu") -> Path:
    """What weights=None loads on `device`: on a CPU the thin light network (LITE_THIN, chosen
    for CPUs by the rule in docs/runs.md), elsewhere (a GPU) the full network (FULL)."""
    return LITE_THIN_WEIGHTS if torch.device(device).type == "cpu" else FULL_WEIGHTS


def weights_path(weights: str | Path | None, device: str | torch.device = "cpu") -> Path | str:
    """The checkpoint `weights` names (None = default_weights(device), a NAMED_WEIGHTS name =
    that file), or UNTRAINED (asked for, or nothing shipped); a RETIRED_WEIGHTS name is an
    InputError naming the commit that still has its file."""
    if str(weights) == UNTRAINED:
        return UNTRAINED
    if str(weights) in RETIRED_WEIGHTS:
        raise InputError(retired_message(str(weights)))
    if weights is None:
        default = default_weights(device)
        return default if default.is_file() else UNTRAINED
    return NAMED_WEIGHTS.get(str(weights), Path(weights))


def retired_message(name: str) -> str:
    """One line: which commit still has retired weights `name` and how to use its file."""
    commit, file = RETIRED_WEIGHTS[name], f"{name}.pt"
    return (
        f"--weights {name} was retired; its file is in commit {commit}: "
        f"git show {commit}:mscv_viz/weights/{file} > {file}, then --weights {file}"
    )


def image_to_tensor(image: np.ndarray, device: str | torch.device = "cpu") -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (1, 3, H, W) float32 in [0, 1]."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    scaled = np.divide(image, np.float32(255), dtype=np.float32)  # one pass; the same values as .float() / 255
    return torch.from_numpy(scaled).permute(2, 0, 1)[None].to(device).contiguous(memory_format=torch.channels_last)


def validate_pair(
    left: np.ndarray, right: np.ndarray, what: str = "image", stages: bool = False, scale: float = 1.0
) -> None:
    """Refuse, before allocating, a pair the network cannot take (InputError naming `what`);
    `scale`: the factor the pair was already resized by."""
    if left.shape != right.shape:
        raise InputError(
            f"{what}: left is {left.shape[1]}x{left.shape[0]} but right is {right.shape[1]}x{right.shape[0]}"
        )
    H, W = left.shape[:2]
    if min(H, W) < MIN_INPUT_SIZE:
        raise InputError(f"{what} is {W}x{H}: MSCVNet needs at least {MIN_INPUT_SIZE}x{MIN_INPUT_SIZE} px")
    from mscv_viz.resources import check_memory

    check_memory(H, W, stages=stages, what=what, scale=scale)


def run_model(
    model: MSCVNet,
    left: np.ndarray,
    right: np.ndarray,
    return_stages: bool = False,
    precision: str = "auto",
    scale: float = 1.0,
) -> MSCVOutput:
    """Run `model` on one RGB uint8 pair. precision: "fp32", "bf16" or "auto" (bf16 where fast).
    scale: the factor the pair was already resized by (a refusal for memory suggests a smaller one)."""
    validate_pair(left, right, stages=return_stages, scale=scale)
    device = next(model.parameters()).device
    use_bf16 = precision == "bf16" or (precision == "auto" and device.type == "cpu" and bf16_supported())
    use_bf16 = use_bf16 and device.type in ("cpu", "cuda")
    left_t, right_t = image_to_tensor(left, device), image_to_tensor(right, device)
    with torch.inference_mode(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
        return model(left_t, right_t, return_stages=return_stages)


def predict(
    left: np.ndarray,
    right: np.ndarray,
    model: MSCVNet | None = None,
    weights: str | Path | None = None,
    device: str = "cpu",
    precision: str = "auto",
    fill: bool = True,
    scale: float = 1.0,
    max_disparity: float | None = None,
    name: str = "pair",
) -> np.ndarray:
    """Disparity of a rectified RGB uint8 pair: (H, W) float32 pixels of the left image.

    Where the model checks left-right consistency (config.lr_check_px > 0, the shipped model),
    pixels that fail it are filled from their consistent neighbours (fill=True) or NaN (fill=False,
    the holes SGBM leaves too).

    scale < 1 trades accuracy for speed: the pair is area-resized by `scale`, the network runs
    there, and its disparity is bilinearly up-sampled to H x W and multiplied by the width ratio
    (holes nearest-neighbour). At 0.5 it takes about a quarter of the time.

    max_disparity: the pair's disparity range, px at H x W (Middlebury's ndisp). Past the
    network's reach (`reach_px`) the pair runs at `range_scale` instead, where it fits, and a log
    line naming `name` says so; a prediction piled up at the range's end is warned about
    (`warn_range_end`).
    """
    if not 0 < scale <= 1:
        raise InputError(f"scale must be in (0, 1], got {scale}")
    model = model or load_model(weights, device)
    H, W = left.shape[:2]
    reach = reach_px(model)
    fit = range_scale(max_disparity, reach, left)
    if fit < scale:
        scale = fit
        log.info(
            "%s: its disparities reach %g px, past the network's %g px: running it at %.3g scale (%dx%d)%s "
            "and up-sampling (docs/range.md)",
            name, max_disparity, reach, scale, round(W * scale), round(H * scale),
            detail_note(scale, max_disparity, reach),
        )  # fmt: skip
    if scale == 1:
        out = run_model(model, left, right, precision=precision)
        warn_range_end(out.disparity[0, 0].float().cpu().numpy(), reach, name)
        return disparity_to_numpy(out, fill)
    size = (max(1, round(W * scale)), max(1, round(H * scale)))
    if min(size) < MIN_INPUT_SIZE:
        raise InputError(
            f"scale {scale:.3g}: {W}x{H} becomes {size[0]}x{size[1]}, below MSCVNet's {MIN_INPUT_SIZE} px minimum"
        )
    import cv2

    small = [cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in (left, right)]
    out = run_model(model, *small, precision=precision, scale=scale)
    warn_range_end(out.disparity[0, 0].float().cpu().numpy(), reach, name, scale)
    filled = cv2.resize(disparity_to_numpy(out, fill=True), (W, H), interpolation=cv2.INTER_LINEAR)
    filled *= W / size[0]
    if fill or out.consistent is None:
        return filled
    consistent = cv2.resize(out.consistent[0, 0].numpy().astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST)
    return consistent_disparity(filled, consistent > 0, fill=False)


# The read-out's last bin is at max_disp - 2 px (192 -> 190): the farthest the network reaches.
RANGE_END_PX = 2.0
# A prediction "piles up" at the range's end where more than PILED_SHARE of its pixels lie within
# PILED_PX of the reach: a share measured far below it on pairs inside the range and well above
# it on a pair whose truth passes the reach (docs/range.md).
PILED_PX = 2.0
PILED_SHARE = 0.005


def reach_px(model: MSCVNet) -> float:
    """The largest disparity `model` can predict, px at the size it runs at."""
    return float(model.config.max_disp - RANGE_END_PX)


def range_scale(max_disparity: float | None, reach: float, image: np.ndarray | None = None) -> float:
    """The scale (<= 1) at which disparities up to `max_disparity` px fit the network's `reach`
    px: 1 where they fit already or the range is not known (None). Where the pair must shrink and
    `image` (its left view) is given, no larger than 1 / `ops.detail.enlargement(image)`: an
    enlarged picture runs near the size of its detail (docs/range.md)."""
    if max_disparity is None:
        return 1.0
    if not (np.isfinite(max_disparity) and max_disparity > 0):
        raise InputError(f"disparity range must be a positive number of pixels, got {max_disparity!r}")
    fit = min(1.0, reach / float(max_disparity))
    if fit < 1 and image is not None:
        from mscv_viz.ops.detail import enlargement

        fit = min(fit, 1.0 / enlargement(image))
    return fit


def detail_enlargement(scale: float, max_disparity: float, reach: float) -> float | None:
    """The picture's enlargement where it, not the range, set `range_scale`'s `scale` (1 /
    scale); None where the range alone did."""
    return 1 / scale if scale < range_scale(max_disparity, reach) - 1e-9 else None


def detail_note(scale: float, max_disparity: float, reach: float) -> str:
    """What a range log line adds where the picture's enlargement set the scale: "" otherwise."""
    enlarged = detail_enlargement(scale, max_disparity, reach)
    if enlarged is None:
        return ""
    fit = range_scale(max_disparity, reach)
    return f"; its range fits at {fit:.3g}, but the picture looks enlarged about {enlarged:.2g}x and loses nothing here"


def range_end_share(disparity: np.ndarray, reach: float) -> float:
    """Share of the finite pixels of `disparity` (px at the size the network ran at) within
    PILED_PX of its `reach`."""
    finite = disparity[np.isfinite(disparity)]
    return float(np.mean(finite >= reach - PILED_PX)) if finite.size else 0.0


def warn_range_end(disparity: np.ndarray, reach: float, name: str = "pair", scale: float = 1.0) -> float:
    """Warn when the prediction piles up at the network's range end (its truth likely goes past
    it); returns `range_end_share`. `disparity` is at the size the network ran at, `scale` of the pair."""
    share = range_end_share(disparity, reach)
    if share > PILED_SHARE:
        log.warning(
            "%s: %.1f %% of the pixels sit at the network's range end (%g px at this size): the scene's disparities "
            "likely go further; give its range (--max-disparity PX) to run it at a scale where it fits (docs/range.md)",
            name, 100 * share, reach / scale,
        )  # fmt: skip
    return share


def disparity_to_numpy(out: MSCVOutput, fill: bool = True, index: int = 0) -> np.ndarray:
    """Pair `index` of a model output as (H, W) float32 pixels, inconsistent pixels filled or NaN."""
    consistent = None if out.consistent is None else out.consistent[index, 0].cpu().numpy()
    return consistent_disparity(out.disparity[index, 0].float().cpu().numpy(), consistent, fill)


def consistent_disparity(disparity: np.ndarray, consistent: np.ndarray | None, fill: bool = True) -> np.ndarray:
    """ops.hole_filling.apply_consistency, the fill by its native twin (accel.operators)."""
    if consistent is not None and fill:
        return fill_inconsistent(disparity, consistent)
    return apply_consistency(disparity, consistent, fill)
