"""Time several MSCVNet networks in turns with SGBM in one process, as `mscv bench` times its
methods (each called twice per round, the second call timed; medians), on the bundled KITTI pair:

    python scripts/time_networks.py --weights mscvnet-lite-thin mscvnet --rounds 11
    python scripts/time_networks.py --preset mscvnet-lite-thin mscvnet-lite-lean   # untrained widths

`--preset` times a preset's untrained network (random weights: its time, not its accuracy).
`--with-volumes` also times each network computing its 1/2-resolution volumes, as the viewer's
calls do (FastMSCVNet.fuse_volumes off). `--without-winograd` also times each network with its
3x3 convolutions as oneDNN's direct ones (fusion.WinogradConv2d off). `--kernels-from REV` also
times each network with the native kernels as git revision REV had them, in the same rounds (an
A/B of a kernel change that host noise cannot swamp; the revision's kernels must have the same
ABI):

    python scripts/time_networks.py --weights mscvnet-lite-thin --kernels-from HEAD --rounds 15

Prints each one's median and fastest call, and their ratios to SGBM's in the same rounds (docs/speed.md).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import warnings
from pathlib import Path

from mscv_viz.accel import native
from mscv_viz.accel.fusion import _Winograd
from mscv_viz.baselines.sgbm import sgbm_disparity
from mscv_viz.bench import _interleaved_times, load_bench_pair
from mscv_viz.config import preset
from mscv_viz.hardware import keep_freed_memory
from mscv_viz.inference import UNTRAINED, load_model, predict


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", nargs="*", default=[], help="names or .pt files of trained networks")
    p.add_argument("--preset", nargs="*", default=[], help="presets whose untrained networks to time")
    p.add_argument("--rounds", type=int, default=11, help="timed rounds (the median is reported)")
    p.add_argument("--size", default="375x1242", help="HxW the pair is resized to")
    p.add_argument("--kernels-from", metavar="REV", help="also time with the native kernels of this git revision")
    p.add_argument("--with-volumes", action="store_true", help="also time each network keeping its volumes")
    p.add_argument(
        "--without-winograd", action="store_true", help="also time each network with oneDNN's 3x3 convolutions"
    )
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
    if args.with_volumes:
        # the census, AD and correlation volumes computed (the stages' path, less the stages)
        timed |= {f"{name} with volumes": switched_off(m, "fuse_volumes", m, left, right) for name, m in models.items()}
    if args.without_winograd:
        # the 3x3 convolutions as oneDNN runs them
        timed |= {
            f"{name} without Winograd": switched_off(_Winograd, "enabled", m, left, right) for name, m in models.items()
        }
    if args.kernels_from:
        timed |= with_kernels_of(args.kernels_from, timed)
    times = _interleaved_times(timed, args.rounds)
    medians = {name: statistics.median(ts) for name, ts in times.items()}
    fastest = {name: min(ts) for name, ts in times.items()}
    for name in times:
        print(
            f"{name:40s} median {medians[name] * 1e3:7.1f} ms  / SGBM {medians[name] / medians['SGBM']:.2f}   "
            f"fastest {fastest[name] * 1e3:7.1f} ms  / SGBM {fastest[name] / fastest['SGBM']:.2f}"
        )


def switched_off(owner, switch: str, model, left, right):
    """predict() with the boolean class or model attribute `switch` of `owner` False for the call."""

    def call():
        setattr(owner, switch, False)
        try:
            return predict(left, right, model=model, precision="fp32")
        finally:
            setattr(owner, switch, True)

    return call


def with_kernels_of(rev: str, timed: dict) -> dict:
    """Each network of `timed` again, run with the kernel sources as `rev` had them (its .cpp and .h
    files of accel/native: one kernels.cpp before the split by family; built beside the working
    tree's; the operators find the library through native.library, swapped in for each call)."""
    folder = "mscv_viz/accel/native"
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{rev}:{folder}"], check=True, capture_output=True, text=True
    ).stdout.split()
    with tempfile.TemporaryDirectory() as tmp:
        for name in (n for n in names if n.endswith((".cpp", ".h"))):
            text = subprocess.run(["git", "show", f"{rev}:{folder}/{name}"], check=True, capture_output=True, text=True)
            (Path(tmp) / name).write_text(text.stdout)
        try:
            other = native.load(native.build(source=Path(tmp)))
        except ValueError as err:
            raise SystemExit(f"{rev}'s kernels cannot stand in for the working tree's: {err}") from err
    current = native.library

    def run_with_other(call):
        native.library = lambda: other
        try:
            return call()
        finally:
            native.library = current

    networks = {name: call for name, call in timed.items() if name != "SGBM"}
    return {f"{name} @{rev} kernels": (lambda c=call: run_with_other(c)) for name, call in networks.items()}


if __name__ == "__main__":
    main()
