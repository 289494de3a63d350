"""Data flows one way and imports follow it (STYLE.md, "The shape of the house").

Two checks: nothing below sinks/ imports a viewer package (import the core in a subprocess and
look at sys.modules), and no module of the project imports from a layer above its own (every
module's imports, read with ast: top-level, inside functions and under TYPE_CHECKING alike).
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mscv_viz"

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
    "mscv_viz.diagnostics.frame",
    "mscv_viz.inference",
    "mscv_viz.sinks.entities",
    "mscv_viz.pipeline",
    "mscv_viz.app",
]
VIEWER_PACKAGES = ["rerun", "viser", "open3d"]

# Lowest first. A module may import from its own layer and the layers below it. Names are the
# first part under mscv_viz ("" is the package's own __init__); scripts and tests are outside.
LAYERS = [
    ("errors", "config", "resources", "hardware"),  # hardware: what this CPU and device can do
    ("io",),
    ("ops",),
    ("model",),
    ("accel",),  # the one seam for speed: fused twins of model/'s modules, the native operators
    ("datasets", "metrics", "baselines"),
    ("", "inference", "export", "methods", "evaluation", "comparison"),  # numpy pairs in, disparities out
    ("diagnostics",),  # numpy views of one pair's stages
    ("sinks",),  # Rerun, Viser, Open3D, files
    ("pipeline", "attribution"),  # a sample -> its FrameDiagnostics; a pair's or dataset's causes of errors
    ("train", "bench", "profile"),
    ("flags",),  # the flags and registries' choices both command lines share
    ("app", "cli", "__main__"),  # the command lines: app.py and mscv
]
APART = ("app", "cli")  # neither command line imports the other: what they share is in flags
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}
NATIVE = "mscv_viz.accel.native"
NATIVE_USERS = ("accel",)  # the acceleration seam (STYLE.md pattern 11): ops and model stay plain PyTorch


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def project_imports(module: str, path: Path) -> set[str]:
    """Every mscv_viz module `module` imports, `from a import b` resolved to a.b where that is a module."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for a in node.names:
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base)
    return {m for m in found if m == "mscv_viz" or m.startswith("mscv_viz.")}


def layer(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


def test_every_module_has_a_layer():
    assert sorted({layer(m) for m in MODULES} - set(RANK)) == [], "add the new module to LAYERS"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_from_a_higher_layer(module):
    upward = sorted(
        f"{target} (layer {layer(target) or 'mscv_viz'})"
        for target in project_imports(module, MODULES[module])
        if target in MODULES and RANK[layer(target)] > RANK[layer(module)]
    )
    assert upward == [], f"{module} (layer {layer(module) or 'mscv_viz'}) imports upward: {', '.join(upward)}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if layer(m) in APART))
def test_the_command_lines_stay_apart(module):
    others = {t for t in project_imports(module, MODULES[module]) if layer(t) in APART and layer(t) != layer(module)}
    assert others == set(), f"{module} imports {', '.join(sorted(others))}: move what they share to flags"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_only_the_acceleration_package_calls_the_native_kernels(module):
    if layer(module) in NATIVE_USERS:
        return
    assert NATIVE not in project_imports(module, MODULES[module])


def test_the_checks_see_what_they_guard():
    """Spot checks of the reader itself, so a parsing slip cannot make the tests above vacuous."""
    assert NATIVE in project_imports("mscv_viz.accel.operators", MODULES["mscv_viz.accel.operators"])
    assert "mscv_viz.diagnostics.frame" in project_imports(
        "mscv_viz.sinks.rerun_sink", MODULES["mscv_viz.sinks.rerun_sink"]
    )  # under TYPE_CHECKING
    assert "mscv_viz.pipeline" in project_imports("mscv_viz.app", MODULES["mscv_viz.app"])
    assert {"mscv_viz.viewer", "mscv_viz.utils"}.isdisjoint(MODULES)


def test_core_imports_no_viewer_package():
    code = (
        "import importlib, json, sys\n"
        f"for m in {CORE!r}: importlib.import_module(m)\n"
        f"print(json.dumps([p for p in {VIEWER_PACKAGES!r} if p in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_model_files_name_figure_1s_parts():
    """model/ draws the figure: a file per part, and MSCVNet composing them."""
    parts = {"traditional", "features", "guidance", "hourglass", "heads", "mscvnet"}
    assert parts <= {p.stem for p in (PACKAGE / "model").glob("*.py")}
    source = (PACKAGE / "model" / "mscvnet.py").read_text()
    for name in ("TraditionalVolume", "UNetFeatures", "GuidanceEncoder", "Hourglass", "SoftArgminHead"):
        assert f"class {name}(" not in source and name in source  # defined in its own file, composed here


def test_the_house_stays_readable():
    """Issue #41's bounds: no function in the package over 100 lines, no native source over 800,
    at most 8 scripts (with their README), no reference page in docs/ over 250 lines (the logs,
    docs/runs.md and docs/log/, are records and may grow)."""
    root = Path(__file__).resolve().parents[1]
    long = [
        f"{path.relative_to(root)}:{node.name} ({node.end_lineno - node.lineno + 1})"
        for path in (root / "mscv_viz").rglob("*.py")
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno + 1 > 100
    ]
    assert not long, long
    native = [
        p for p in (root / "mscv_viz" / "accel" / "native").glob("*.[ch]*") if len(p.read_text().splitlines()) > 800
    ]
    assert not native, native
    scripts = [p for p in (root / "scripts").iterdir() if p.is_file() and p.name != "README.md"]
    assert (root / "scripts" / "README.md").is_file() and len(scripts) <= 8, sorted(p.name for p in scripts)
    pages = [
        p.name for p in (root / "docs").glob("*.md") if p.name != "runs.md" and len(p.read_text().splitlines()) > 250
    ]
    assert not pages, pages
