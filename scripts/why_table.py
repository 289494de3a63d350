"""Why the network's pixels are wrong, per validation group: `mscv eval --why` over a folder of
dataset layouts, one table (groups by causes) for docs/why.md.

    python scripts/why_table.py --root DIR [--weights W] [--write-docs docs/why.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_methods import row_label, write_block  # noqa: E402

DOCS_BLOCK = "why_table"


def main() -> None:
    from mscv_viz.attribution import dataset_why
    from mscv_viz.diagnostics.why_wrong import CAUSES
    from mscv_viz.evaluation import default_validation_root, discover_datasets
    from mscv_viz.inference import load_model

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = default_validation_root()
    p.add_argument("--root", type=Path, default=root, required=root is None, help="folder of dataset layouts")
    p.add_argument("--weights", default=None, help="MSCVNet weights (default: the CPU's, the lighter network)")
    p.add_argument("--write-docs", type=Path, default=None, metavar="MD", help=f"replace the {DOCS_BLOCK} block")
    args = p.parse_args()
    model = load_model(args.weights)
    lines = [
        "| group (pairs) | wrong pixels | " + " | ".join(CAUSES) + " |",
        "|---|---|" + "---|" * len(CAUSES),
    ]
    for folder, name, dataset in discover_datasets(args.root):
        report = dataset_why(model, name, dataset)
        label = row_label(folder, [p["name"] for p in report["pairs"]] or [str(n) for n in dataset.names])
        cells = [f"{report['share_percent'][c]:.1f} ({report['on_mask_percent'][c]:.0f})" for c in CAUSES]
        lines.append(f"| {label} | {report['wrong_pixels']} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    if args.write_docs:
        write_block(args.write_docs, DOCS_BLOCK, table)
        print(f"wrote the table into {args.write_docs}")


if __name__ == "__main__":
    main()
