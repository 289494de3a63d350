"""Time each 3x3 convolution the Winograd twins run (accel.fusion.WinogradConv2d) against
oneDNN's direct convolution of the same layer, inside whole predictions on the bundled KITTI
pair: the two alternate prediction by prediction in one process, so host drift hits both.

    python scripts/time_winograd.py [--weights mscvnet-lite-thin] [--rounds 24]

Prints per layer the median time of each (forward hooks; the first two rounds dropped) and their
ratio, then the sums, the whole predictions' medians and the median of the two's difference
within a round (docs/speed.md).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict

from mscv_viz.accel.fusion import _Winograd
from mscv_viz.bench import load_bench_pair
from mscv_viz.hardware import keep_freed_memory
from mscv_viz.inference import load_model, predict


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default="mscvnet-lite-thin", help="name or .pt file of the network")
    p.add_argument("--rounds", type=int, default=24, help="predictions of each kind (medians are reported)")
    p.add_argument("--size", default="375x1242", help="HxW the pair is resized to")
    args = p.parse_args()
    keep_freed_memory()
    left, right = load_bench_pair(tuple(int(v) for v in args.size.split("x")))
    model = load_model(args.weights)
    layers = [(name, m) for name, m in model.named_modules() if isinstance(m, _Winograd)]
    if not layers:
        raise SystemExit("no Winograd convolutions in this network on this CPU (fusion.winograd_pays)")
    times = {True: defaultdict(list), False: defaultdict(list)}
    started: dict[str, float] = {}
    for name, m in layers:
        m.register_forward_pre_hook(lambda _m, _x, n=name: started.__setitem__(n, time.perf_counter()))
        m.register_forward_hook(
            lambda _m, _x, _y, n=name: times[_Winograd.enabled][n].append(time.perf_counter() - started[n])
        )
    totals = {True: [], False: []}
    for i in range(args.rounds):
        for on in (True, False) if i % 2 else (False, True):
            _Winograd.enabled = on
            t0 = time.perf_counter()
            predict(left, right, model=model, precision="fp32")
            totals[on].append(time.perf_counter() - t0)
    _Winograd.enabled = True
    sums = {True: 0.0, False: 0.0}
    for name, m in layers:
        med = {on: statistics.median(times[on][name][2:]) * 1e3 for on in (True, False)}
        for on in sums:
            sums[on] += med[on]
        print(
            f"{name:32s} {m.in_channels:3d} -> {m.out_channels:3d}  Winograd {med[True]:6.2f} ms  "
            f"oneDNN {med[False]:6.2f} ms  ratio {med[True] / med[False]:.2f}"
        )
    print(f"{len(layers)} layers, sums of the medians: Winograd {sums[True]:.1f} ms, oneDNN {sums[False]:.1f} ms")
    whole = {on: statistics.median(totals[on]) * 1e3 for on in (True, False)}
    paired = statistics.median(a - b for a, b in zip(totals[True], totals[False])) * 1e3
    faster = sum(a < b for a, b in zip(totals[True], totals[False]))
    print(
        f"whole predictions, medians of {args.rounds}: Winograd {whole[True]:.1f} ms, oneDNN {whole[False]:.1f} ms; "
        f"median paired difference (same round) {paired:+.1f} ms, Winograd faster in {faster} of {args.rounds}"
    )


if __name__ == "__main__":
    main()
