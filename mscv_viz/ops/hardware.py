"""What the hardware does fast: decides dtypes where a result is exact either way."""

from __future__ import annotations

import torch


def bf16_supported() -> bool:
    """True where bf16 arithmetic is fast on this CPU (AVX-512 BF16 / AMX)."""
    cap = torch.backends.cpu.get_cpu_capability()
    return cap in ("AVX512", "AVX512_BF16", "AMX") or "AMX" in cap


def fast_exact_dtype(device: torch.device) -> torch.dtype:
    """bf16 where its matrix products are fast (CUDA, or a CPU with bf16 units), else fp32.

    For products of small integers only (census bits and popcounts): bf16 holds every integer up
    to 256 exactly and the products accumulate in fp32, so the result is the same in both.
    """
    if device.type == "cuda" or (device.type == "cpu" and bf16_supported()):
        return torch.bfloat16
    return torch.float32
