"""Each native kernel against the PyTorch path it replaces, on KITTI-size tensors, in one run.

    python scripts/bench_native.py [--repeats N]

Prints milliseconds (medians, the two paths timed in turns so the machine's drift moves both)
and PyTorch / native (with MSCV_VIZ_NATIVE=0 each operator of accel.operators runs its PyTorch
reference), then how far the two paths' disparities are apart on the bundled KITTI
pair. Shapes are those of the shipped network at 375 x 1242 (padded to 384 x 1248), in the
dtype predict() runs here (bf16 where the CPU has fast bf16, else fp32). docs/speed.md quotes it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from mscv_viz.accel import native, operators
from mscv_viz.accel.fusion import ConvReLU
from mscv_viz.bench import load_bench_pair
from mscv_viz.hardware import bf16_supported, keep_freed_memory
from mscv_viz.inference import GROUP_NORM, load_model, predict
from mscv_viz.model.stages import Stages
from mscv_viz.ops.color import rgb_to_yuv

CL = torch.channels_last


def _timed(fn, native_on: bool) -> float:
    os.environ["MSCV_VIZ_NATIVE"] = "1" if native_on else "0"
    fn()  # warm-up: caches, allocator
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def compare(name: str, fn, repeats: int, fused=None) -> None:
    """fn with the kernels off, then on; or, with `fused`, fn against fused (both with them on)."""
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(repeats):
        for on in (False, True):
            times[on].append(_timed(fn, on) if fused is None else _timed(fused if on else fn, True))
    torch_ms, native_ms = (statistics.median(times[on]) * 1e3 for on in (False, True))
    print(f"| {name} | {torch_ms:.1f} | {native_ms:.1f} | {torch_ms / native_ms:.1f} |")


def _check_stages(left: torch.Tensor, right: torch.Tensor) -> Stages:
    """The two stages MSCVNet._left_right_check reads: the left and right 1/2-resolution disparities."""
    s = Stages(left_s2=left, right_s2=left)
    s.disparity_s2, s.disparity_right_s2 = left, right.unsqueeze(1)
    return s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=9)
    args = p.parse_args()
    if native.library() is None:
        raise SystemExit("native kernels could not be built here (see the warning above)")
    keep_freed_memory()
    torch.manual_seed(0)
    model = load_model()  # accelerated, as predict() runs it: fixed-gain guided head, GroupNorm kernels
    group_norm = load_model(GROUP_NORM)  # box windows
    dtype = torch.bfloat16 if bf16_supported() else torch.float32
    stem = torch.randn(2, 16, 384, 1248).to(dtype).contiguous(memory_format=CL)
    norm = model.features.stem[1]  # the U-Net stem's GroupNorm + ReLU (in place where native)
    yuv_l, yuv_r = (rgb_to_yuv(torch.rand(1, 3, 192, 624)) for _ in range(2))
    planar = torch.rand(1, 192, 624, 3, 96).to(dtype)
    D = model.config.num_disp_s2
    f2 = [torch.randn(1, 32, 192, 624).to(dtype).contiguous(memory_format=CL) for _ in range(2)]
    head = model.head
    head.keep_logits = False  # as predict() runs it
    volumes = [(planar[:, :, :, k].permute(0, 3, 1, 2), s) for k, s in enumerate((5.1, 0.03, 0.04))]
    volumes.append((torch.randn(1, D, 192, 624).to(dtype).contiguous(memory_format=CL), 1.0))
    refined = torch.randn(1, 32, 192, 624).to(dtype).contiguous(memory_format=CL)
    left_s2 = torch.rand(1, 3, 192, 624)  # the guided windows' guide, grey at 1/4
    parts = [torch.randn(1, 32, 192, 624).to(dtype).contiguous(memory_format=CL) for _ in range(3)]
    logits = torch.randn(1, D, 192, 624).contiguous(memory_format=CL)
    verdicts_s2 = torch.rand(1, 1, 192, 624) > 0.1
    rng = np.random.default_rng(0)
    disparity = rng.uniform(0, 90, (375, 1242)).astype(np.float32)
    consistent = rng.random((375, 1242)) > 0.2
    print(f"{dtype}, {torch.get_num_threads()} threads")
    print("| kernel (KITTI-size tensors) | PyTorch ms | native ms | PyTorch / native |\n|---|---|---|---|")
    with torch.inference_mode():
        compare("GroupNorm + ReLU, U-Net stem (2, 16, 384, 1248)", lambda: norm(stem), args.repeats)
        compare(
            "census + AD-U + AD-V volumes (96 x 188 x 621)",
            lambda: model.traditional.volumes(yuv_l, yuv_r, (188, 621)),
            args.repeats,
        )
        compare("correlation, 1/2 resolution (96 disparities)", lambda: operators.correlation(*f2, D), args.repeats)
        extent = (188, 621)
        compare(
            f"soft-argmin head + right view (fixed gains, {head.window} windows)",
            lambda: head(refined, volumes, extent, left_s2),
            args.repeats,
        )
        compare("mode read-out + edge-aware up-sampling", lambda: model._edge_aware_upsample(
            model._mode_disparity(logits), verdicts_s2), args.repeats)  # fmt: skip
        d_left, d_right = torch.rand(1, 1, 192, 624) * 90, torch.rand(1, 188, 621) * 90
        compare("left-right verdicts, up-sampled", lambda: model._left_right_check(_check_stages(d_left, d_right),
                extent, (375, 1242)), args.repeats)  # fmt: skip
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            pair = [torch.rand(1, 3, 375, 1242).contiguous(memory_format=CL) for _ in range(2)]
            compare("input preparation (pad, normalise, 2x2 means, YUV)", lambda: model._prepare_inputs(*pair),
                    args.repeats)  # fmt: skip
        compare("channels-last cat of three 32-channel maps", lambda: operators.cat_channels(parts), args.repeats)
        conv = ConvReLU(32, 32, 3, padding=1).to(memory_format=CL)  # BatchNorm models (fusion.fuse_conv_relu)
        compare("3x3 conv + ReLU (1, 32, 192, 624), ReLU inside oneDNN's conv", lambda: torch.relu_(
            torch.nn.functional.conv2d(f2[0], conv.weight.to(dtype), conv.bias.to(dtype), padding=1)),
            args.repeats, fused=lambda: conv(f2[0]))  # fmt: skip
        fill = lambda: operators.fill_inconsistent(disparity, consistent)  # noqa: E731
        compare("fill of inconsistent pixels (375 x 1242)", fill, args.repeats)
    left, right = load_bench_pair()
    print()
    for name, net in (("shipped", model), ("GroupNorm", group_norm)):
        by_path = {}
        for on in ("0", "1"):
            os.environ["MSCV_VIZ_NATIVE"] = on
            by_path[on] = predict(left, right, net, fill=False)
        both = np.isfinite(by_path["0"]) & np.isfinite(by_path["1"])
        diff = np.abs(by_path["0"] - by_path["1"])[both]
        holes = (np.isnan(by_path["0"]) != np.isnan(by_path["1"])).mean()
        print(
            f"bundled KITTI pair, {name} weights, predict() native vs PyTorch: mean |delta d| "
            f"{diff.mean():.4f} px, max {diff.max():.2f} px, left-right verdicts differing {100 * holes:.2f} %"
        )


if __name__ == "__main__":
    main()
