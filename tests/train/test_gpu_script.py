"""scripts/gpu_train.py, run at a toy size on the CPU: trains by time, writes weights and a table."""

import importlib.util
import json
from pathlib import Path

from .test_trainer import _unlabeled_manifest

REPO = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("gpu_train", REPO / "scripts" / "gpu_train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_gpu_script_trains_for_its_minutes_and_scores_the_result(tmp_path):
    manifest = _unlabeled_manifest(tmp_path)
    root = tmp_path / "validation"
    root.mkdir()
    (root / "kitti2015").symlink_to(REPO / "mscv_viz" / "samples" / "kitti2015")
    out = tmp_path / "run"
    args = ["--tiny", "--minutes", "0.1", "--unlabeled", str(manifest), "--validation-root", str(root),
            "--out", str(out)]  # fmt: skip
    assert _script().main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] >= 1 and summary["device"] == "cpu"
    table = (out / "validation.md").read_text()
    assert "| kitti2015 | d1_all |" in table and "corr_s2" in table and "sgbm" in table
    assert (out / "last.pt").is_file()
