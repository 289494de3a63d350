"""Procedural stereo pairs with exact, dense disparity, for training from nothing.

A scene is a far background (one slanted plane, or a far wall plus a road whose disparity grows
towards the bottom) and 8-30 foreground objects (ellipses, star polygons, boxes, thin bars, poles,
fences), each with its own texture. Every layer is planar, d = a + b x + c y in left-image pixels,
and owns a mask and a texture tile in left-image coordinates. The left view samples them at
integer x; the right view samples them at the left position that lands on x_r, which has a closed
form for a plane: x_r = x_l - d(x_l, y)  <=>  x_l = (x_r + a + c y) / (1 - b). A z-buffer on
disparity (larger = nearer wins) resolves occlusion in each view, so both disparity maps and the
occlusion mask are exact. Scene parameters come from a numpy generator, pixels from a torch one,
both seeded from the same integer: the same seed gives identical tensors on a given device.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

# scikit-image sample photographs used as textures (never its Middlebury `stereo_motorcycle`).
PHOTO_NAMES = (
    "astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel",
    "coins", "moon", "text", "page", "immunohistochemistry", "hubble_deep_field", "retina",
)  # fmt: skip
TEXTURES = ("noise", "stripes", "checker", "blobs", "gradient", "photo")
SHAPES = ("ellipse", "polygon", "box", "thin")


@dataclass(frozen=True)
class ProceduralStereoConfig:
    """Scene, texture and camera knobs. Lengths and disparities in pixels unless stated."""

    height: int = 256  # image height
    width: int = 512  # image width
    max_disparity: int = 192  # every disparity (both views) lies in [0, max_disparity)
    num_objects: tuple[int, int] = (8, 30)  # foreground objects per scene, inclusive range
    wide_prob: float = 0.3  # share of scenes whose nearest objects reach up to max_disparity
    narrow_ceiling: tuple[float, float] = (40.0, 90.0)  # disparity ceiling of the other, KITTI-like scenes
    background_max: float = 0.3  # far background's largest disparity, as a fraction of the scene ceiling
    road_prob: float = 0.5  # background = far wall + road ramp (else one slanted plane)
    object_radius: tuple[float, float] = (0.04, 0.45)  # object radius / image height, log-uniform
    shape_weights: tuple[float, float, float, float] = (0.25, 0.3, 0.2, 0.25)  # ellipse, polygon, box, thin
    thin_width: tuple[float, float] = (1.0, 6.0)  # width of bars, poles and fence slats
    pole_prob: float = 0.6  # thin objects that are near-vertical poles (else bars at any angle)
    fence_prob: float = 0.15  # thin objects that are a row of parallel slats
    max_slope: float = 0.15  # largest |grad d| of an object plane, disparity px per image px
    fronto_prob: float = 0.3  # objects of constant disparity
    texture_weights: tuple[float, ...] = (0.35, 0.15, 0.1, 0.15, 0.1, 0.15)  # as TEXTURES
    low_texture_prob: float = 0.1  # layers that are nearly flat with faint noise (overrides the weights)
    photometric: bool = True  # per-view differences below; False: right(x - d) == left(x) but for resampling
    gain: tuple[float, float] = (0.8, 1.2)  # brightness gain per view
    colour_shift: float = 0.05  # per-channel gain within 1 +- this, per view
    gamma: tuple[float, float] = (0.8, 1.25)  # gamma per view
    noise_std: tuple[float, float] = (0.0, 0.02)  # additive Gaussian noise std per view, intensity units
    blur_prob: float = 0.3  # chance that a view is blurred
    blur_sigma: tuple[float, float] = (0.3, 1.0)  # Gaussian blur sigma when it is
    occlusion: bool = True  # also return `occlusion` (one more pass over the layers)

    def __post_init__(self) -> None:
        if self.height < 8 or self.width < 8 or self.max_disparity < 2:
            raise ValueError(f"{self.height}x{self.width} image, max_disparity {self.max_disparity}: too small")
        if len(self.texture_weights) != len(TEXTURES) or sum(self.texture_weights) <= 0:
            raise ValueError(f"texture_weights needs {len(TEXTURES)} weights ({', '.join(TEXTURES)})")
        if len(self.shape_weights) != len(SHAPES) or sum(self.shape_weights) <= 0:
            raise ValueError(f"shape_weights needs {len(SHAPES)} weights ({', '.join(SHAPES)})")
        if not 0 <= self.num_objects[0] <= self.num_objects[1]:
            raise ValueError(f"num_objects {self.num_objects} is not a (low, high) range")
        if not 0 < self.object_radius[0] <= self.object_radius[1]:
            raise ValueError(f"object_radius {self.object_radius} is not a (low, high) range above 0")


@dataclass
class _Shape:
    """Analytic mask in a rotated frame: u along (cos, sin), v along (-sin, cos), half-sizes ax, ay."""

    kind: str  # 'ellipse' | 'box' | 'fence' | 'polygon'
    cx: float
    cy: float
    cos: float
    sin: float
    ax: float  # polygon: unused (1)
    ay: float  # polygon: v is divided by it (aspect)
    period: float = 0.0  # fence: slat spacing along u
    slat: float = 0.0  # fence: slat width
    edges: Tensor | None = None  # polygon (3, K): inside edge k iff A u + B v >= C, k = angular sector
    verts: np.ndarray | None = None  # polygon (2, K) vertices (u, v), for extent()

    def __post_init__(self) -> None:  # numpy scalars would each cost a tensor conversion per op
        for k in ("cx", "cy", "cos", "sin", "ax", "ay", "period", "slat"):
            setattr(self, k, float(getattr(self, k)))

    def inside(self, x: Tensor, y: Tensor) -> Tensor:
        """Boolean mask at left-image points (x, y), broadcasting shapes."""
        dx, dy = x - self.cx, y - self.cy
        u = dx * self.cos + dy * self.sin
        v = dy * self.cos - dx * self.sin
        v = v / self.ay if self.kind == "polygon" else v
        if self.kind == "ellipse":
            return (u * (1 / self.ax)).square_() + (v * (1 / self.ay)).square_() <= 1.0
        if self.kind == "polygon":  # star polygon, vertices at equal angles: the sector is one floor
            K = self.edges.shape[1]
            k = torch.atan2(v, u).mul_(K / (2 * math.pi)).floor_().long().remainder_(K)
            A, B, C = (torch.take(e, k) for e in self.edges)
            return A * u + B * v >= C
        inbox = (u.abs() <= self.ax) & (v.abs() <= self.ay)
        if self.kind == "fence":
            return inbox & (torch.remainder(u + self.ax, self.period) < self.slat)
        return inbox

    def extent(self) -> tuple[float, float, float, float]:
        """Bounding box (x_min, x_max, y_min, y_max) in left-image pixels."""
        c, s = self.cos, self.sin
        if self.kind == "ellipse":
            ex, ey = math.hypot(self.ax * c, self.ay * s), math.hypot(self.ax * s, self.ay * c)
            return self.cx - ex, self.cx + ex, self.cy - ey, self.cy + ey
        if self.kind == "polygon":
            u, v = self.verts[0], self.verts[1] * self.ay
        else:
            u, v = np.array([-1, 1, 1, -1]) * self.ax, np.array([-1, -1, 1, 1]) * self.ay
        x, y = self.cx + u * c - v * s, self.cy + u * s + v * c
        return x.min(), x.max(), y.min(), y.max()


@dataclass
class _Layer:
    """Planar layer: disparity a + b x + c y where `shape` holds (everywhere if None); texture `tile`
    (3, y1 - y0, x1 - x0) covers left-image columns [x0, x1), rows [y0, y1); right-view columns
    [xr0, xr1) can show it."""

    a: float
    b: float
    c: float
    shape: _Shape | None
    x0: int
    y0: int
    tile: Tensor
    xr0: int
    xr1: int
    d_max: float  # largest disparity over the tile
    offset: int  # where the flattened tile starts in the scene's atlas

    @property
    def x1(self) -> int:
        return self.x0 + self.tile.shape[2]

    @property
    def y1(self) -> int:
        return self.y0 + self.tile.shape[1]


class _Scene:
    """Draws one scene's layers: `rng` gives the parameters, crops of `bank` (a normal-noise image
    shared by the batch, cheaper than fresh draws per tile) the pixels."""

    def __init__(self, cfg: ProceduralStereoConfig, rng: np.random.Generator, bank: Tensor) -> None:
        self.cfg, self.rng, self.bank, self.dev = cfg, rng, bank, bank.device
        H, hi = cfg.height, cfg.max_disparity - 1.0
        wide = rng.random() < cfg.wide_prob
        self.ceiling = hi * rng.uniform(0.6, 1.0) if wide else min(hi, rng.uniform(*cfg.narrow_ceiling))
        self.canvas_w = cfg.width + math.ceil(self.ceiling) + 2  # right view reaches x_l = x_r + d
        self.layers: list[_Layer] = []
        # Background layers (shape None) come first and split the rows between them: a far wall, and
        # below the horizon y_h a road of the same lateral tilt whose disparity grows downwards.
        bg_hi = cfg.background_max * self.ceiling
        b, c = rng.uniform(-1, 1, 2) * 0.5 * bg_hi / self.canvas_w
        wall = self._fit(rng.uniform(0, bg_hi), b, c, (0, self.canvas_w, 0, H - 1), 0.0, bg_hi)
        self.planes, wall_rows = [(wall, -math.inf)], H
        if rng.random() < cfg.road_prob:
            a, b, c = wall
            y_h = rng.uniform(0.25, 0.6) * H
            bottom = max(a + b * self.canvas_w, a) + c * (H - 1)
            k = max(0.0, rng.uniform(0.5, 1.0) * self.ceiling - bottom) / (H - 1 - y_h)
            if k > 0:  # the road is nearer than the wall exactly on rows below y_h
                self.planes.append(((a - k * y_h, b, c + k), y_h))
                wall_rows = int(y_h) + 1
        self._add(wall, None, (0, self.canvas_w, 0, wall_rows))
        if len(self.planes) > 1:
            self._add(self.planes[1][0], None, (0, self.canvas_w, wall_rows, H))
        for _ in range(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1)):
            self._add_object()

    def _background_at(self, x: float, y: float) -> float:
        return max(a + b * x + c * y for (a, b, c), y_h in self.planes if y >= y_h)

    @staticmethod
    def _fit(a: float, b: float, c: float, box: tuple, lo: float, hi: float) -> tuple[float, float, float]:
        """Shrink the slope, then shift, so that a + b x + c y is in [lo, hi] over box (x0, x1, y0, y1)."""
        xs, ys = np.array(box[:2], float)[:, None], np.array(box[2:], float)[None, :]
        vals = a + b * xs + c * ys
        if (span := vals.max() - vals.min()) > hi - lo:
            f = (hi - lo) / span
            a, b, c = a + (1 - f) * (b * xs.mean() + c * ys.mean()), b * f, c * f
            vals = a + b * xs + c * ys
        return a + max(0.0, lo - vals.min()) - max(0.0, vals.max() - hi), b, c

    def _add(self, plane: tuple, shape: _Shape | None, box: tuple) -> None:
        """Clip `box` (x0, x1, y0, y1, exclusive ends) to what either view can see and add the layer."""
        a, b, c = plane
        x0, x1 = max(0, int(box[0])), min(self.canvas_w, int(box[1]))
        y0, y1 = max(0, int(box[2])), min(self.cfg.height, int(box[3]))
        if x1 - x0 < 2 or y1 <= y0:
            return
        cx, cy = np.array([x0, x1 - 1, x0, x1 - 1], float), np.array([y0, y0, y1 - 1, y1 - 1], float)
        d = a + b * cx + c * cy
        x1 = min(x1, self.cfg.width + math.ceil(d.max()) + 2)  # no view shows x_l beyond W - 1 + d
        if x1 - x0 < 2:
            return
        cx = np.minimum(cx, x1 - 1)
        d = a + b * cx + c * cy
        xr = cx - d  # right-view columns of the corners; x_r is affine in (x, y)
        xr0, xr1 = max(0, math.floor(xr.min()) - 1), min(self.cfg.width, math.ceil(xr.max()) + 2)
        tile = self._texture(y1 - y0, x1 - x0)
        offset = self.layers[-1].offset + self.layers[-1].tile[0].numel() if self.layers else 0
        a, b, c, d_max = float(a), float(b), float(c), float(d.max())
        self.layers.append(_Layer(a, b, c, shape, x0, y0, tile, xr0, xr1, d_max, offset))

    @cached_property
    def atlas(self) -> Tensor:
        """All tiles flattened side by side, (3, N): colour is looked up once per pixel, for the winner."""
        return torch.cat([L.tile.reshape(3, -1) for L in self.layers], 1)

    def _add_object(self) -> None:
        cfg, rng, H, W = self.cfg, self.rng, self.cfg.height, self.cfg.width
        kind = SHAPES[_pick(rng, cfg.shape_weights)]
        r = H * math.exp(rng.uniform(*np.log(cfg.object_radius)))
        cx, cy = rng.uniform(-0.1, 1.1) * W, rng.uniform(-0.05, 1.05) * H
        theta, extra = rng.uniform(0, math.pi), {}
        if kind == "ellipse":
            ax, ay = r, r * rng.uniform(0.3, 1.0)
        elif kind == "box":
            ax, ay = r * rng.uniform(0.4, 1.0), r * rng.uniform(0.4, 1.0)
            theta = 0.0 if rng.random() < 0.5 else theta
        elif kind == "polygon":  # K vertices at equal angles, random radii: near-convex or a star
            K = int(rng.integers(3, 11))
            rad = r * rng.uniform(0.85 if rng.random() < 0.5 else 0.35, 1.0, K)
            ang = 2 * np.pi * np.arange(K) / K
            pu, pv = rad * np.cos(ang), rad * np.sin(ang)
            eu, ev = np.roll(pu, -1) - pu, np.roll(pv, -1) - pv  # edge k: vertex k -> k + 1 (CCW)
            edges = np.stack([-ev, eu, eu * pv - ev * pu])
            ax, ay = 1.0, rng.uniform(0.5, 1.0)
            edges = torch.tensor(edges, dtype=torch.float32, device=self.dev)
            extra = {"edges": edges, "verts": np.stack([pu, pv])}
        else:  # thin: pole, bar or fence
            width = rng.uniform(*cfg.thin_width)
            ax, ay = width / 2, H * rng.uniform(0.1, 0.6)
            theta = rng.uniform(-0.35, 0.35) if rng.random() < cfg.pole_prob else theta
            kind = "box"
            if rng.random() < cfg.fence_prob:
                period = width * rng.uniform(2.0, 5.0) + 2.0
                kind, ay, extra = "fence", ay * rng.uniform(0.2, 0.6), {"period": period, "slat": width}
                ax = min(W * rng.uniform(0.05, 0.3), period * 20) / 2
                theta += math.pi / 2 if rng.random() < 0.3 else 0.0  # slats upright or rails lying
        shape = _Shape(kind, cx, cy, math.cos(theta), math.sin(theta), ax, ay, **extra)
        x_lo, x_hi, y_lo, y_hi = shape.extent()
        box = (math.floor(x_lo) - 1, math.ceil(x_hi) + 2, math.floor(y_lo) - 1, math.ceil(y_hi) + 2)
        bg = self._background_at(cx, cy)
        d0 = bg + (self.ceiling - bg) * rng.random() ** 1.5  # in front of the background, far ones commoner
        g = 0.0 if rng.random() < cfg.fronto_prob else cfg.max_slope * rng.random() ** 2
        psi = rng.uniform(0, 2 * np.pi)
        b, c = g * math.cos(psi), g * math.sin(psi)
        corners = (box[0], box[1] - 1, box[2], box[3] - 1)
        plane = self._fit(d0 - b * cx - c * cy, b, c, corners, 0.0, self.ceiling)
        self._add(plane, shape, box)

    # ---- textures: (3, h, w) float32, about [0, 1], over a layer's tile ----

    def _texture(self, h: int, w: int) -> Tensor:
        rng, cfg = self.rng, self.cfg
        c1, c2 = self._colour(), self._colour()
        if rng.random() < cfg.low_texture_prob:
            return torch.add(c1, self._noise(h, w), alpha=rng.uniform(0.003, 0.015))
        kind = TEXTURES[_pick(rng, cfg.texture_weights)]
        if kind == "photo" and (pool := _photo_pool(str(self.dev))):
            tex = self._photo(pool, h, w)
        elif kind in ("stripes", "checker", "gradient"):
            th = rng.uniform(0, np.pi)
            ys = torch.arange(h, device=self.dev, dtype=torch.float32)[:, None]
            xs = torch.arange(w, device=self.dev, dtype=torch.float32)[None, :]
            t, s = xs * math.cos(th) + ys * math.sin(th), ys * math.cos(th) - xs * math.sin(th)
            f = math.pi / math.exp(rng.uniform(math.log(3.0), math.log(40.0)))  # pi / period in px
            if kind == "stripes":
                k = float(rng.uniform(1, 8))  # edge sharpness: sine to near-square wave
                m = torch.tanh(torch.sin(t * (2 * f) + float(rng.uniform(0, 6.3))).mul_(k))
                m = m.mul_(0.5 / math.tanh(k)).add_(0.5)
            elif kind == "checker":
                m = (torch.sin(t * f).sign() * torch.sin(s * f).sign()).mul_(0.5).add_(0.5)
            else:
                m = (t - t.min()) / float(h + w)
            tex = torch.addcmul(c1, c2 - c1, m)
        elif kind == "blobs":
            m = torch.sigmoid(float(rng.uniform(2, 10)) * self._fractal(h, w, rng.uniform(3, 8), 4, 0.5))
            tex = torch.addcmul(c1, c2 - c1, m)
        else:  # multi-scale value noise; a per-channel contrast makes it vary in colour too
            finest, octaves = float(rng.choice([1.5, 2.0, 3.0, 4.0])), int(rng.integers(3, 6))
            lum = self._fractal(h, w, finest, octaves, rng.uniform(0.4, 0.85))
            tint = rng.uniform(0.4, 1.6, (3, 1, 1)) * rng.uniform(0.05, 0.3)
            tex = torch.addcmul(c1, lum, torch.as_tensor(tint, dtype=torch.float32, device=self.dev))
        return tex.add_(self._noise(h, w), alpha=rng.uniform(0.0, 0.02))  # clamped once per view, later

    def _colour(self) -> Tensor:
        base = self.rng.uniform(0.05, 0.95, 4)
        grey = (base[0] + base[1] + base[2]) / 3
        base = grey + base[3] * (base[:3] - grey)  # random saturation
        return torch.as_tensor(base[:, None, None], dtype=torch.float32, device=self.dev)

    def _noise(self, h: int, w: int) -> Tensor:
        """(h, w) standard-normal noise: a random crop of the bank."""
        y, x = self.rng.integers(0, (self.bank.shape[0] - h + 1, self.bank.shape[1] - w + 1))
        return self.bank[y : y + h, x : x + w]

    def _fractal(self, h: int, w: int, finest: float, octaves: int, rough: float) -> Tensor:
        """(1, h, w) value-noise octaves of period finest * 2^k px, summed coarse to fine; std ~ 1."""
        acc, total = None, 0.0
        for k in reversed(range(octaves)):
            s, amp = finest * 2**k, float(rough) ** k
            size = (h, w) if s <= 1 else (math.ceil(h / s) + 1, math.ceil(w / s) + 1)
            n = self._noise(*size)[None, None] * amp
            acc = n if acc is None else F.interpolate(acc, size=size, mode="bilinear", align_corners=True).add_(n)
            total += amp * amp
        if acc.shape[2:] != (h, w):
            acc = F.interpolate(acc, size=(h, w), mode="bilinear", align_corners=True)
        return acc[0].mul_(1.3 / math.sqrt(total))  # 1.3: bilinear upsampling lowers the std

    def _photo(self, pool: list[Tensor], h: int, w: int) -> Tensor:
        rng = self.rng
        img = pool[rng.integers(len(pool))]
        s = math.exp(rng.uniform(math.log(0.4), math.log(1.5)))  # photo pixels per tile pixel
        s = min(s, (img.shape[1] - 1) / h, (img.shape[2] - 1) / w)
        ch, cw = max(2, int(h * s)), max(2, int(w * s))
        y, x = rng.integers(0, img.shape[1] - ch + 1), rng.integers(0, img.shape[2] - cw + 1)
        crop = img[:, y : y + ch, x : x + cw]
        crop = crop[rng.permutation(3)] if rng.random() < 0.3 else crop
        crop = crop.flip(2) if rng.random() < 0.5 else crop
        crop = F.interpolate(crop[None], size=(h, w), mode="bilinear", align_corners=False)[0]
        gain = torch.as_tensor(rng.uniform(0.7, 1.3, (3, 1, 1)), dtype=torch.float32, device=self.dev)
        return (crop * gain).add_(float(rng.uniform(-0.1, 0.1)))


def _pick(rng: np.random.Generator, weights: tuple[float, ...]) -> int:
    """Index drawn with probability proportional to `weights` (rng.choice(p=...) is slow)."""
    cum = np.cumsum(weights)
    return min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(weights) - 1)


@lru_cache(maxsize=4)
def _photo_pool(device: str) -> list[Tensor]:
    """scikit-image's sample photographs as (3, h, w) float32 tensors, longest side <= 512; [] without it."""
    try:
        import cv2
        import skimage.data
    except ImportError:
        warnings.warn("photo textures need scikit-image (pip install scikit-image): noise instead", stacklevel=2)
        return []
    pool = []
    for name in PHOTO_NAMES:
        img = getattr(skimage.data, name)()
        img = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3]
        f = 512 / max(img.shape[:2])
        img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else img
        pool.append(torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div(255).to(device))
    return pool


def _composite(scene: _Scene, view: str, query: Tensor | None = None) -> tuple[Tensor | None, Tensor]:
    """Z-buffer the layers in one view: (rgb (3, H, W) or None, disparity (H, W)).

    view 'left' samples at integer left columns, 'right' at integer right columns; 'query' returns
    the right view's winning disparity at fractional right columns `query` (H, W), without colour.
    Layers only compete on disparity and leave the atlas position of their texture sample; colour
    is read once at the end, linearly between two tile columns in the right view.
    """
    cfg, dev = scene.cfg, scene.dev
    H, W = cfg.height, cfg.width
    xs = torch.arange(W, device=dev, dtype=torch.float32)[None, :]
    ys = torch.arange(H, device=dev, dtype=torch.float32)[:, None]
    # Background layers split the rows and fill them: they are copied, not z-tested. A plane never
    # hides a point in front of it and a visible point is in front of the background, so 'query'
    # skips them; it needs left columns x whose x - D lands in [xr0, xr1) and whose D is below the
    # layer's: x < xr1 + d_max.
    z = torch.full((H, W), -1.0, device=dev) if view == "query" else torch.empty(H, W, device=dev)
    atlas = scene.atlas if view != "query" else None
    # integer-valued atlas positions must stay exact in float32
    pos_dtype = torch.float32 if atlas is None or atlas.shape[1] < 2**24 else torch.float64
    pos = torch.empty(H, W, device=dev, dtype=pos_dtype)
    frac = torch.empty(H, W, device=dev) if view == "right" else None
    for L in scene.layers:
        y0, y1 = L.y0, L.y1
        if view == "left":
            c0, c1 = L.x0, min(L.x1, W)
        elif view == "right":
            c0, c1 = L.xr0, L.xr1
        elif L.shape is None:
            continue
        else:
            c0, c1 = L.xr0, min(W, L.xr1 + math.ceil(L.d_max) + 1)
        if c1 <= c0:
            continue
        h = L.a + L.c * ys[y0:y1]
        if view == "left":
            xl = xs[:, c0:c1]
        else:
            xl = ((xs[:, c0:c1] if view == "right" else query[y0:y1, c0:c1]) + h) * (1.0 / (1.0 - L.b))
        d = (L.b * xl + h).expand(y1 - y0, c1 - c0)
        if view != "query":
            row = (ys[y0:y1] - L.y0).to(pos_dtype) * L.tile.shape[2] + (L.offset - L.x0)
            if view == "right":
                col = xl.floor().clamp_(L.x0, L.x1 - 2)
                w = (xl - col).clamp_(0, 1)
            else:
                col = xl
            p = (row + col).expand(y1 - y0, c1 - c0)
        if L.shape is None:
            z[y0:y1, c0:c1] = d
            pos[y0:y1, c0:c1] = p
            if frac is not None:
                frac[y0:y1, c0:c1] = w
            continue
        # outside the shape, push d far behind everything (and keep it exact inside)
        d = torch.sub(d, (~L.shape.inside(xl, ys[y0:y1])).float(), alpha=1e4)
        zs = z[y0:y1, c0:c1]
        win = d > zs
        z[y0:y1, c0:c1] = torch.maximum(zs, d)
        if view != "query":
            win = win.to(pos_dtype)
            ps = pos[y0:y1, c0:c1]
            ps.addcmul_(win, p - ps)
            if frac is not None:
                fs = frac[y0:y1, c0:c1]
                fs.addcmul_(win.float(), w - fs)
    if atlas is None:
        return None, z
    i0 = pos.round_().long().view(-1)  # round: the blend above is exact only up to float rounding
    rgb = atlas.index_select(1, i0)
    if frac is not None:
        rgb.addcmul_(frac.view(1, -1), atlas.index_select(1, i0 + 1) - rgb)
    return rgb.view(3, H, W), z


def _photometric(img: Tensor, cfg: ProceduralStereoConfig, rng: np.random.Generator, bank: Tensor, rows: int) -> Tensor:
    """Per-sample blur, colour gain, gamma and noise on (B, 3, H, W) in [0, 1], in place.

    Noise is cropped from `bank` starting at rows [rows, rows + 32): give each view its own range so
    that the two views never share a noise row.
    """
    B, _, H, W = img.shape
    for i in np.flatnonzero(rng.random(B) < cfg.blur_prob):  # separable Gaussian, radius 2
        k = np.exp(-(np.arange(-2, 3) ** 2) / (2 * rng.uniform(*cfg.blur_sigma) ** 2)).tolist()
        x = F.pad(img[i : i + 1], (2, 2, 2, 2), mode="replicate")[0]
        for dim, n in ((2, W), (1, H)):
            out = x.narrow(dim, 2, n) * k[2]
            for j in (0, 1, 3, 4):
                out.add_(x.narrow(dim, j, n), alpha=k[j])
            x = out
        img[i] = x / sum(k) ** 2
    shift = rng.uniform(1 - cfg.colour_shift, 1 + cfg.colour_shift, (B, 3))
    gain, gamma = (
        torch.as_tensor(a, dtype=torch.float32, device=img.device)[:, :, None, None]
        for a in (rng.uniform(*cfg.gain, (B, 1)) * shift, rng.uniform(*cfg.gamma, (B, 1)))
    )
    img.mul_(gain).clamp_(1e-6, 1).log_().mul_(gamma).exp_()  # x^gamma as exp(gamma log x): 3x faster
    for i, std in enumerate(rng.uniform(*cfg.noise_std, B)):
        for ch in range(3):
            y, x = rows + rng.integers(0, 32), rng.integers(0, bank.shape[1] - W + 1)
            img[i, ch].add_(bank[y : y + H, x : x + W], alpha=float(std))
    return img


def _seed(seed_or_generator: int | torch.Generator) -> int:
    if isinstance(seed_or_generator, torch.Generator):
        g = seed_or_generator
        return int(torch.randint(0, 2**62, (1,), generator=g, device=g.device).item())
    return int(seed_or_generator)


def generate_batch(
    batch_size: int,
    seed_or_generator: int | torch.Generator,
    config: ProceduralStereoConfig = ProceduralStereoConfig(),  # noqa: B008 (frozen, so shared safely)
    device: str | torch.device = "cpu",
) -> dict[str, Tensor]:
    """A batch of procedural stereo pairs with exact ground truth.

    Returns `left`, `right` (B, 3, H, W) float32 RGB in [0, 1]; `disparity` (B, 1, H, W) float32
    left-view disparity in pixels, dense (every pixel valid), in [0, max_disparity);
    `disparity_right` (B, 1, H, W) the right view's, likewise; and when `config.occlusion`,
    `occlusion` (B, 1, H, W) bool, True where a left pixel is hidden in the right view (behind a
    nearer surface, or x - d < 0). Same seed and device give identical tensors.
    """
    seed, dev = _seed(seed_or_generator), torch.device(device)
    rng, gen = np.random.default_rng(seed), torch.Generator(device=dev).manual_seed(seed)
    H, W = config.height, config.width
    bank = torch.randn((H + 64, W + config.max_disparity + 64), generator=gen, device=dev)
    out: dict[str, list[Tensor]] = {k: [] for k in ("left", "right", "disparity", "disparity_right")}
    out["occlusion"] = []
    xs = torch.arange(W, device=dev, dtype=torch.float32)
    for _ in range(batch_size):
        scene = _Scene(config, rng, bank)
        left, disp = _composite(scene, "left")
        right, disp_r = _composite(scene, "right")
        out["left"].append(left)
        out["right"].append(right)
        out["disparity"].append(disp[None])
        out["disparity_right"].append(disp_r[None])
        if config.occlusion:
            q = xs - disp
            _, dq = _composite(scene, "query", q)
            out["occlusion"].append(((q < 0) | (dq > disp + 1e-3))[None])
    batch = {k: torch.stack(v) for k, v in out.items() if v}
    for view, rows in (("left", 0), ("right", 32)):  # disjoint bank rows: the views share no noise
        if config.photometric:
            _photometric(batch[view], config, rng, bank, rows)
        batch[view].clamp_(0, 1)  # textures may overshoot slightly
    return batch


class ProceduralStereoDataset(torch.utils.data.Dataset):
    """Map-style dataset of procedural samples: item i is generate_batch(1, base_seed + i) unbatched,
    a dict of (3, H, W) / (1, H, W) tensors. Safe with DataLoader workers (no shared state)."""

    def __init__(
        self,
        config: ProceduralStereoConfig = ProceduralStereoConfig(),  # noqa: B008 (frozen)
        length: int = 100_000,
        base_seed: int = 0,
    ) -> None:
        self.config, self.length, self.base_seed = config, length, base_seed

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Tensor]:
        if not 0 <= index < self.length:
            raise IndexError(f"index {index} outside 0..{self.length - 1}")
        return {k: v[0] for k, v in generate_batch(1, self.base_seed + index, self.config).items()}
