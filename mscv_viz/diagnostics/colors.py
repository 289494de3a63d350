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


KEY_TEXT_SCALE = 0.42  # Hershey simplex: about 9 px capitals where the key is shown at its own width
# Keys are drawn this wide and scaled with the image they sit under (`with_color_bar`, Rerun's
# `log_key`): a 1242 px KITTI image shown a third of its size in a grid keeps 10 px text.
KEY_WIDTH_PX = 440
KEY_HEIGHT_PX = 56
RAMP_ROWS = (20, 34)  # the ramp's rows in a key: its label above, its ticks and their values below
KEY_BACKGROUND = 24


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float = KEY_TEXT_SCALE) -> None:
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (230, 230, 230), 1, cv2.LINE_AA)


def text_width(text: str, scale: float = KEY_TEXT_SCALE) -> int:
    """Width in pixels of `text` as `_text` draws it."""
    return cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]


def _key_canvas(width: int, label: str, height: int = KEY_HEIGHT_PX) -> tuple[np.ndarray, int, int]:
    """A key's dark canvas with `label` on its own row above the ramp (never over it, however
    long: cut with '...' at the key's width), and the ramp's first and last columns."""
    img = np.full((height, width, 3), KEY_BACKGROUND, np.uint8)
    while label and text_width(label) > width - 8:
        label = label[:-4] + "..." if len(label) > 4 else ""
    _text(img, label, 4, RAMP_ROWS[0] - 6)
    return img, 8, width - 8


def _tick(img: np.ndarray, x: int, text: str) -> None:
    """A tick under the ramp at column x with its value centred below, kept inside the key."""
    W = img.shape[1]
    img[RAMP_ROWS[1] : RAMP_ROWS[1] + 4, min(max(x, 0), W - 1)] = 230
    w = text_width(text)
    _text(img, text, int(min(max(x - w / 2, 1), W - w - 1)), RAMP_ROWS[1] + 18)


def color_bar(
    width: int,
    vmin: float,
    vmax: float,
    colormap: str = "turbo",
    label: str = "disparity (px)",
    height: int = KEY_HEIGHT_PX,
) -> np.ndarray:
    """(height, width, 3) uint8 key of a colour map: `label` on top, the ramp from the map's first
    colour (vmin, left) to its last (vmax, right) and about six labelled ticks under it, on a dark
    background. vmin > vmax is a reversed axis (a flipped cost: high values dark)."""
    img, x0, x1 = _key_canvas(width, label, height)
    n = max(x1 - x0, 2)
    r0, r1 = RAMP_ROWS
    img[r0:r1, x0 : x0 + n] = scalar_to_rgb(np.linspace(0.0, 1.0, n)[None, :].repeat(r1 - r0, 0), 0.0, 1.0, colormap)
    lo, hi = min(vmin, vmax), max(vmin, vmax)
    span = hi - lo
    step = nice_step(span / 6) if span > 0 else 1.0
    t = math.ceil(lo / step) * step
    while t <= hi + 1e-9:
        x = x0 + int(round((t - vmin) / (vmax - vmin) * (n - 1))) if span > 0 else x0
        _tick(img, x, f"{t:g}")
        t += step
    return img


def nice_step(raw: float) -> float:
    """1, 2 or 5 times a power of ten, at least `raw`."""
    power = 10 ** math.floor(math.log10(raw))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= raw)


ERROR_KEY_LABEL = "KITTI error: min(|e| / 3 px, 20 |e| / d), 1 = D1 outlier"


def error_legend(width: int, height: int = KEY_HEIGHT_PX) -> np.ndarray:
    """(height, width, 3) uint8 key of `kitti_error_map`: its ten colours over the bins of the
    normalised error n = min(|e| / 3 px, 20 |e| / d) (1 = the D1 outlier threshold), named on top."""
    img, x0, x1 = _key_canvas(width, ERROR_KEY_LABEL, height)
    n = len(KITTI_ERROR_COLORS)
    edges = np.round(np.linspace(x0, x1, n + 1)).astype(int)  # the bins side by side over the ramp
    r0, r1 = RAMP_ROWS
    every = 1 if (x1 - x0) / n >= 44 else 2  # room for each bin's value, else every other one
    for i, c in enumerate(KITTI_ERROR_COLORS):
        img[r0:r1, edges[i] : edges[i + 1]] = c
        if i % every == 0 or i == n - 1:
            value = KITTI_ERROR_BINS[i]
            text = "1/16" if value == 0.0625 else ("1/8" if value == 0.125 else f"{value:g}")
            _tick(img, int(edges[i]), text + ("+" if i == n - 1 else ""))
    return img


def diverging_rgb(x: np.ndarray, limit: float) -> np.ndarray:
    """(H, W) -> uint8 RGB: -limit blue, 0 white, +limit red (clipped); non-finite black."""
    t = np.clip(np.nan_to_num(np.asarray(x, np.float32) / max(limit, 1e-6), nan=0.0), -1.0, 1.0)
    pos, neg = np.clip(t, 0, 1), np.clip(-t, 0, 1)
    rgb = np.stack([1 - 0.8 * neg, 1 - 0.85 * (pos + neg), 1 - 0.8 * pos], axis=-1)
    rgb = (255 * np.clip(rgb, 0, 1)).astype(np.uint8)
    rgb[~np.isfinite(x)] = 0
    return rgb


def symmetric_limit(x: np.ndarray, low: float, high: float, percentile: float = 99.0) -> float:
    """The colour range +-limit of `diverging_rgb` for `x`: the `percentile` of |x| over its
    nonzero finite values, rounded up to 1, 2 or 5 times a power of ten, within [low, high]."""
    finite = np.abs(np.asarray(x)[np.isfinite(x)])
    finite = finite[finite > 0]
    raw = float(np.percentile(finite, percentile)) if finite.size else low
    return float(min(high, max(low, nice_step(max(raw, 1e-9)))))


def diverging_key(limit: float, label: str, width: int = KEY_WIDTH_PX, height: int = KEY_HEIGHT_PX) -> np.ndarray:
    """The key of `diverging_rgb` over [-limit, limit]: `label` on top, ticks under the ramp."""
    img, x0, x1 = _key_canvas(width, label, height)
    r0, r1 = RAMP_ROWS
    ramp = np.linspace(-limit, limit, max(x1 - x0, 2))[None, :].repeat(r1 - r0, 0)
    img[r0:r1, x0 : x0 + ramp.shape[1]] = diverging_rgb(ramp, limit)
    step = nice_step(limit / 3) if limit > 0 else 1.0
    t = -math.floor(limit / step + 1e-9) * step
    while t <= limit + 1e-9:
        _tick(img, x0 + int(round((t + limit) / (2 * limit) * (ramp.shape[1] - 1))), f"{t:+g}" if t else "0")
        t += step
    return img


def swatch_key(
    entries: list[tuple[str, tuple[int, int, int]]], width: int = KEY_WIDTH_PX, columns: int = 2
) -> np.ndarray:
    """(h, width, 3) uint8 key of named colours: a swatch and its name per entry, in `columns`
    columns (names cut with '...' to their column)."""
    rows = -(-len(entries) // columns)
    img = np.full((8 + 22 * rows, width, 3), KEY_BACKGROUND, np.uint8)
    cell = width // columns
    for i, (name, colour) in enumerate(entries):
        x, y = 6 + (i // rows) * cell, 6 + (i % rows) * 22
        img[y : y + 14, x : x + 18] = colour
        while name and text_width(name) > cell - 30:
            name = name[:-4] + "..." if len(name) > 4 else ""
        _text(img, name, x + 24, y + 12)
    return img


def with_color_bar(image: np.ndarray, bar: np.ndarray) -> np.ndarray:
    """`image` with `bar` stacked below, scaled to the image's width with its aspect kept, so its
    text stays as legible as the image when both are shown smaller."""
    if bar.shape[1] != image.shape[1]:
        height = max(1, round(bar.shape[0] * image.shape[1] / bar.shape[1]))
        shrink = bar.shape[1] > image.shape[1]
        bar = cv2.resize(bar, (image.shape[1], height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return np.concatenate([image, bar], axis=0)
