"""MSCVNet against SGBM on every validation pair in a folder of dataset layouts.

    python scripts/compare_methods.py --root DIR [--methods M ...] [--json OUT] [--write-docs docs/weights.md]

DIR holds datasets in the folders `evaluation.discover_datasets` knows (kitti2015/, kitti2012/,
middlebury2003/, middlebury2006-opencv/, middlebury2014/, sceneflow/). A method is a name of
`mscv_viz.methods` or METHOD@WEIGHTS (`mscvnet@mscvnet`, `mscvnet@untrained`, a .pt path).
Prints a markdown table per dataset (the same figures `mscv eval` gives), then one summary table,
datasets by methods, the one `--write-docs` puts between the markers of docs/weights.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

KEYS = {
    "kitti2015": ("d1_all", "d1_all_noc", "epe"),
    "kitti2012": ("out_noc_3", "out_all_3", "avg_all"),
    "middlebury2014": ("bad_2", "bad_1", "avgerr"),
    "eth3d": ("bad_1", "bad_1_nocc", "avgerr"),
    "sceneflow": ("epe", "bad_1", "bad_3"),
}
# The two figures of each dataset family in the summary table, with their labels.
HEADLINE = {
    "kitti2015": (("d1_all", "D1-all %"), ("epe", "EPE px")),
    "kitti2012": (("out_all_3", "Out-All-3 %"), ("avg_all", "Avg-All px")),
    "middlebury2014": (("bad_2", "bad-2 %"), ("avgerr", "avgerr px")),
    "eth3d": (("bad_1", "bad-1 %"), ("avgerr", "avgerr px")),
    "sceneflow": (("epe", "EPE px"), ("bad_3", ">3 px %")),
}
FOLDER_LABELS = {
    "kitti2015": "KITTI 2015",
    "kitti2012": "KITTI 2012",
    "middlebury2003": "Middlebury 2003",
    "middlebury2006-opencv": "Middlebury 2006",
    "middlebury2014": "Middlebury 2014",
    "eth3d": "ETH3D two-view",
    "sceneflow": "Scene Flow",
}
METHOD_LABELS = {
    "mscvnet": "MSCVNet (default)",
    "mscvnet@mscvnet": "MSCVNet full",
    "mscvnet@mscvnet-lite-thin": "MSCVNet lite-thin",
    "mscvnet@untrained": "MSCVNet untrained",
    "mscvnet-onnx": "MSCVNet ONNX",
    "sgbm": "SGBM",
    "sgbm3way": "SGBM 3-way",
    "sgbm-filtered": "SGBM filtered",
    "census-sgm": "census + SGM",
}
DOCS_BLOCK = "compare_methods"


def replace_block(text: str, name: str, block: str) -> str:
    """`text` with everything between `<!-- BEGIN name -->` and `<!-- END name -->` replaced by `block`.

    The marker lines stay; each must occur exactly once, BEGIN before END."""
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ValueError(f"expected one {begin!r} and one {end!r}, found {text.count(begin)} and {text.count(end)}")
    head, rest = text.split(begin)
    if end not in rest:
        raise ValueError(f"{end!r} comes before {begin!r}")
    _, tail = rest.split(end)
    return f"{head}{begin}\n{block.strip()}\n{end}{tail}"


def write_block(path: Path, name: str, block: str) -> None:
    """Replace the marked block `name` of the markdown file at `path` (see `replace_block`)."""
    path = Path(path)
    path.write_text(replace_block(path.read_text(), name, block))


def row_label(folder: str, pair_names: list[str]) -> str:
    """How the summary names a dataset: 'KITTI 2015 (2)', 'Middlebury 2003 cones (1)', 'FlyingThings3D (4)'."""
    label = FOLDER_LABELS.get(folder, folder)
    subsets = {n.split("/")[1] for n in pair_names if n.count("/") >= 2}
    if folder == "sceneflow" and len(subsets) == 1:
        label = subsets.pop()  # pairs of one Scene Flow subset: FlyingThings3D, Driving or Monkaa
    elif len(pair_names) == 1:
        label += " " + pair_names[0].split("/")[-1]  # a single pair is named: 'cones', 'Aloe'
    return f"{label} ({len(pair_names)})"


def method_label(spec: str, weights: str | None = None) -> str:
    if weights and "@" not in spec and spec.startswith("mscvnet"):
        return f"MSCVNet {weights}"
    return METHOD_LABELS.get(spec, spec)


def summary_table(rows: list[tuple[str, str, dict[str, dict]]]) -> str:
    """Markdown: one row per (label, dataset family, {method column: summary}), two figures per
    cell as `HEADLINE` names them; the lowest of each figure (all are errors) in bold."""
    methods = list(rows[0][2]) if rows else []
    lines = ["| dataset (pairs) | metric | " + " | ".join(methods) + " |", "|---|---|" + "---|" * len(methods)]
    for label, family, summaries in rows:
        headline = HEADLINE.get(family, (("epe", "EPE px"), ("bad_3", ">3 px %")))
        cells = {m: [] for m in methods}
        for key, _ in headline:
            shown = {m: "-" if summaries[m].get(key) is None else f"{summaries[m][key]:.2f}" for m in methods}
            best = min((t for t in shown.values() if t != "-"), key=float, default=None)
            for m, text in shown.items():
                cells[m].append(f"**{text}**" if text == best else text)
        metric = " / ".join(text for _, text in headline)
        lines.append(f"| {label} | {metric} | " + " | ".join(" / ".join(cells[m]) for m in methods) + " |")
    return "\n".join(lines)


def main() -> None:
    from mscv_viz.evaluation import default_validation_root, discover_datasets, evaluate_dataset
    from mscv_viz.methods import get_method

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = default_validation_root()
    p.add_argument("--root", type=Path, default=root, required=root is None, help="folder of dataset layouts")
    p.add_argument("--weights", default=None, help="MSCVNet checkpoint (default: the device's default weights)")
    p.add_argument("--methods", nargs="+", default=["mscvnet", "sgbm"], help="METHOD or METHOD@WEIGHTS")
    p.add_argument("--scale", type=float, default=1.0, help="MSCVNet input scale (see mscv predict --scale)")
    p.add_argument(
        "--precision", default="auto", choices=("auto", "fp32", "bf16"),
        help="MSCVNet's precision (auto: bf16 where the CPU has fast bf16); fp32 gives the same figures on every CPU",
    )  # fmt: skip
    p.add_argument("--json", type=Path, default=None)
    p.add_argument(
        "--write-docs",
        type=Path,
        default=None,
        metavar="MD",
        help=f"replace the table between <!-- BEGIN {DOCS_BLOCK} --> and <!-- END {DOCS_BLOCK} --> "
        "in this markdown file (docs/weights.md) with the summary table",
    )
    args = p.parse_args()
    methods = {}
    for spec in args.methods:
        name, _, weights = spec.partition("@")
        scale = args.scale if name == "mscvnet" else 1.0
        methods[spec] = get_method(name, weights or args.weights, scale=scale, precision=args.precision)
    report, summary_rows = {}, []
    for label, name, dataset in discover_datasets(args.root):
        keys = KEYS.get(name, ("epe",))
        print(f"\n{label} ({len(dataset)} pairs)\n\n| method | " + " | ".join(keys) + " | s/pair |")
        print("|---|" + "---|" * (len(keys) + 1))
        columns, pair_names = {}, []
        for method, fn in methods.items():
            pairs, summary = evaluate_dataset(name, dataset, method=fn, progress=False)
            pair_names = [str(r["name"]) for r in pairs]
            report.setdefault(label, {})[method] = summary
            columns[method_label(method, args.weights)] = summary
            cells = [f"{summary[k]:.2f}" if summary.get(k) is not None else "-" for k in keys]
            print(f"| {method} | " + " | ".join(cells) + f" | {summary['seconds_per_pair']:.2f} |")
        summary_rows.append((row_label(label, pair_names), name, columns))
    table = summary_table(summary_rows)
    print(f"\n{table}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=float))
    if args.write_docs:
        write_block(args.write_docs, DOCS_BLOCK, table)
        print(f"\nwrote the table into {args.write_docs}")


if __name__ == "__main__":
    main()
