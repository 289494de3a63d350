"""Fused CPU kernels (kernels.cpp), compiled on first use with the system's g++ and loaded with ctypes.

PyTorch's CPU inference spends most of MSCVNet's time in passes over memory, not arithmetic:
a GroupNorm, then a separate ReLU pass, then a copy for a dtype change. The kernels here do
such a sequence in one or two passes and compute the same function (tests/ops/test_native.py
compares each with the PyTorch path it replaces). No torch headers: the library builds in
about a second, with `-march=native` for the machine it runs on, and is cached under
`~/.cache/mscv_viz/native` (or $MSCV_VIZ_CACHE/native) keyed by the source, the flags and the
CPU's feature flags. OpenMP threads come from the libgomp PyTorch has already loaded.

Where g++ is missing or the build fails, `library()` returns None (with one warning) and every
caller falls back to its PyTorch path; MSCV_VIZ_NATIVE=0 turns the kernels off.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("kernels.cpp")
FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp", "-shared", "-fPIC", "-std=c++17")
ABI_VERSION = 1
SUPPORTED_DTYPES = (torch.float32, torch.bfloat16)
_i64, _f32, _ptr = ctypes.c_int64, ctypes.c_float, ctypes.c_void_p
SIGNATURES = {
    "mscv_group_norm_act_f32": [_ptr, _ptr, _i64, _i64, _i64, _i64, _ptr, _ptr, _f32, ctypes.c_int],
    "mscv_group_norm_act_bf16": [_ptr, _ptr, _i64, _i64, _i64, _i64, _ptr, _ptr, _f32, ctypes.c_int],
    "mscv_census_ad_planar_f32": [_ptr] * 6 + [_i64] * 4 + [_ptr, _i64, _i64],
    "mscv_census_ad_planar_bf16": [_ptr] * 6 + [_i64] * 4 + [_ptr, _i64, _i64],
    "mscv_head_pool_f32": [_ptr, _ptr] + [_i64] * 4 + [_ptr, _ptr],
    "mscv_head_pool_bf16": [_ptr, _ptr] + [_i64] * 4 + [_ptr, _ptr],
    "mscv_head_finish_f32": [_ptr, _ptr] + [_i64] * 5 + [_ptr, _ptr, _ptr, _f32] + [_ptr] * 3 + [_i64, _i64, _ptr],
    "mscv_head_finish_bf16": [_ptr, _ptr] + [_i64] * 5 + [_ptr, _ptr, _ptr, _f32] + [_ptr] * 3 + [_i64, _i64, _ptr],
    "mscv_box_mix": [_ptr] + [_i64] * 4 + [_ptr, _ptr, _i64, _ptr],
    "mscv_cat_channels": [_ptr, _ptr, _i64, _i64, _i64, _ptr],
    "mscv_fill_inconsistent": [_ptr, _ptr, _i64, _i64, _ptr],
    "mscv_correlation_f32": [_ptr, _ptr] + [_i64] * 5 + [_ptr],
    "mscv_correlation_bf16": [_ptr, _ptr] + [_i64] * 5 + [_ptr],
    "mscv_right_softargmin": [_ptr] + [_i64] * 6 + [_ptr],
    "mscv_lr_verdicts": [_ptr, _ptr] + [_i64] * 5 + [_f32, _i64, _i64, _ptr],
    "mscv_prepare_pair_f32": [_ptr, _ptr, _ptr] + [_i64] * 5 + [_f32, _f32] + [_ptr] * 4,
    "mscv_prepare_pair_bf16": [_ptr, _ptr, _ptr] + [_i64] * 5 + [_f32, _f32] + [_ptr] * 4,
}


def enabled() -> bool:
    """True where the kernels are switched on (MSCV_VIZ_NATIVE is not 0) and built."""
    return os.environ.get("MSCV_VIZ_NATIVE", "1") != "0" and library() is not None


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled kernels, built on first call; None (with a warning) where that fails."""
    compiler = os.environ.get("CXX", "g++")
    if shutil.which(compiler) is None:
        log.warning("native kernels off: no C++ compiler %r found (install g++); using the PyTorch paths", compiler)
        return None
    try:
        path = _cache_dir() / f"kernels-{_build_key(compiler)}.so"  # an unwritable cache is an OSError too
        if not path.is_file():
            _compile(compiler, path)
        lib = ctypes.CDLL(str(path))
    except (OSError, subprocess.CalledProcessError) as err:
        detail = getattr(err, "stderr", "") or err
        log.warning("native kernels off: building %s failed (%s); using the PyTorch paths", SOURCE.name, detail)
        return None
    if lib.mscv_abi_version() != ABI_VERSION:
        log.warning("native kernels off: %s has ABI %d, expected %d", path, lib.mscv_abi_version(), ABI_VERSION)
        return None
    for name, argtypes in SIGNATURES.items():
        getattr(lib, name).argtypes = argtypes
        getattr(lib, name).restype = None
    return lib


def _cache_dir() -> Path:
    root = os.environ.get("MSCV_VIZ_CACHE") or Path.home() / ".cache" / "mscv_viz"
    path = Path(root) / "native"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _build_key(compiler: str) -> str:
    """Hash of the source, compiler, flags and CPU features: -march=native code is per machine."""
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(" ".join((compiler, *FLAGS)).encode())
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        flags = torch.backends.cpu.get_cpu_capability()
    h.update(flags.encode())
    return h.hexdigest()[:16]


def _compile(compiler: str, path: Path) -> None:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        staged = Path(tmp) / path.name
        subprocess.run(
            [compiler, *FLAGS, "-o", str(staged), str(SOURCE)], check=True, capture_output=True, text=True
        )
        staged.replace(path)  # atomic: a concurrent build never loads a half-written file
    log.info("built native kernels in %.1f s: %s", time.perf_counter() - start, path)


def pointer(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _for_dtype(lib: ctypes.CDLL, name: str, dtype: torch.dtype):
    """The kernel `name`_bf16 or `name`_f32 for tensors of `dtype`."""
    return getattr(lib, f"{name}_bf16" if dtype == torch.bfloat16 else f"{name}_f32")


def _native_ok(*tensors: torch.Tensor | None) -> bool:
    """Whether the kernels may run on these tensors: built and on, no autograd or graph capture
    (tracing, torch.compile, ONNX export take the PyTorch path), CPU, one supported dtype."""
    if torch.is_grad_enabled() or torch.jit.is_tracing() or torch.compiler.is_compiling():
        return False
    present = [t for t in tensors if t is not None]
    if any(t.device.type != "cpu" or t.dtype != present[0].dtype for t in present):
        return False
    return present[0].dtype in SUPPORTED_DTYPES and enabled()


def _is_channels_last(t: torch.Tensor) -> bool:
    """Dense (N, H, W, C) memory (strides checked exactly: no size-1 ambiguity)."""
    if t.dim() != 4:
        return False
    N, C, H, W = t.shape
    return t.stride() == (H * W * C, 1, W * C, C)


def group_norm_act(
    x: torch.Tensor,
    num_groups: int,
    weight: torch.Tensor | None,
    bias: torch.Tensor | None,
    eps: float,
    relu: bool,
    residual: torch.Tensor | None = None,
) -> torch.Tensor:
    """relu?(group_norm(x) + residual?), computed IN PLACE in x where the kernel applies.

    The kernel takes channels-last fp32 / bf16 x (and residual of the same layout and dtype) at
    inference; anything else goes through F.group_norm (+ add, + relu) and returns a new tensor.
    """
    lib = library() if _native_ok(x, residual) else None
    dense = _is_channels_last(x) and (residual is None or (_is_channels_last(residual) and residual.shape == x.shape))
    if lib is None or not dense or x.shape[1] % num_groups:
        y = torch.nn.functional.group_norm(x, num_groups, weight, bias, eps)
        if residual is not None:
            y = y + residual
        return torch.relu_(y) if relu else y
    N, C, H, W = x.shape
    params = [None if p is None else p.detach().float().contiguous() for p in (weight, bias)]
    kernel = _for_dtype(lib, "mscv_group_norm_act", x.dtype)
    kernel(x.data_ptr(), pointer(residual), N, H * W, C, num_groups, *map(pointer, params), eps, int(relu))
    return x


def prepare_pair(
    left: torch.Tensor, right: torch.Tensor, padded: tuple[int, int], mean: float, std: float, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """MSCVNet's input preparation in one pass: the (B, 3, H, W) fp32 pair (any strides)
    replicate-padded to `padded` = (Hp, Wp), then

    - full: both views normalised, (x - mean) / std, (2B, 3, Hp, Wp) channels-last in `dtype`,
    - half: their 2 x 2 means, (2B, 3, Hp/2, Wp/2) channels-last fp32,
    - yuv: rgb_to_yuv(half), (2B, 3, Hp/2, Wp/2) contiguous fp32,
    - left_half_normalised: the left half normalised, (B, 3, Hp/2, Wp/2) channels-last in `dtype`.

    Left views first, then right. None where the kernel does not apply."""
    lib = library() if _native_ok(left, right) and left.dtype == torch.float32 else None
    if lib is None or dtype not in SUPPORTED_DTYPES or left.shape != right.shape or left.stride() != right.stride():
        return None
    B, C, H, W = left.shape
    Hp, Wp = padded
    if C != 3 or Hp < H or Wp < W or Hp % 2 or Wp % 2:
        return None
    h2, w2 = Hp // 2, Wp // 2
    full = torch.empty((2 * B, 3, Hp, Wp), dtype=dtype, memory_format=torch.channels_last)
    half = torch.empty((2 * B, 3, h2, w2), memory_format=torch.channels_last)
    yuv = torch.empty((2 * B, 3, h2, w2))
    left_half_normalised = torch.empty((B, 3, h2, w2), dtype=dtype, memory_format=torch.channels_last)
    strides = (ctypes.c_int64 * 4)(*left.stride())
    kernel = _for_dtype(lib, "mscv_prepare_pair", dtype)
    kernel(
        left.data_ptr(), right.data_ptr(), strides, B, H, W, Hp, Wp, mean, std,
        *(t.data_ptr() for t in (full, half, yuv, left_half_normalised)),
    )  # fmt: skip
    return full, half, yuv, left_half_normalised


def census_ad_planar(
    yuv_left: torch.Tensor, yuv_right: torch.Tensor, num_disp: int, out: torch.Tensor, extent: tuple[int, int]
) -> bool:
    """Census, AD-U and AD-V volumes of the (B, 3, >= h, >= w) YUV pair's top-left h x w into
    `out` (B, H, W, 3, D) planar buffer ([..., 0, :] census, 1 U, 2 V), fp32 or bf16.

    Returns False (nothing written) where the kernel does not apply; the caller then takes the
    PyTorch path (ops.census / ops.absdiff), which gives the same volumes."""
    lib = library() if _native_ok(yuv_left, yuv_right) and yuv_left.dtype == torch.float32 else None
    if lib is None or out.dtype not in SUPPORTED_DTYPES or not out.is_contiguous() or out.dim() != 5:
        return False
    h, w = extent
    B, Hb, Wb = out.shape[:3]
    if out.shape[3:] != (3, num_disp) or yuv_left.shape[0] != B or h > Hb or w > Wb:
        raise ValueError(f"out {tuple(out.shape)} does not hold {B} x {h} x {w} x 3 x {num_disp}")
    planes = [t[:, k, :h, :w].contiguous() for t in (yuv_left, yuv_right) for k in range(3)]
    kernel = _for_dtype(lib, "mscv_census_ad_planar", out.dtype)
    kernel(*(p.data_ptr() for p in planes), B, h, w, num_disp, out.data_ptr(), Hb, Wb)
    return True


def _head_inputs(volumes: list[torch.Tensor], refined: torch.Tensor) -> tuple | None:
    """ctypes (pointers, strides) of the head's five inputs: four (B, D, H, W) volumes and the
    refined (B, C, H, W) features, one dtype, unit stride along D / C, H and W even. None where
    the kernels do not apply."""
    tensors = [*volumes, refined]
    if len(volumes) != 4 or not _native_ok(*tensors):
        return None
    B, _, H, W = refined.shape
    D = volumes[0].shape[1]
    if H % 2 or W % 2 or any(v.shape != (B, D, H, W) for v in volumes) or any(t.stride(1) != 1 for t in tensors):
        return None
    ptrs = (ctypes.c_void_p * 5)(*(t.data_ptr() for t in tensors))
    strides = (ctypes.c_int64 * 15)(*(s for t in tensors for s in (t.stride(0), t.stride(2), t.stride(3))))
    return ptrs, strides


def head_pool(volumes: list[torch.Tensor], refined: torch.Tensor, weights: list[float]) -> torch.Tensor | None:
    """The soft-argmin head's first pass: the 2 x 2 mean of base = sum_k weights[k] * volumes[k]
    (census, AD-U, AD-V, correlation), (B, D, H/2, W/2) fp32 channels-last. None where the kernel
    does not apply (see _head_inputs)."""
    inputs = _head_inputs(volumes, refined)
    if inputs is None:
        return None
    B, D, H, W = volumes[0].shape
    quarter = torch.empty((B, D, H // 2, W // 2), dtype=torch.float32, memory_format=torch.channels_last)
    a = (ctypes.c_float * 4)(*weights)
    _for_dtype(library(), "mscv_head_pool", refined.dtype)(*inputs, B, H, W, D, a, quarter.data_ptr())
    return quarter


def head_finish(
    volumes: list[torch.Tensor],
    refined: torch.Tensor,
    weights: list[float],
    correction: torch.nn.Conv2d,
    fine_gain: float,
    coarse: torch.Tensor,
    keep_logits: bool,
    right_extent: tuple[int, int] | None,
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None] | None:
    """The soft-argmin head's last pass: logits = correction(refined) + fine_gain * base +
    bilinear x2 (align_corners=False) of coarse (B, D, H/2, W/2) fp32 channels-last, and their
    soft-argmin, one row at a time. Returns (disparity (B, 1, H, W); logits (B, D, H, W) fp32
    channels-last where keep_logits, else None; where right_extent = (h, w) is given, the right
    view's soft-argmin over the logits' top-left h x w (B, h, w), else None): what the PyTorch
    head and soft_argmin_rows(right_view_logits(logits[..., :h, :w])) give. correction: the
    head's 1x1 convolution C -> D. None where the kernel does not apply."""
    inputs = _head_inputs(volumes, refined)
    B, C, H, W = refined.shape
    D = correction.out_channels
    if (
        inputs is None
        or correction.kernel_size != (1, 1)
        or correction.in_channels != C
        or correction.bias is None
        or volumes[0].shape[1] != D
        or coarse.dtype != torch.float32
        or coarse.shape != (B, D, H // 2, W // 2)
        or not _is_channels_last(coarse)
    ):
        return None
    h, w = right_extent or (0, 0)
    if h > H or w > W:
        raise ValueError(f"right extent {right_extent} exceeds the logits' {H} x {W}")
    weight_t = correction.weight.detach().float().view(D, C).t().contiguous()  # (C, D)
    bias = correction.bias.detach().float().contiguous()
    disparity = torch.empty((B, 1, H, W), dtype=torch.float32)
    logits = torch.empty((B, D, H, W), dtype=torch.float32, memory_format=torch.channels_last) if keep_logits else None
    right = torch.empty((B, h, w), dtype=torch.float32) if right_extent else None
    a = (ctypes.c_float * 4)(*weights)
    kernel = _for_dtype(library(), "mscv_head_finish", refined.dtype)
    kernel(
        *inputs, B, H, W, D, C, weight_t.data_ptr(), bias.data_ptr(), a, fine_gain, coarse.data_ptr(),
        pointer(logits), disparity.data_ptr(), h, w, pointer(right),
    )  # fmt: skip
    return disparity, logits, right


def box_mix(quarter: torch.Tensor, radii: tuple[int, ...], gains: tuple[float, ...]) -> torch.Tensor | None:
    """sum_r gains[r] * ops.aggregate.box_filter(quarter, radii[r]) in one kernel (a direct
    separable window sum instead of banded products, which spend most of their work on zeros).
    quarter: (B, D, h, w) fp32 channels-last. None where the kernel does not apply."""
    lib = library() if _native_ok(quarter) else None
    if lib is None or quarter.dtype != torch.float32 or not _is_channels_last(quarter) or not radii:
        return None
    if len(gains) != len(radii) or min(radii) < 1:
        raise ValueError(f"radii {radii} (each >= 1) and gains {gains} must pair up")
    B, D, h, w = quarter.shape
    coarse = torch.empty_like(quarter, memory_format=torch.channels_last)
    r = (ctypes.c_int64 * len(radii))(*radii)
    g = (ctypes.c_float * len(gains))(*gains)
    lib.mscv_box_mix(quarter.data_ptr(), B, h, w, D, r, g, len(radii), coarse.data_ptr())
    return coarse


def right_softargmin(logits: torch.Tensor, extent: tuple[int, int]) -> torch.Tensor | None:
    """The right view's soft-argmin over the top-left h x w of the left-view logits (B, D, H, W)
    fp32 channels-last: (B, h, w), the same as ops.consistency.soft_argmin_rows(right_view_logits(
    logits[..., :h, :w])). For heads whose last pass does not compute it. None where the kernel
    does not apply."""
    lib = library() if _native_ok(logits) else None
    if lib is None or logits.dtype != torch.float32 or not _is_channels_last(logits):
        return None
    B, D, H, W = logits.shape
    h, w = extent
    right = torch.empty((B, h, w), dtype=torch.float32)
    lib.mscv_right_softargmin(logits.data_ptr(), B, H, W, h, w, D, right.data_ptr())
    return right


def lr_verdicts(
    disparity: torch.Tensor, right: torch.Tensor, threshold: float, size: tuple[int, int]
) -> torch.Tensor | None:
    """ops.consistency.left_right_consistent(disparity[:, 0, :h, :w], right, threshold) for the left
    disparity (B, 1, H, W) and the right one (B, h, w), both fp32 contiguous, nearest-neighbour
    up-sampled to size = (Hf, Wf) <= (2h, 2w): (B, 1, Hf, Wf) bool. None where the kernel does not
    apply."""
    lib = library() if _native_ok(disparity, right) else None
    if lib is None or disparity.dtype != torch.float32 or not (disparity.is_contiguous() and right.is_contiguous()):
        return None
    B, _, H, W = disparity.shape
    (h, w), (Hf, Wf) = right.shape[1:], size
    if disparity.shape[1] != 1 or right.shape[0] != B or h > H or w > W or Hf > 2 * h or Wf > 2 * w:
        return None
    consistent = torch.empty((B, 1, Hf, Wf), dtype=torch.bool)
    pointers = disparity.data_ptr(), right.data_ptr()
    lib.mscv_lr_verdicts(*pointers, B, H, W, h, w, threshold, Hf, Wf, consistent.data_ptr())
    return consistent


def cat_channels(tensors: list[torch.Tensor]) -> torch.Tensor:
    """torch.cat(tensors, dim=1), channels-last, in one pass where the kernel applies (CPU,
    no autograd, dense channels-last fp32 / bf16 of one shape but channels): PyTorch's cat
    of this layout takes about four times a plain copy. Otherwise torch.cat."""
    first = tensors[0]
    same_pixels = all(t.shape[0] == first.shape[0] and t.shape[2:] == first.shape[2:] for t in tensors)
    if len(tensors) < 2 or not same_pixels or not all(map(_is_channels_last, tensors)) or not _native_ok(*tensors):
        return torch.cat(tensors, dim=1)
    N, _, H, W = first.shape
    channels = [t.shape[1] for t in tensors]
    out = torch.empty((N, sum(channels), H, W), dtype=first.dtype, memory_format=torch.channels_last)
    parts = (ctypes.c_void_p * len(tensors))(*(t.data_ptr() for t in tensors))
    sizes = (ctypes.c_int64 * len(tensors))(*channels)
    library().mscv_cat_channels(parts, sizes, len(tensors), N * H * W, first.element_size(), out.data_ptr())
    return out


def correlation(features_left: torch.Tensor, features_right: torch.Tensor, num_disp: int) -> torch.Tensor | None:
    """ops.correlation.correlation_volume in one pass: (B, D, H, W) channels-last in the features'
    dtype (accumulated in fp32, rounded once). Both (B, C, H, W) channels-last, one dtype. None
    where the kernel does not apply."""
    lib = library() if _native_ok(features_left, features_right) else None
    if (
        lib is None
        or features_left.shape != features_right.shape
        or not (_is_channels_last(features_left) and _is_channels_last(features_right))
    ):
        return None
    B, C, H, W = features_left.shape
    out = torch.empty((B, num_disp, H, W), dtype=features_left.dtype, memory_format=torch.channels_last)
    kernel = _for_dtype(lib, "mscv_correlation", features_left.dtype)
    kernel(features_left.data_ptr(), features_right.data_ptr(), B, H, W, C, num_disp, out.data_ptr())
    return out


def fill_inconsistent(disparity: np.ndarray, consistent: np.ndarray) -> np.ndarray | None:
    """metrics.interpolation.fill_inconsistent on (H, W) float32 / bool arrays in one pass per row,
    bit-identical (values are copied or min-ed only). None where the kernels are off."""
    lib = library() if enabled() else None
    if lib is None or disparity.ndim != 2 or consistent.shape != disparity.shape:
        return None
    d = np.ascontiguousarray(disparity, dtype=np.float32)
    ok = np.ascontiguousarray(consistent, dtype=np.bool_)
    out = np.empty_like(d)
    lib.mscv_fill_inconsistent(d.ctypes.data, ok.ctypes.data, *d.shape, out.ctypes.data)
    return out
