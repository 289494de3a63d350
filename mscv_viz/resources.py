"""Memory the network needs for an image, checked before anything is allocated."""

from __future__ import annotations

import os

from mscv_viz.errors import InputError

# Measured on 375 x 1242 (KITTI): peak resident memory grows by about 1.9 kB per input pixel for
# one forward pass, about 3.5 kB with every stage kept; 2.5 / 4.5 kB leave a margin.
BYTES_PER_PIXEL = 2_500
BYTES_PER_PIXEL_STAGES = 4_500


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


def check_memory(height: int, width: int, stages: bool = False, batch: int = 1, what: str = "image") -> None:
    """Raise InputError, before allocating, when a forward pass would not fit in memory."""
    need, have = estimate_bytes(height, width, stages, batch), available_bytes()
    if have is not None and need > have:
        raise InputError(
            f"{what} is {width}x{height}: MSCVNet needs about {need / 2**30:.1f} GiB for it, "
            f"{have / 2**30:.1f} GiB is available; downscale it (e.g. by 2) or use --method sgbm"
        )
