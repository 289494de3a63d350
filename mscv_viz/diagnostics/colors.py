"""The one colour module: every sink (Rerun, Viser, saved PNGs) colours the same numbers alike.

All functions return (H, W, 3) uint8 RGB and paint non-finite values black. Value ranges are
explicit arguments, so two images coloured with the same range are comparable.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mscv_viz.metrics.interpolation import fill_prediction

COLORMAPS = {
    "turbo": cv2.COLORMAP_TURBO,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "magma": cv2.COLORMAP_MAGMA,
    "inferno": cv2.COLORMAP_INFERNO,
    "plasma": cv2.COLORMAP_PLASMA,
    "jet": cv2.COLORMAP_JET,
    "gray": None,
}

# KITTI devkit (io_disp.h, errorImage with log colours): [lower, upper) of the normalised error
# n = min(|e| / 3, 20 |e| / |gt|) and the RGB colour of that bin, blue (small) to red (large).
KITTI_ERROR_BINS = np.array([0, 0.0625, 0.125, 0.25, 0.5, 1, 2, 4, 8, 16])
KITTI_ERROR_COLORS = np.array(
    [
        (49, 54, 149),
        (69, 117, 180),
        (116, 173, 209),
        (171, 217, 233),
        (224, 243, 248),
        (254, 224, 144),
        (253, 174, 97),
        (244, 109, 67),
        (215, 48, 39),
        (165, 0, 38),
    ],
    dtype=np.uint8,
)


def scalar_to_rgb(x: np.ndarray, vmin: float, vmax: float, colormap: str = "turbo") -> np.ndarray:
    """(H, W) scalars -> (H, W, 3) uint8 RGB: (x - vmin) / (vmax - vmin) clipped to [0, 1], mapped
    through an OpenCV colour map (name in COLORMAPS); non-finite -> black."""
    if colormap not in COLORMAPS:
        raise ValueError(f"unknown colormap {colormap!r} (expected one of {', '.join(COLORMAPS)})")
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"scalar_to_rgb needs an (H, W) array, got shape {x.shape}")
    finite = np.isfinite(x)
    span = float(vmax) - float(vmin)
    t = np.clip((np.where(finite, x, vmin) - vmin) / (span if span > 0 else 1.0), 0.0, 1.0)
    levels = np.round(t * 255).astype(np.uint8)
    if COLORMAPS[colormap] is None:
        rgb = np.repeat(levels[:, :, None], 3, axis=2)
    else:
        rgb = cv2.cvtColor(cv2.applyColorMap(levels, COLORMAPS[colormap]), cv2.COLOR_BGR2RGB)
    rgb[~finite] = 0
    return rgb


def colorize_disparity(d: np.ndarray, vmin: float = 0.0, vmax: float | None = None) -> np.ndarray:
    """Disparity (H, W) px -> turbo RGB over [vmin, vmax] (vmax: the largest finite value if None);
    NaN black."""
    d = np.asarray(d, dtype=np.float32)
    if vmax is None:
        finite = d[np.isfinite(d)]
        vmax = float(finite.max()) if finite.size and finite.max() > vmin else vmin + 1.0
    return scalar_to_rgb(d, vmin, vmax, "turbo")


def kitti_error_map(pred: np.ndarray, gt_all: np.ndarray, gt_noc: np.ndarray | None = None) -> np.ndarray:
    """The KITTI devkit's log-colour disparity error image, (H, W, 3) uint8 RGB.

    `pred` holes are filled by the devkit interpolation; for each interior pixel with ground truth
    (the devkit skips the one-pixel border) n = min(|e| / 3, 20 |e| / |gt|) picks a colour of
    KITTI_ERROR_BINS; pixels valid in `gt_all` but not in `gt_noc` get half intensity (truncated,
    as the devkit's uint8 * 0.5). Each colour is painted over its 3x3 neighbourhood in raster
    order, so where squares overlap the later pixel wins, exactly as in the devkit. Pixels far
    from any ground truth stay black.
    """
    gt_all = np.asarray(gt_all, dtype=np.float32)
    H, W = gt_all.shape
    err = np.abs(fill_prediction(pred) - np.where(np.isfinite(gt_all), gt_all, 0))
    has_gt = np.isfinite(gt_all) & (gt_all > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.minimum(err / 3.0, 20.0 * err / np.abs(gt_all))
    colour = KITTI_ERROR_COLORS[np.clip(np.searchsorted(KITTI_ERROR_BINS, np.nan_to_num(n), side="right") - 1, 0, 9)]
    if gt_noc is not None:
        occluded = has_gt & ~(np.isfinite(gt_noc) & (gt_noc > 0))
        colour[occluded] = colour[occluded] // 2
    source = np.zeros((H, W), bool)
    source[1:-1, 1:-1] = has_gt[1:-1, 1:-1]
    # 3x3 dilation of the raster index: each output pixel takes its latest-painted neighbour.
    index = np.pad(np.where(source, np.arange(H * W).reshape(H, W), -1), 1, constant_values=-1)
    winner = np.max([index[dy : dy + H, dx : dx + W] for dy in range(3) for dx in range(3)], axis=0)
    out = colour.reshape(-1, 3)[np.maximum(winner, 0)].reshape(H, W, 3)
    out[winner < 0] = 0
    return out


def pca_rgb(features: np.ndarray) -> np.ndarray:
    """(C, H, W) float features -> (H, W, 3) uint8: the first three principal components of the
    channels, each scaled from its 1st..99th percentile to 0..255 (clipped).

    Deterministic: components are ordered by variance and each eigenvector's largest-magnitude
    loading is made positive. Pixels with any non-finite channel are left out of the fit and
    painted black; components that do not exist (C < 3) or are constant are 0. Computed in float32
    on the (pixels, C) layout, which channels-last features already are (no transposing copy); the
    C x C eigen-problem in float64.
    """
    features = np.asarray(features)
    if features.ndim != 3:
        raise ValueError(f"pca_rgb needs (C, H, W) features, got shape {features.shape}")
    C, H, W = features.shape
    X = features.transpose(1, 2, 0).reshape(-1, C).astype(np.float32, copy=False)  # (H W, C)
    finite = np.isfinite(X).all(axis=1)
    out = np.zeros((H * W, 3), np.uint8)
    if finite.sum() >= 2:
        Xc = X[finite] if not finite.all() else X
        Xc = Xc - Xc.mean(axis=0, dtype=np.float64).astype(np.float32)
        eigvals, eigvecs = np.linalg.eigh((Xc.T @ Xc).astype(np.float64) / Xc.shape[0])
        k = min(3, C)
        V = eigvecs[:, ::-1][:, :k]
        V *= np.where(V[np.abs(V).argmax(axis=0), np.arange(k)] < 0, -1.0, 1.0)
        P = Xc @ V.astype(np.float32)  # (pixels, k)
        variances = eigvals[::-1][:k]
        for i in range(k):
            lo, hi = np.percentile(P[:, i], [1, 99])
            if variances[i] > 1e-12 * variances[0] and hi > lo:
                out[finite, i] = np.round(np.clip((P[:, i] - lo) / (hi - lo), 0, 1) * 255).astype(np.uint8)
    return out.reshape(H, W, 3)


# --- Legends: drawn into images, so Rerun, Viser and saved PNGs show the same key ---------------

GROUND_TRUTH_TINT = (0, 220, 255)  # the ground-truth cloud is its image colours blended towards cyan


def tint(rgb: np.ndarray, colour: tuple[int, int, int] = GROUND_TRUTH_TINT, amount: float = 0.6) -> np.ndarray:
    """(N, 3) or (H, W, 3) uint8 colours blended `amount` of the way towards `colour`."""
    out = (1.0 - amount) * rgb.astype(np.float32) + amount * np.asarray(colour, np.float32)
    return np.round(out).clip(0, 255).astype(np.uint8)


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.4) -> None:
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (230, 230, 230), 1, cv2.LINE_AA)


def color_bar(
    width: int, vmin: float, vmax: float, colormap: str = "turbo", label: str = "disparity (px)", height: int = 44
) -> np.ndarray:
    """(height, width, 3) uint8 key of a colour map: the ramp from the map's first colour (vmin,
    left) to its last (vmax, right) with about six labelled ticks and `label` on the left, on a
    dark background. vmin > vmax is a reversed axis (a flipped cost: high values dark)."""
    img = np.full((height, width, 3), 24, np.uint8)
    text_w = 8 * len(label) + 12
    x0, x1 = min(text_w, width // 3), width - 24
    n = max(x1 - x0, 2)
    img[6:20, x0 : x0 + n] = scalar_to_rgb(np.linspace(0.0, 1.0, n)[None, :].repeat(14, 0), 0.0, 1.0, colormap)
    _text(img, label, 4, 18)
    lo, hi = min(vmin, vmax), max(vmin, vmax)
    span = hi - lo
    step = nice_step(span / 6) if span > 0 else 1.0
    t = math.ceil(lo / step) * step
    while t <= hi + 1e-9:
        x = x0 + int(round((t - vmin) / (vmax - vmin) * (n - 1))) if span > 0 else x0
        img[20:25, x] = 230
        _text(img, f"{t:g}", min(max(0, x - 8), width - 8 * len(f"{t:g}")), 38)
        t += step
    return img


def nice_step(raw: float) -> float:
    """1, 2 or 5 times a power of ten, at least `raw`."""
    power = 10 ** math.floor(math.log10(raw))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= raw)


def error_legend(width: int, height: int = 44) -> np.ndarray:
    """(height, width, 3) uint8 key of `kitti_error_map`: its ten colours with the bins of the
    normalised error n = min(|e| / 3 px, 20 |e| / d) (1 = the D1 outlier threshold)."""
    img = np.full((height, width, 3), 24, np.uint8)
    _text(img, "error n", 4, 18)
    x0 = 70
    cell = max(8, (width - x0 - 8) // len(KITTI_ERROR_COLORS))
    for i, c in enumerate(KITTI_ERROR_COLORS):
        img[6:20, x0 + i * cell : x0 + (i + 1) * cell - 1] = c
        if i % 2 == 0 or cell > 40:
            _text(img, f"{KITTI_ERROR_BINS[i]:g}", x0 + i * cell, 38, 0.35)
    return img


def with_color_bar(image: np.ndarray, bar: np.ndarray) -> np.ndarray:
    """`image` with `bar` stacked below, scaled to the image's width with its aspect kept, so its
    text stays as legible as the image when both are shown smaller."""
    if bar.shape[1] != image.shape[1]:
        height = max(1, round(bar.shape[0] * image.shape[1] / bar.shape[1]))
        shrink = bar.shape[1] > image.shape[1]
        bar = cv2.resize(bar, (image.shape[1], height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return np.concatenate([image, bar], axis=0)
