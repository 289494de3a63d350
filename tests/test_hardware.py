"""Runtime tuning: glibc's malloc keeps freed blocks (one process per check: it is process-wide)."""

import os
import subprocess
import sys

CHECK = """
import ctypes, platform
from mscv_viz import hardware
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
from mscv_viz import hardware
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

    from mscv_viz import hardware

    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    assert not hardware.bf16_supported() and hardware.fast_path_summary()["default_precision"] == "fp32"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    summary = hardware.fast_path_summary()
    assert hardware.bf16_supported() and summary["default_precision"] == "bf16" and summary["has_amx"]
    assert hardware.fast_path_summary(native_kernels=False)["native_kernels"] is False
    assert hardware.fast_path_summary("cuda", native_kernels=True)["native_kernels"] is False


def test_a_dispatch_level_held_at_avx2_hides_avx512_everywhere(monkeypatch):
    # An AVX-512 CPU with ATEN_CPU_CAPABILITY=avx2 (hardware.AVX2_EMULATION_ENV) decides as
    # an AVX2-only one: fp32 by default, no bf16 fused convolution, native kernels without AVX-512.
    import torch

    from mscv_viz import hardware
    from mscv_viz.accel import native

    for name in ("_is_avx512_supported", "_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        monkeypatch.setattr(torch.cpu, name, lambda: True, raising=False)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    assert not hardware.avx512_capped() and hardware.bf16_supported()
    assert native.NO_AVX512[0] not in native.compiler_flags()
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    assert hardware.avx512_capped() and not hardware.bf16_supported()
    summary = hardware.fast_path_summary()
    assert summary["default_precision"] == "fp32" and not summary["has_avx512"] and not summary["has_amx"]
    assert summary["avx512_held_at_avx2"]
    assert not hardware.onednn_fused_conv_supported(torch.bfloat16)
    assert set(native.NO_AVX512) <= set(native.compiler_flags())
    monkeypatch.setattr(torch.cpu, "_is_avx512_supported", lambda: False, raising=False)
    assert not hardware.avx512_capped()  # a real AVX2-only CPU: nothing to hide


def test_the_avx2_emulation_environment_reaches_pytorch():
    # The variables in AVX2_EMULATION_ENV are the ones PyTorch reads (a renamed one would leave the
    # Makefile's AVX2 leg running AVX-512 code without a word).
    from mscv_viz.hardware import AVX2_EMULATION_ENV

    check = "import torch; print(torch.backends.cpu.get_cpu_capability())"
    out = subprocess.run(
        [sys.executable, "-c", check], env={**os.environ, **AVX2_EMULATION_ENV}, capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.split()[-1] in ("AVX2", "DEFAULT"), out


def test_the_makefile_avx2_leg_sets_the_same_variables():
    from pathlib import Path

    from mscv_viz.hardware import AVX2_EMULATION_ENV

    makefile = (Path(__file__).parents[1] / "Makefile").read_text()
    line = next(ln for ln in makefile.splitlines() if ln.startswith("AVX2_ENV :="))
    assert dict(kv.split("=", 1) for kv in line.split(":=", 1)[1].split()) == AVX2_EMULATION_ENV


def test_training_caps_onednn_on_amd_avx512_only(monkeypatch):
    from mscv_viz import hardware

    def features(avx512):
        return lambda: {"avx2": True, "avx512": avx512, "avx512_vnni": avx512, "avx512_bf16": avx512, "amx": False}

    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "recorded")  # so that teardown restores what was there
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    for vendor, avx512 in (("GenuineIntel", True), ("AuthenticAMD", False)):
        monkeypatch.setattr(hardware, "cpu_vendor", lambda v=vendor: v)
        monkeypatch.setattr(hardware, "cpu_vector_features", features(avx512))
        assert hardware.cap_onednn_for_training() is None and "ONEDNN_MAX_CPU_ISA" not in os.environ
    monkeypatch.setattr(hardware, "cpu_vendor", lambda: "AuthenticAMD")
    monkeypatch.setattr(hardware, "cpu_vector_features", features(True))
    assert hardware.cap_onednn_for_training() == "AVX2" and os.environ["ONEDNN_MAX_CPU_ISA"] == "AVX2"
    assert hardware.onednn_capped()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE_AMX")
    assert hardware.cap_onednn_for_training() is None and not hardware.onednn_capped()  # a user's choice stands


def test_a_capped_onednn_trains_in_fp32(monkeypatch):
    import torch

    from mscv_viz.train.recipe import recipe
    from mscv_viz.train.trainer import training_uses_bf16

    monkeypatch.setattr("mscv_viz.hardware.bf16_supported", lambda: True)
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    assert training_uses_bf16(recipe("synthetic-cpu"), torch.device("cpu"))
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert not training_uses_bf16(recipe("synthetic-cpu"), torch.device("cpu"))
