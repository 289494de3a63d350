"""Could int8 convolutions pay on this CPU? Every convolution of one MSCVNet prediction, fp32
against PyTorch's x86 int8 (oneDNN / fbgemm) in the same process.

    python scripts/int8_probe.py [--size 375x1242] [--repeats 5] [--weights W]

For each Conv2d of the network at its real input shape (captured by a forward hook at `--size`):
the fp32 convolution (channels-last), the int8 one with the quantize / dequantize around it (what
an int8 layer between GroupNorms costs), and the int8 one alone on an already quantized input (the
best case, a chain of int8 layers). Prints per-layer times and the totals' ratios to fp32, and
each layer's largest output change from int8 (per-channel weights, calibrated on that input).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn
from torch.ao.quantization import DeQuantStub, QuantStub, convert, get_default_qconfig, prepare


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


class _Wrapped(nn.Module):
    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        self.quant, self.conv, self.dequant = QuantStub(), conv, DeQuantStub()

    def forward(self, x):
        return self.dequant(self.conv(self.quant(x)))


def conv_inputs(weights: str | None, size: tuple[int, int]) -> list[tuple[str, nn.Conv2d, torch.Tensor]]:
    """(name, conv, its input) for every Conv2d call of one plain-model prediction."""
    from mscv_viz.inference import weights_path
    from mscv_viz.model.checkpoint import model_from_checkpoint

    model, _ = model_from_checkpoint(weights_path(weights))
    model.eval()
    seen: list[tuple[str, nn.Conv2d, torch.Tensor]] = []
    hooks = [
        m.register_forward_pre_hook(lambda mod, args, name=name: seen.append((name, mod, args[0].detach().float())))
        for name, m in model.named_modules()
        if isinstance(m, nn.Conv2d) and m.groups == 1
    ]
    H, W = size
    g = torch.Generator().manual_seed(0)
    left = torch.rand(1, 3, H, W, generator=g)
    right = torch.roll(left, -20, dims=3)
    with torch.no_grad():
        model(left, right)
    for h in hooks:
        h.remove()
    return seen


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="375x1242", help="HxW of the prediction whose convolutions are timed")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--weights", default=None)
    args = p.parse_args()
    H, W = (int(v) for v in args.size.split("x"))
    torch.backends.quantized.engine = "x86"
    rows = []
    with torch.no_grad():
        for name, conv, x in conv_inputs(args.weights, (H, W)):
            x = x.contiguous(memory_format=torch.channels_last)
            fp32 = _median_ms(lambda conv=conv, x=x: conv(x), args.repeats)
            wrapped = _Wrapped(nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                                         conv.padding, conv.dilation, bias=conv.bias is not None))  # fmt: skip
            wrapped.conv.load_state_dict(conv.state_dict())
            wrapped.qconfig = get_default_qconfig("x86")
            prepare(wrapped, inplace=True)
            wrapped(x)  # calibration on this very input: the best int8 can do here
            convert(wrapped, inplace=True)
            with_qdq = _median_ms(lambda wrapped=wrapped, x=x: wrapped(x), args.repeats)
            qx = wrapped.quant(x)
            alone = _median_ms(lambda wrapped=wrapped, qx=qx: wrapped.conv(qx), args.repeats)
            ref = conv(x)
            err = float((wrapped(x) - ref).abs().max() / ref.abs().max().clamp(min=1e-12))
            rows.append((name, tuple(x.shape[1:]), conv.out_channels, fp32, with_qdq, alone, err))
    print(f"{len(rows)} convolutions at {W}x{H}, {torch.get_num_threads()} threads, x86 quantized engine")
    print("| layer | input (C, H, W) | out | fp32 ms | int8 + q/dq ms | int8 alone ms | max rel. change |")
    print("|---|---|---|---|---|---|---|")
    for name, shape, out, a, b, c, e in rows:
        print(f"| {name} | {shape} | {out} | {a:.2f} | {b:.2f} | {c:.2f} | {e:.3f} |")
    total = [sum(r[i] for r in rows) for i in (3, 4, 5)]
    print(f"\ntotal: fp32 {total[0]:.0f} ms, int8 with quantize/dequantize {total[1]:.0f} ms "
          f"({total[1] / total[0]:.2f}x), int8 alone {total[2]:.0f} ms ({total[2] / total[0]:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
