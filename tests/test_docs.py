"""README.md and docs/: what a user's clone can read, and the scripts that regenerate the tables."""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _script(name: str):
    sys.path.insert(0, str(SCRIPTS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(SCRIPTS))


compare_methods = _script("compare_methods")
bench_table = _script("bench_table")

TEXT = "intro\n<!-- BEGIN t -->\n| old |\n<!-- END t -->\nafter\n"


def test_replace_block_swaps_only_the_marked_text():
    out = compare_methods.replace_block(TEXT, "t", "| new |\n|---|\n")
    assert out == "intro\n<!-- BEGIN t -->\n| new |\n|---|\n<!-- END t -->\nafter\n"
    assert compare_methods.replace_block(out, "t", "| new |\n|---|") == out  # a second run changes nothing


@pytest.mark.parametrize(
    "text, message",
    [
        ("no markers", "expected one '<!-- BEGIN t -->'"),
        (TEXT + TEXT, "found 2 and 2"),
        ("<!-- END t -->\n<!-- BEGIN t -->\n", "comes before"),
    ],
)
def test_replace_block_refuses_missing_doubled_or_reversed_markers(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        compare_methods.replace_block(text, "t", "x")


def test_write_block_rewrites_the_file(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(TEXT)
    compare_methods.write_block(page, "t", "| new |")
    assert page.read_text() == "intro\n<!-- BEGIN t -->\n| new |\n<!-- END t -->\nafter\n"


def test_summary_table_matches_the_committed_weights_table():
    """A row built from the committed figures comes out exactly as docs/weights.md has it: the
    generator and the page agree on format, bold (lowest per figure) and labels."""
    columns = ["mscvnet", "mscvnet@mscvnet", "census-sgm", "mscvnet@untrained"]
    figures = [(5.76, 1.23), (5.88, 1.21), (7.28, 1.71), (8.00, 1.52)]
    summaries = {compare_methods.method_label(m): {"d1_all": a, "epe": b} for m, (a, b) in zip(columns, figures)}
    label = compare_methods.row_label("kitti2015", ["kitti2015/training/000000_10", "kitti2015/training/000001_10"])
    table = compare_methods.summary_table([(label, "kitti2015", summaries)])
    page = (ROOT / "docs" / "weights.md").read_text()
    block = page.split("<!-- BEGIN compare_methods -->\n")[1].split("<!-- END compare_methods -->")[0]
    header, rule, row = table.splitlines()
    assert block.splitlines()[:3] == [header, rule, row]


def test_summary_table_marks_missing_figures_and_ties():
    table = compare_methods.summary_table(
        [("X (1)", "middlebury2014", {"a": {"bad_2": 1.0, "avgerr": None}, "b": {"bad_2": 1.001, "avgerr": 2.0}})]
    )
    assert table.splitlines()[-1] == "| X (1) | bad-2 % / avgerr px | **1.00** / - | **1.00** / **2.00** |"


@pytest.mark.parametrize(
    "folder, names, label",
    [
        ("middlebury2003", ["middlebury2003/cones"], "Middlebury 2003 cones (1)"),
        ("middlebury2006-opencv", ["middlebury2006/Aloe"], "Middlebury 2006 Aloe (1)"),
        ("sceneflow", [f"sceneflow/FlyingThings3D/clean/TEST/A/0000/{i}" for i in range(4)], "FlyingThings3D (4)"),
        ("kitti2012", ["kitti2012/training/000000_10", "kitti2012/training/000001_10"], "KITTI 2012 (2)"),
    ],
)
def test_row_label(folder, names, label):
    assert compare_methods.row_label(folder, names) == label


def test_bench_row_matches_the_committed_speed_table():
    run = {"sizes": [{"size": "375x1242", "sgbm_s": 0.200, "sgbm3way_s": 0.079, "mscvnet_fp32_s": 0.374,
                      "mscvnet_bf16_s": 0.146, "ratio_bf16_vs_sgbm": 0.73, "mscvnet_bf16_mean_abs_diff_px": 0.008,
                      "mscvnet_group_norm_s": 0.185, "ratio_group_norm_vs_sgbm": 0.92}]}  # fmt: skip
    table = bench_table.bench_table([("quiet machine (20:18)", run)])
    page = (ROOT / "docs" / "speed.md").read_text()
    block = page.split("<!-- BEGIN bench -->\n")[1].split("<!-- END bench -->")[0]
    assert block.splitlines()[:3] == table.splitlines()


def test_bench_row_without_bf16_or_group_norm_leaves_dashes():
    run = {"sizes": [{"size": "375x1242", "sgbm_s": 0.2, "sgbm3way_s": 0.1, "mscvnet_fp32_s": 0.4}]}
    assert bench_table.bench_row("cpu", run).endswith("| 400 ms | - | - | - | - | - |")
    with pytest.raises(ValueError, match="no 256x832 figures"):
        bench_table.bench_row("cpu", run, "256x832")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_pages_reference_nothing_outside_the_repository(page):
    assert "../shared" not in page.read_text()


def test_readme_is_a_product_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert "make run" in text and "make test" in text
    for link in re.findall(r"\]\((docs/[^)]+)\)", text):
        assert (ROOT / link).is_file(), link
