"""MSCVNet against SGBM on every real pair in a folder of dataset layouts (default ../shared/data).

    python scripts/compare_methods.py [--root DIR] [--weights W] [--json OUT]

Prints a markdown table per dataset: the same figures `mscv eval` gives, for each method.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mscv_viz.evaluation import default_validation_root, discover_datasets, evaluate_dataset
from mscv_viz.methods import get_method

KEYS = {"kitti2015": ("d1_all", "d1_all_noc", "epe"), "kitti2012": ("out_noc_3", "out_all_3", "avg_all"),
        "middlebury2014": ("bad_2", "bad_1", "avgerr"), "sceneflow": ("epe", "bad_1", "bad_3")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=default_validation_root())
    p.add_argument("--weights", default=None, help="MSCVNet checkpoint (default: the shipped weights)")
    p.add_argument("--methods", nargs="+", default=["mscvnet", "sgbm"])
    p.add_argument("--scale", type=float, default=1.0, help="MSCVNet input scale (see mscv predict --scale)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    methods = {m: get_method(m, args.weights, scale=args.scale if m == "mscvnet" else 1.0) for m in args.methods}
    report = {}
    for label, name, dataset in discover_datasets(args.root):
        keys = KEYS.get(name, ("epe",))
        print(f"\n{label} ({len(dataset)} pairs)\n\n| method | " + " | ".join(keys) + " | s/pair |")
        print("|---|" + "---|" * (len(keys) + 1))
        for method, fn in methods.items():
            _, summary = evaluate_dataset(name, dataset, method=fn, progress=False)
            report.setdefault(label, {})[method] = summary
            cells = [f"{summary[k]:.2f}" if summary.get(k) is not None else "-" for k in keys]
            print(f"| {method} | " + " | ".join(cells) + f" | {summary['seconds_per_pair']:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=float))


if __name__ == "__main__":
    main()
