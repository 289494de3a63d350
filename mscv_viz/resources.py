"""Memory the network needs for an image, checked before anything is allocated."""

from __future__ import annotations

import os

import numpy as np

from mscv_viz.errors import InputError

# Peak resident memory one forward pass adds per input pixel, the widest shipped network's rate
# with a margin (docs/range.md has the measured rates; the fixed part, the model and the
# libraries, is already resident when this is checked). With every stage kept the viewer's
# diagnostics of them come on top.
BYTES_PER_PIXEL = 700
BYTES_PER_PIXEL_STAGES = 1_000


def available_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (None where it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def estimate_bytes(height: int, width: int, stages: bool = False, batch: int = 1) -> int:
    return batch * height * width * (BYTES_PER_PIXEL_STAGES if stages else BYTES_PER_PIXEL)


def check_memory(
    height: int, width: int, stages: bool = False, batch: int = 1, what: str = "image", scale: float = 1.0
) -> None:
    """Raise InputError, before allocating, when a forward pass would not fit in memory; it
    names the scale (of the pair before the `scale` it was already resized by) that fits: as
    `--scale` for one pass, for the stages (the viewer, `mscv stages`, which have no --scale) as
    a size to resize or crop to."""
    need, have = estimate_bytes(height, width, stages, batch), available_bytes()
    if have is not None and need > have:
        fit = fitting_scale(need, have)
        small = f"about {_size(need * fit**2)}"
        if not fit:
            hint = "free memory"
        elif stages:
            hint = f"at {scale * fit:.2g} of its size it fits ({small}): resize or crop it (app.py --crop HxW)"
        else:
            hint = f"run it at --scale {scale * fit:.2g} ({small})"
        at = f" at scale {scale:.3g}" if scale != 1 else ""
        raise InputError(
            f"{what}{at} is {width}x{height}: MSCVNet needs about {_size(need)} for it, "
            f"{_size(have)} is available; {hint} or use --method sgbm"
        )


def _size(n: float) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e8 else f"{n / 1e6:.1f} MB"


def fitting_scale(need: int, have: int) -> float:
    """The largest scale, rounded down to a twentieth, whose pixels (scale squared) fit `have` bytes;
    0 when not even a twentieth does."""
    return float(np.floor(20 * np.sqrt(have / need)) / 20)
