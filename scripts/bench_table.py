"""The MSCVNet-against-SGBM table of docs/speed.md from `mscv bench --json` runs, one row per run.

    mscv bench --size 375x1242 --repeats 9 --no-rerun --json quiet.json
    python scripts/bench_table.py quiet.json [busy.json ...] [--label "quiet machine" ...] [--write-docs docs/speed.md]

Prints the markdown table; --write-docs puts it between `<!-- BEGIN bench -->` and
`<!-- END bench -->` in that file. Each row is one run at one size (default 375x1242).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from compare_methods import write_block

DOCS_BLOCK = "bench"
HEADER = (
    "| when | SGBM | SGBM 3-way | MSCVNet fp32 | MSCVNet bf16 (default) | **bf16 / SGBM** "
    "| mean \\|d_bf16 - d_fp32\\| | GroupNorm weights, bf16 | / SGBM |"
)


def _ms(row: dict, key: str) -> str:
    return "-" if row.get(key) is None else f"{row[key] * 1e3:.0f} ms"


def _num(row: dict, key: str, digits: int, template: str = "{}") -> str:
    return "-" if row.get(key) is None else template.format(f"{row[key]:.{digits}f}")


def bench_row(label: str, results: dict, size: str = "375x1242") -> str:
    """One table row from a `mscv bench --json` result at `size` (HxW)."""
    rows = [r for r in results.get("sizes", []) if r.get("size") == size]
    if not rows:
        raise ValueError(f"no {size} figures in this bench result (sizes: {[r.get('size') for r in results['sizes']]})")
    r = rows[0]
    cells = [
        label,
        _ms(r, "sgbm_s"),
        _ms(r, "sgbm3way_s"),
        _ms(r, "mscvnet_fp32_s"),
        _ms(r, "mscvnet_bf16_s"),
        _num(r, "ratio_bf16_vs_sgbm", 2, "**{}**"),
        _num(r, "mscvnet_bf16_mean_abs_diff_px", 3, "{} px"),
        _ms(r, "mscvnet_group_norm_s"),
        _num(r, "ratio_group_norm_vs_sgbm", 2),
    ]
    return "| " + " | ".join(cells) + " |"


def bench_table(runs: list[tuple[str, dict]], size: str = "375x1242") -> str:
    """The whole table: the header, then one row per (label, bench result)."""
    return "\n".join([HEADER, "|---" * 9 + "|"] + [bench_row(label, results, size) for label, results in runs])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="JSON files written by mscv bench --json")
    p.add_argument("--label", action="append", default=None, help="the 'when' cell of each run (default: file name)")
    p.add_argument("--size", default="375x1242", help="HxW row of each run to show (default 375x1242)")
    p.add_argument(
        "--write-docs",
        type=Path,
        default=None,
        metavar="MD",
        help=f"replace the table between <!-- BEGIN {DOCS_BLOCK} --> and <!-- END {DOCS_BLOCK} --> here",
    )
    args = p.parse_args()
    labels = args.label or []
    if len(labels) > len(args.runs):
        p.error(f"{len(labels)} --label for {len(args.runs)} runs")
    labels += [path.stem for path in args.runs[len(labels) :]]
    table = bench_table([(label, json.loads(path.read_text())) for label, path in zip(labels, args.runs)], args.size)
    print(table)
    if args.write_docs:
        write_block(args.write_docs, DOCS_BLOCK, table)
        print(f"\nwrote the table into {args.write_docs}")


if __name__ == "__main__":
    main()
