"""Run the kernel tests with the native kernels' 16-lane (AVX-512) code paths on a CPU without
AVX-512: the kernel sources are built (native.build, its flags) with `__AVX512F__` renamed to a macro of
its own and that macro defined, so every `#if defined(__AVX512F__)` branch compiles to GCC's generic 16-lane vectors,
which run (slowly) on AVX2. The instruction selection is the compiler's; this checks the
branches' logic (lane counts, transposes, blocks) where no AVX-512 machine is at hand:

    python scripts/test_16_lanes.py            # tests/accel, tests/ops, tests/model
    python scripts/test_16_lanes.py -k reduce  # extra arguments go to pytest

The two tests of how the library is built (a missing compiler, an unwritable cache) are left
out: here the library is swapped in, not built.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MACRO = "MSCV_LANES16"


def pytest_configure(config) -> None:
    """pytest plugin side: swap the built library for the 16-lane one before any test runs."""
    from mscv_viz.accel import native

    lib = native.load(Path(os.environ["MSCV_VIZ_LANES16_LIBRARY"]))

    class Swapped:
        def __call__(self):
            return lib

        def cache_clear(self) -> None:
            pass

    native.library = Swapped()


def main() -> int:
    from mscv_viz.accel import native

    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "kernels16"
        source.mkdir()
        for file in native.sources():
            (source / file.name).write_text(f"#define {MACRO}\n" + file.read_text().replace("__AVX512F__", MACRO))
        try:
            library = native.build(source=source)
        except subprocess.CalledProcessError as err:
            sys.stderr.write(err.stderr)
            return err.returncode
        env = dict(os.environ, MSCV_VIZ_LANES16_LIBRARY=str(library))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "scripts"), env.get("PYTHONPATH")]))
        skip = "not a_missing_compiler_turns_the_kernels_off and not an_unwritable_cache_turns_the_kernels_off"
        args = ["-p", "test_16_lanes", "-k", skip, "tests/accel", "tests/ops", "tests/model", *sys.argv[1:]]
        return subprocess.run([sys.executable, "-m", "pytest", *args], cwd=ROOT, env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
