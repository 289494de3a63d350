"""Command-line flags that `mscv` and `app.py` share, declared once.

Groups: the model (--weights, --device, --precision), the pair (--left, --right), the ground
truth (--gt, --gt-scale), a dataset (--dataset, --root, --split), the disparity range
(--max-disparity); the HxW size and positive number types. Method and
dataset choices come from their registries (`methods.METHODS`, `datasets.DATASET_NAMES`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

WEIGHTS_HELP = (
    "MSCVNet checkpoint (.pt) or one of three names: 'mscvnet-lite-thin', the light network and the default "
    "on a CPU (under half the full one's time there); 'mscvnet', the full network and the default on a GPU; "
    "both with a sub-pixel refinement stage and ahead of census + SGM (--method census-sgm) and of the untrained "
    "network on all seven validation groups; 'untrained' for random weights (what the architecture gives before "
    "learning); docs/weights.md"
)
PRECISIONS = ("auto", "bf16", "fp32")
PRECISION_HELP = "MSCVNet arithmetic: auto = bf16 autocast where the CPU has fast bf16, else fp32"


def size(text: str) -> tuple[int, int]:
    """'HxW' -> (height, width); an argparse type."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 128x320, got {text!r}") from None
    return h, w


def positive(text: str) -> float:
    """A positive finite number; an argparse type."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def add_range_flag(p) -> None:
    """--max-disparity: the pairs' disparity range, px (None: each pair's calib.txt ndisp)."""
    p.add_argument(
        "--max-disparity",
        type=positive,
        default=None,
        metavar="PX",
        help="the pairs' largest disparity, px at their size (default: calib.txt's ndisp where a pair has one); "
        "MSCVNet reaches 190 px: a wider range runs it at the scale where the range fits, says so, and "
        "up-samples its disparity (docs/range.md)",
    )


def add_model_flags(
    p,
    *,
    device: bool = True,
    precision: str | None = "auto",
    weights_help: str = WEIGHTS_HELP,
    precision_help: str = PRECISION_HELP,
) -> None:
    """--weights, --device (device=False: none), --precision with this default (None: none)."""
    p.add_argument("--weights", default=None, help=weights_help)
    if device:
        p.add_argument("--device", default="cpu", help="torch device for MSCVNet: cpu (default) or cuda")
    if precision is not None:
        p.add_argument("--precision", choices=PRECISIONS, default=precision, help=precision_help)


def add_method_flag(p, names: tuple[str, ...] | None = None, help_prefix: str = "") -> None:
    """--method, one of `names` (default: every registered method), default mscvnet."""
    from mscv_viz.methods import METHOD_NAMES, methods_help

    names = names or METHOD_NAMES
    p.add_argument("--method", choices=names, default="mscvnet", help=help_prefix + methods_help(names))


def add_pair_flags(p, *, required: bool = False) -> None:
    """--left, --right: a rectified pair."""
    p.add_argument("--left", type=Path, required=required, help="left image of a rectified pair (PNG, JPEG, ...)")
    p.add_argument("--right", type=Path, required=required, help="right image, same size as the left")


def add_ground_truth_flags(p, *, use: str = "") -> None:
    """--gt, --gt-scale: the left image's ground-truth disparity; `use` says what it adds."""
    p.add_argument(
        "--gt",
        type=Path,
        default=None,
        help="ground-truth disparity of the left image (KITTI PNG, PFM, NPY)" + (f": {use}" if use else ""),
    )
    p.add_argument(
        "--gt-scale",
        type=float,
        default=None,
        help="divisor of an 8-bit ground-truth PNG (Middlebury 2003: 4); 16-bit PNGs use 256",
    )


def add_dataset_flags(p, *, required: bool = False) -> None:
    """--dataset (a registered layout), --root, --split."""
    from mscv_viz.datasets import DATASET_NAMES

    p.add_argument(
        "--dataset",
        choices=DATASET_NAMES,
        required=required,
        help="dataset layout of --root (pairs: --root is a CSV manifest)",
    )
    p.add_argument("--root", type=Path, required=required, help="dataset folder (or the manifest CSV for 'pairs')")
    p.add_argument("--split", default=None, help="training/testing (KITTI), TRAIN/TEST (Scene Flow)")
