"""Time several MSCVNet networks in turns with SGBM in one process, as `mscv bench` times its
methods (each called twice per round, the second call timed; medians), on the bundled KITTI pair:

    python scripts/time_networks.py --weights mscvnet-lite-thin mscvnet-lite-slim --rounds 11
    python scripts/time_networks.py --preset mscvnet-lite-thin mscvnet-lite-lean   # untrained widths

`--preset` times a preset's untrained network (random weights: its time, not its accuracy).
Prints each one's median and its ratio to SGBM measured in the same rounds (docs/speed.md).
"""

from __future__ import annotations

import argparse
import warnings

from mscv_viz.baselines.sgbm import sgbm_disparity
from mscv_viz.bench import _interleaved_medians, load_bench_pair
from mscv_viz.config import preset
from mscv_viz.hardware import keep_freed_memory
from mscv_viz.inference import UNTRAINED, load_model, predict


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", nargs="*", default=[], help="names or .pt files of trained networks")
    p.add_argument("--preset", nargs="*", default=[], help="presets whose untrained networks to time")
    p.add_argument("--rounds", type=int, default=11, help="timed rounds (the median is reported)")
    p.add_argument("--size", default="375x1242", help="HxW the pair is resized to")
    args = p.parse_args()
    if not args.weights and not args.preset:
        p.error("name at least one network with --weights or --preset")
    keep_freed_memory()
    left, right = load_bench_pair(tuple(int(v) for v in args.size.split("x")))
    models = {name: load_model(name) for name in args.weights}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the untrained network's warning, once per preset
        models |= {f"{name} (untrained)": load_model(UNTRAINED, config=preset(name)) for name in args.preset}
    timed = {"SGBM": lambda: sgbm_disparity(left, right)}
    timed |= {name: (lambda m=m: predict(left, right, model=m, precision="fp32")) for name, m in models.items()}
    medians = _interleaved_medians(timed, args.rounds)
    for name, seconds in medians.items():
        print(f"{name:40s} {seconds * 1e3:7.1f} ms  / SGBM {seconds / medians['SGBM']:.2f}")


if __name__ == "__main__":
    main()
