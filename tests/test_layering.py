"""Nothing below sinks/ imports a viewer package (STYLE.md: data flows one way)."""

import json
import subprocess
import sys
from pathlib import Path

CORE = [
    "mscv_viz",
    "mscv_viz.model",
    "mscv_viz.ops",
    "mscv_viz.datasets",
    "mscv_viz.metrics",
    "mscv_viz.diagnostics",
    "mscv_viz.diagnostics.colors",
    "mscv_viz.diagnostics.pointcloud",
    "mscv_viz.diagnostics.cost_curves",
    "mscv_viz.diagnostics.volumes",
    "mscv_viz.inference",
    "mscv_viz.sinks.entities",
    "mscv_viz.viewer",
]
VIEWER_PACKAGES = ["rerun", "viser", "open3d"]


def test_core_imports_no_viewer_package():
    code = (
        "import importlib, json, sys\n"
        f"for m in {CORE!r}: importlib.import_module(m)\n"
        f"print(json.dumps([p for p in {VIEWER_PACKAGES!r} if p in sys.modules]))\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
