"""What the hardware does fast: decides dtypes where a result is exact either way."""

from __future__ import annotations

import torch


def bf16_supported() -> bool:
    """True where bf16 arithmetic is fast on this CPU: AVX512-BF16 or AMX instructions.

    Plain AVX-512 is not enough: without AVX512-BF16 bf16 autocast emulates the arithmetic and a
    training step takes about twice as long as in fp32 (docs/training.md has the figures).
    """
    features = cpu_vector_features()
    return features["avx512_bf16"] or features["amx"]


def onednn_fused_conv_supported(dtype: torch.dtype) -> bool:
    """Whether oneDNN's fused convolution + ReLU (private `torch.ops.mkldnn` operators) runs here
    for `dtype`: the operator exists in this PyTorch build, and for bf16 / fp16 this CPU has the
    instructions oneDNN's kernels for them need (else the operator raises at call time)."""
    ops = torch.ops.mkldnn
    names = ("_convolution_pointwise", "_convolution_transpose_pointwise")
    if not (torch.backends.mkldnn.is_available() and all(hasattr(ops, n) for n in names)):
        return False
    if dtype == torch.bfloat16:
        return not avx512_capped() and bool(ops._is_mkldnn_bf16_supported())
    if dtype == torch.float16:
        return not avx512_capped() and bool(ops._is_mkldnn_fp16_supported())
    return dtype == torch.float32


# The environment under which an AVX-512 machine runs the code an AVX2-only CPU runs.
AVX2_EMULATION_ENV = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}


def avx512_capped() -> bool:
    """Whether this CPU has AVX-512 but PyTorch's dispatch level
    (`torch.backends.cpu.get_cpu_capability()`) was lowered below it.

    With AVX2_EMULATION_ENV set (ATEN_CPU_CAPABILITY=avx2, oneDNN and MKL capped likewise) an
    AVX-512 machine runs the code an AVX2-only CPU runs: every decision here follows the lowered
    level and the native kernels build without AVX-512 (`accel.native`). `make test` runs the
    model-level tests that way on AVX-512 machines, so an AVX-512-only path fails CI there, not
    on the first AVX2 machine."""
    has_avx512 = bool(getattr(torch.cpu, "_is_avx512_supported", lambda: False)())
    return has_avx512 and torch.backends.cpu.get_cpu_capability() != "AVX512"


def cpu_vendor() -> str:
    """/proc/cpuinfo's vendor_id ("AuthenticAMD", "GenuineIntel"), "" where it cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("vendor_id"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


# oneDNN's AVX-512 kernels corrupt the heap in the backward pass of MSCVNet's training step on
# AMD CPUs with AVX-512; its AVX2 kernels train (docs/training.md has what was seen).
TRAINING_ONEDNN_ISA = "AVX2"


def cap_onednn_for_training() -> str | None:
    """On an AMD CPU with AVX-512, cap oneDNN at TRAINING_ONEDNN_ISA for this process, unless
    ONEDNN_MAX_CPU_ISA is set already; returns the value set (None: nothing changed). oneDNN reads
    the variable at its first primitive: call this before the first convolution."""
    import os

    if "ONEDNN_MAX_CPU_ISA" in os.environ or cpu_vendor() != "AuthenticAMD" or not cpu_vector_features()["avx512"]:
        return None
    os.environ["ONEDNN_MAX_CPU_ISA"] = TRAINING_ONEDNN_ISA
    return TRAINING_ONEDNN_ISA


def onednn_capped() -> bool:
    """Whether ONEDNN_MAX_CPU_ISA holds oneDNN below AVX-512 (bf16 convolutions are then emulated)."""
    import os

    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    return bool(isa) and not isa.startswith("AVX512") and isa not in ("ALL", "AVX10_1_512", "AVX10_1_512_AMX")


def cpu_vector_features() -> dict[str, bool]:
    """The x86 vector extensions that may run here (all False elsewhere): the CPU's, less the
    AVX-512 family (and AMX) where `avx512_capped()`."""
    cpu = torch.cpu
    probe = {
        "avx2": "_is_avx2_supported",
        "avx512": "_is_avx512_supported",
        "avx512_vnni": "_is_vnni_supported",
        "avx512_bf16": "_is_avx512_bf16_supported",
        "amx": "_is_amx_tile_supported",
    }
    features = {name: bool(getattr(cpu, fn, lambda: False)()) for name, fn in probe.items()}
    if avx512_capped():
        features.update(avx512=False, avx512_vnni=False, avx512_bf16=False, amx=False)
    return features


def fast_path_summary(device: torch.device | str = "cpu", native_kernels: bool = False) -> dict[str, object]:
    """Which inference path runs here: the vector features, the default precision, whether the
    native kernels (`native_kernels`: accel.native_enabled(), which this layer cannot ask) and
    oneDNN's fused convolution + ReLU are on (what `mscv bench` prints)."""
    dev = torch.device(device)
    bf16 = dev.type == "cuda" or (dev.type == "cpu" and bf16_supported())
    dtype = torch.bfloat16 if bf16 else torch.float32
    cpu = dev.type == "cpu"
    return {
        "device": str(dev),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        **{f"has_{k}": v for k, v in cpu_vector_features().items()},
        "avx512_held_at_avx2": avx512_capped(),
        "default_precision": "bf16" if bf16 else "fp32",
        "native_kernels": cpu and native_kernels,
        "onednn_conv_relu_fusion": cpu and onednn_fused_conv_supported(dtype),
    }


def fast_exact_dtype(device: torch.device) -> torch.dtype:
    """bf16 where its matrix products are fast (CUDA, or a CPU with bf16 units), else fp32.

    For products of small integers only (census bits and popcounts): bf16 holds every integer up
    to 256 exactly and the products accumulate in fp32, so the result is the same in both.
    """
    if device.type == "cuda" or (device.type == "cpu" and bf16_supported()):
        return torch.bfloat16
    return torch.float32


def check_device(device: str | torch.device) -> torch.device:
    """`device` as a torch.device, or InputError (one line) where this PyTorch cannot use it."""
    from mscv_viz.errors import InputError

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise InputError(f"--device {device!r} is not a torch device (cpu, cuda, cuda:1, ...)") from e
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no GPU visible"
            raise InputError(
                f"--device {device}: this PyTorch ({torch.__version__}, {build}) has no CUDA; use --device cpu"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise InputError(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif dev.type not in ("cpu", "mps", "xpu"):
        raise InputError(f"--device {device}: mscv_viz runs on cpu or cuda")
    return dev


_ALLOCATOR_TUNED: bool | None = None
M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc mallopt() parameters (malloc.h)


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed blocks for reuse instead of returning them to the system.

    By default glibc serves every block over 32 MB (each cost volume here is 22-45 MB) with a
    fresh mmap and unmaps it when freed, so every forward pass page-faults its volumes in again
    (docs/speed.md measures the difference). The price: resident memory stays at the largest
    pair's peak between pairs instead of falling back (about 1.7x on KITTI, 2.2x over a folder of
    mixed sizes), and
    does not grow past it (four rounds measured).
    Process-wide and permanent, so it is done once, on Linux with glibc only;
    MSCV_VIZ_MALLOC_TUNING=0 turns it off. Returns whether it is in effect.
    """
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED is not None:
        return _ALLOCATOR_TUNED
    _ALLOCATOR_TUNED = False
    import os
    import platform

    if os.environ.get("MSCV_VIZ_MALLOC_TUNING", "1") == "0" or platform.system() != "Linux":
        return False
    if platform.libc_ver()[0] != "glibc":
        return False
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        _ALLOCATOR_TUNED = bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 1 << 30))
    except (OSError, AttributeError):
        pass
    return _ALLOCATOR_TUNED
