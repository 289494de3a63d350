"""Runtime tuning: glibc's malloc keeps freed blocks (one process per check: it is process-wide)."""

import os
import subprocess
import sys

CHECK = """
import ctypes, platform
from mscv_viz.ops import hardware
print(hardware.keep_freed_memory(), platform.libc_ver()[0])
"""


def run(env_value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MSCV_VIZ_MALLOC_TUNING"}
    if env_value is not None:
        env["MSCV_VIZ_MALLOC_TUNING"] = env_value
    return subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, check=True).stdout


def test_on_by_default_with_glibc_and_off_by_environment():
    on = run(None).split()
    assert on[0] == str(on[1] == "glibc")  # in effect exactly where glibc is
    assert run("0").split()[0] == "False"


FAULTS = """
import resource, torch
from mscv_viz.ops import hardware
hardware.keep_freed_memory()
a = torch.ones(16 << 20); del a  # 64 MB, allocated, touched and freed once
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):  # the same again, as every forward pass does with its volumes
    b = torch.ones(16 << 20); del b
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) // 20)
"""


def test_a_freed_volume_is_reused_without_page_faults():
    # Untuned, glibc unmaps the freed 64 MB and the next one page-faults all 16,384 pages in
    # again; tuned, freed blocks stay mapped and are mostly reused (measured: 3,700 faults per
    # allocation on average instead of 16,384).
    def faults(env_value: str | None) -> int:
        env = {k: v for k, v in os.environ.items() if k != "MSCV_VIZ_MALLOC_TUNING"}
        if env_value is not None:
            env["MSCV_VIZ_MALLOC_TUNING"] = env_value
        out = subprocess.run([sys.executable, "-c", FAULTS], env=env, capture_output=True, text=True, check=True)
        return int(out.stdout.split()[-1])

    tuned, untuned = faults(None), faults("0")
    assert untuned > 8_000, untuned
    assert tuned < untuned / 2, (tuned, untuned)


def test_fast_path_summary_follows_the_capabilities(monkeypatch):
    import torch

    from mscv_viz.ops import hardware

    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    assert not hardware.bf16_supported() and hardware.fast_path_summary()["default_precision"] == "fp32"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    summary = hardware.fast_path_summary()
    assert hardware.bf16_supported() and summary["default_precision"] == "bf16" and summary["has_amx"]
    assert hardware.fast_path_summary(native_kernels=False)["native_kernels"] is False
    assert hardware.fast_path_summary("cuda", native_kernels=True)["native_kernels"] is False
