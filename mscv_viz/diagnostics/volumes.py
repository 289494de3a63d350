"""Cost and correlation volumes for display: winner-take-all disparity, compact quantisation,
epipolar slices, and the classical baselines' volumes for display (SGBM's from
`baselines.sad_sgm`, census + SGM's own).

A `Volume` is one (D, h, w) float32 array at stride s of the input: pixel (x, y) of the full
image is (x // s, y // s) of the volume and index k is the full-resolution disparity k * s.
Polarity is explicit: "cost" (lower is better: census, AD, SAD, SGM) or "similarity" (higher
is better: correlation). `best_index` picks argmin or argmax; only the uint8 copy for the viewers stores costs flipped
(`quantize`), so that every volume reads bright = good there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from mscv_viz.diagnostics.colors import scalar_to_rgb
from mscv_viz.model.stages import Stages

POLARITIES = ("cost", "similarity")


@dataclass(frozen=True)
class Volume:
    """One matching volume of a pair (batch index 0)."""

    name: str  # short key: census, ad_u, ad_v, corr_s2, corr_s4, sad_s2, sgm_s2
    data: np.ndarray  # (D, h, w) float32
    stride: int  # full-resolution pixels per volume pixel (and per disparity index)
    polarity: str  # "cost" or "similarity"
    label: str  # what a person reads in the viewer
    known_range: tuple[float | None, float | None] = (None, None)  # fixed bounds where the op has them

    def __post_init__(self) -> None:
        if self.polarity not in POLARITIES:
            raise ValueError(f"polarity must be one of {POLARITIES}, got {self.polarity!r}")
        if self.data.ndim != 3:
            raise ValueError(f"volume {self.name} must be (D, h, w), got {self.data.shape}")

    @property
    def num_disp(self) -> int:
        return self.data.shape[0]

    @property
    def disparities_px(self) -> np.ndarray:
        """(D,) full-resolution disparity of each index."""
        return np.arange(self.num_disp, dtype=np.float32) * self.stride


# Stages field -> (key, stride, polarity, label, known range). Census is a Hamming distance of
# 24-bit codes, so 0..24 exactly; AD is an absolute difference, so >= 0.
STAGE_VOLUMES: tuple[tuple[str, str, int, str, str, tuple[float | None, float | None]], ...] = (
    ("census_cost_s2", "census", 2, "cost", "census Hamming distance, 5x5 on Y (cost)", (0.0, 24.0)),
    ("ad_u_cost_s2", "ad_u", 2, "cost", "|U_l(x) - U_r(x-d)| (cost)", (0.0, None)),
    ("ad_v_cost_s2", "ad_v", 2, "cost", "|V_l(x) - V_r(x-d)| (cost)", (0.0, None)),
    ("corr_s2", "corr_s2", 2, "similarity", "feature correlation at 1/2 (similarity)", (None, None)),
    ("corr_s4", "corr_s4", 4, "similarity", "feature correlation at 1/4 (similarity)", (None, None)),
)


# A grey pair (ETH3D, EuRoC) has U = V = 0: its AD-U and AD-V volumes are flat (rounding noise).
COLOUR_VOLUMES = ("ad_u", "ad_v")
NO_COLOUR = "flat: this pair has no colour (U and V are 0)"


def colourless(*images: np.ndarray) -> bool:
    """True where every (H, W, 3) uint8 image has equal channels, within one level: a grey pair."""
    for image in images:
        channels = image.astype(np.int16)
        if image.ndim == 3 and (np.abs(channels[..., :1] - channels).max() > 1):
            return False
    return True


def note_colourless(volumes: list[Volume], left: np.ndarray, right: np.ndarray) -> list[Volume]:
    """`volumes` with the colour volumes' labels ending in NO_COLOUR where the pair is grey."""
    if not colourless(left, right):
        return volumes
    return [replace(v, label=f"{v.label}; {NO_COLOUR}") if v.name in COLOUR_VOLUMES else v for v in volumes]


def volumes_from_stages(stages: Stages) -> list[Volume]:
    """The matching volumes an MSCVNet run computed (ablated ones are absent), as float32 numpy."""
    out = []
    for field, key, stride, polarity, label, known in STAGE_VOLUMES:
        tensor = getattr(stages, field)
        if tensor is not None:
            # One (multi-threaded) pass from the channels-last stage to contiguous (D, h, w) float32.
            data = tensor[0].detach().to(torch.float32, memory_format=torch.contiguous_format).cpu().numpy()
            out.append(Volume(key, data, stride, polarity, label, known))
    return out


def logits_volume(stages: Stages) -> Volume | None:
    """The soft-argmin head's matching logits as a similarity Volume at stride 2 (None for the
    regression head, which has none)."""
    if stages.logits_s2 is None:
        return None
    data = stages.logits_s2[0].detach().float().contiguous().cpu().numpy()
    return Volume("logits_s2", data, 2, "similarity", "the head's matching logits (similarity)")


def best_index(data: np.ndarray, polarity: str, axis: int = 0) -> np.ndarray:
    """Index of the best match along `axis`: argmin for a cost, argmax for a similarity (first on ties)."""
    if polarity == "cost":
        return np.argmin(data, axis=axis)
    if polarity == "similarity":
        return np.argmax(data, axis=axis)
    raise ValueError(f"polarity must be one of {POLARITIES}, got {polarity!r}")


def upsample_nearest(image: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) at `stride` -> (H, W): full pixel (x, y) takes volume pixel (x // stride, y // stride)."""
    H, W = shape
    rows = np.minimum(np.arange(H) // stride, image.shape[0] - 1)
    cols = np.minimum(np.arange(W) // stride, image.shape[1] - 1)
    return image[rows[:, None], cols[None, :]]


def wta_disparity(volume: Volume, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Winner-take-all disparity of `volume` alone, in full-resolution pixels (float32).

    (h, w) at the volume's stride, or nearest-up-sampled to `shape` = (H, W) of the input.
    """
    d = best_index(volume.data, volume.polarity).astype(np.float32) * volume.stride
    return upsample_nearest(d, volume.stride, shape) if shape is not None else d


@dataclass(frozen=True)
class QuantizedVolume:
    """uint8 storage of a volume: value = offset + scale * q. `value_range` is the display range
    in stored (q) units, what a viewer's colour map should span."""

    data: np.ndarray  # (D, h, w) uint8
    offset: float
    scale: float
    value_range: tuple[float, float]

    def dequantize(self) -> np.ndarray:
        return (self.offset + self.scale * self.data.astype(np.float32)).astype(np.float32)

    @property
    def real_range(self) -> tuple[float, float]:
        """`value_range` in the volume's own units."""
        return (
            self.offset + self.scale * self.value_range[0],
            self.offset + self.scale * self.value_range[1],
        )


def robust_range(
    data: np.ndarray, percentiles: tuple[float, float] = (0.5, 99.5), samples: int = 1 << 20
) -> tuple[float, float]:
    """(lo, hi) percentiles of the finite values, from an even subsample of at most `samples`."""
    flat = data.reshape(-1)
    flat = flat[:: max(1, flat.size // samples)]
    flat = flat[np.isfinite(flat)]
    if flat.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(flat, percentiles))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


CHUNK_VALUES = 1 << 20  # values per slab of the volume processed at once: stays in cache


def _slabs(data: np.ndarray):
    """Slices along axis 0 of about CHUNK_VALUES values each."""
    step = max(1, CHUNK_VALUES // max(1, data[0].size))
    return (slice(i, i + step) for i in range(0, data.shape[0], step))


def _integer_range(data: np.ndarray) -> tuple[float, float] | None:
    """(min, max) of the finite values where all of them are integers in 0..255 (and at least
    one exists), else None. Slab by slab, stopping at the first slab that rules it out."""
    lo, hi = math.inf, -math.inf
    for sl in _slabs(data):
        finite = data[sl][np.isfinite(data[sl])]
        if finite.size == 0:
            continue
        lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))
        if lo < 0 or hi > 255 or not np.array_equal(finite, np.round(finite)):
            return None
    return (lo, hi) if lo <= hi else None


def quantize_volume(
    data: np.ndarray, lo: float | None = None, hi: float | None = None, flip: bool = False
) -> QuantizedVolume:
    """Compact uint8 copy of a (D, h, w) volume (4x smaller than float32).

    Integer-valued volumes inside 0..255 (census Hamming distances) are stored exactly. Others
    are mapped linearly from [lo, hi] (default: the 0.5 / 99.5 percentiles) to 0..255 and
    clipped, a step of (hi - lo) / 255. NaN becomes 0. Slab by slab (a few MB each, in cache).
    `flip` stores q the other way up (high q = low value: offset the top, scale negative), so a
    cost volume's good matches are bright in a viewer's colour map, as a similarity volume's are.
    """
    data = np.asarray(data, dtype=np.float32)
    q = np.empty(data.shape, np.uint8)
    exact = _integer_range(data)
    if exact is not None:
        for sl in _slabs(data):
            q[sl] = np.nan_to_num(data[sl], nan=0.0)
        vr = (exact[0] if lo is None else lo, exact[1] if hi is None else hi)
        vr = (vr[0], vr[1] if vr[1] > vr[0] else vr[0] + 1.0)
        if not flip:
            return QuantizedVolume(q, 0.0, 1.0, vr)
        top = max(vr[1], exact[1])  # q = top - value stays in 0..255
        np.subtract(np.uint8(top), q, out=q)
        return QuantizedVolume(q, float(top), -1.0, (top - vr[1], top - vr[0]))
    rlo, rhi = robust_range(data)
    lo = rlo if lo is None else lo
    hi = rhi if hi is None else hi
    if not hi > lo:
        hi = lo + 1.0
    scale = (hi - lo) / 255.0
    for sl in _slabs(data):
        t = np.subtract(data[sl], np.float32(lo))  # NaN stays NaN here and becomes 0 below, as lo would
        np.divide(t, np.float32(scale), out=t)
        np.rint(t, out=t)
        np.clip(t, 0, 255, out=t)
        q[sl] = np.nan_to_num(t, copy=False, nan=0.0)
    if not flip:
        return QuantizedVolume(q, lo, scale, (0.0, 255.0))
    np.subtract(np.uint8(255), q, out=q)
    return QuantizedVolume(q, hi, -scale, (0.0, 255.0))


def quantize(volume: Volume) -> QuantizedVolume:
    """`quantize_volume` with the volume's known bounds (census: exactly 0..24), good matches high
    (costs flipped): every volume reads bright = good match in the viewers."""
    return quantize_volume(volume.data, *volume.known_range, flip=volume.polarity == "cost")


def epipolar_slice(volume: Volume, row: int) -> np.ndarray:
    """(D, w) slice of volume row `row` (volume pixels): disparity down, x across."""
    if not 0 <= row < volume.data.shape[1]:
        raise ValueError(f"row {row} outside the volume's 0..{volume.data.shape[1] - 1}")
    return volume.data[:, row, :]


def epipolar_rgb(
    volume: Volume,
    row: int,
    ground_truth: np.ndarray | None = None,
    prediction: np.ndarray | None = None,
    value_range: tuple[float, float] | None = None,
) -> np.ndarray:
    """(D, w, 3) uint8 image of one epipolar slice, best matches bright (magma), with the
    winner-take-all path in white, the ground truth (full-res (H, W), NaN = none) in green and the
    prediction in red, both sampled at full-resolution row row * stride and column x * stride."""
    sl = epipolar_slice(volume, row).astype(np.float32)
    lo, hi = value_range if value_range is not None else robust_range(sl, (1, 99))
    score = (hi - sl) if volume.polarity == "cost" else (sl - lo)
    rgb = scalar_to_rgb(score, 0.0, hi - lo, "magma")
    D, w = sl.shape
    cols = np.arange(w)
    rgb[best_index(sl, volume.polarity), cols] = (255, 255, 255)
    for disp, colour in ((prediction, (255, 40, 40)), (ground_truth, (40, 255, 40))):
        if disp is None:
            continue
        y = min(row * volume.stride, disp.shape[0] - 1)
        xs = np.minimum(cols * volume.stride, disp.shape[1] - 1)
        k = np.round(disp[y, xs] / volume.stride)
        ok = np.isfinite(k) & (k >= 0) & (k < D)
        rgb[k[ok].astype(int), cols[ok]] = colour
    return rgb


EPIPOLAR_LEGEND = (((255, 255, 255), "WTA"), ((40, 255, 40), "ground truth"), ((255, 40, 40), "prediction"))


def epipolar_figure(rgb: np.ndarray, stride: int, tick_px: int = 32) -> np.ndarray:
    """An `epipolar_rgb` slice made readable: rows repeated so the slice is about 2.5 times wider
    than tall, a disparity axis on the left (ticks every `tick_px` full-resolution pixels) and a
    legend under it (the colours of the paths; bright = a good match), its entries wrapped onto as
    many rows as the figure's width needs (one row cut the legend off a narrow slice)."""
    from mscv_viz.diagnostics.colors import KEY_BACKGROUND, text_width

    D, w = rgb.shape[:2]
    k = max(1, round(w / (2.5 * D)))
    body = np.repeat(rgb, k, axis=0)
    margin, row_h, scale = 40, 18, 0.38
    width = w + margin
    entries = [(colour, name) for colour, name in EPIPOLAR_LEGEND] + [
        (None, "d px down, x across;"),
        (None, "bright = good match"),
    ]
    rows, x, placed = 0, 4, []
    for colour, name in entries:
        need = (16 if colour is not None else 0) + text_width(name, scale) + 10
        if x + need > width and x > 4:
            rows, x = rows + 1, 4
        placed.append((colour, name, x, rows))
        x += need
    out = np.zeros((D * k + row_h * (rows + 1) + 4, width, 3), np.uint8)
    out[D * k :] = KEY_BACKGROUND
    out[: D * k, margin:] = body
    font, grey = cv2.FONT_HERSHEY_SIMPLEX, (200, 200, 200)
    for d in range(0, D * stride, tick_px):
        y = int(d / stride * k)
        out[y, margin - 5 : margin] = grey
        cv2.putText(out, str(d), (2, min(y + 4, D * k - 2)), font, 0.33, grey, 1, cv2.LINE_AA)
    for colour, name, x, row in placed:
        y = D * k + 4 + row * row_h
        if colour is not None:
            out[y + 5 : y + 11, x : x + 12] = colour
            x += 16
        cv2.putText(out, name, (x, y + 12), font, scale, grey, 1, cv2.LINE_AA)
    return out


# --- The classical baselines' volumes --------------------------------------------------------


def sgbm_volumes(left: np.ndarray, right: np.ndarray, max_disp: int = 192, block: int = 5) -> list[Volume]:
    """The SGBM baseline's cost at 1/2 resolution: the block SAD data term and its 4-path SGM
    aggregation (P1 = 8 block^2, P2 = 32 block^2, OpenCV's penalties for one channel).

    OpenCV does not expose its own volume; this re-implementation uses the same block size and
    penalty ratios, so its winner-take-all path shows what SGBM optimises, not its exact output.
    """
    from mscv_viz.baselines.sad_sgm import gray_s2, sad_volume, sgm_volume

    num_disp = math.ceil(max_disp / 2)
    gl, gr = gray_s2(left), gray_s2(right)
    sad = sad_volume(gl, gr, num_disp, block)
    sgm = sgm_volume(sad, 8.0 * block**2, 32.0 * block**2)
    return [
        Volume("sad_s2", sad, 2, "cost", f"block SAD {block}x{block} on grey at 1/2 (cost)", (0.0, None)),
        Volume("sgm_s2", sgm, 2, "cost", "4-path SGM aggregation of the SAD at 1/2 (cost)", (0.0, None)),
    ]


def census_sgm_volumes(census_cost: np.ndarray, aggregated: np.ndarray) -> list[Volume]:
    """census-SGM's two volumes for display at stride 2 (every 2nd pixel and disparity): its
    census 9 x 7 Hamming cost and the 8-path aggregation of it, both (H, W, D) as
    `baselines.census_sgm.census_sgm` returns them."""

    def display(volume: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(volume[::2, ::2, ::2].transpose(2, 0, 1), dtype=np.float32)

    return [
        Volume("census9x7_s2", display(census_cost), 2, "cost", "census 9x7 Hamming distance on grey (cost)", (0, 62)),
        Volume("sgm8_s2", display(aggregated), 2, "cost", "8-path SGM of the census cost (cost)", (0, None)),
    ]
