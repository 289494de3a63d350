# Two commands do all the set-up on a fresh machine (see README):
#   make run    installs what is missing, then runs the viewer on the bundled KITTI sample
#   make test   installs what is missing (test tools and headless Chromium too), then runs the suite
# Python packages go into the virtual environment .venv, made from $(PYTHON); Debian's system
# Python needs the python3-venv package for that, installed with the other Debian packages.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# (Re)made when it has no working pip: never made, made before python3-venv was there, or its Python is gone.
MAKE_VENV = $(PIP) --version >/dev/null 2>&1 || $(PYTHON) -m venv --clear $(VENV)
APT_PACKAGES := libusb-1.0-0 g++ python3-venv
# mesa-vulkan-drivers: Mesa's lavapipe, so Rerun's native viewer runs headless in tests/sinks/test_rerun_screenshots.py
TEST_APT_PACKAGES := chromium mesa-vulkan-drivers
ARGS ?=

.PHONY: run test install install-test lint bench clean

run: install
	$(PY) app.py $(ARGS)

# The model-level tests run twice: with the native CPU kernels, then without them
# (MSCV_VIZ_NATIVE=0), the plain PyTorch path that GPUs and other CPUs take. On an AVX-512 CPU
# a third time with PyTorch, oneDNN, MKL and the native kernels held at AVX2 (the code an
# AVX2-only CPU runs; the same variables as mscv_viz.hardware.AVX2_EMULATION_ENV).
MODEL_TESTS := tests/model tests/ops tests/accel tests/test_inference.py tests/test_hardware.py
AVX2_ENV := ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2

test: install-test
	$(PY) -m pytest tests $(ARGS)
	MSCV_VIZ_NATIVE=0 $(PY) -m pytest $(MODEL_TESTS) $(ARGS)
	@if grep -qw avx512f /proc/cpuinfo 2>/dev/null; then \
		echo "model tests again with AVX2 code only: $(AVX2_ENV)"; \
		$(AVX2_ENV) $(PY) -m pytest $(MODEL_TESTS) $(ARGS); \
	fi

install:
	@bash scripts/install.sh $(APT_PACKAGES)
	@$(MAKE_VENV)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e .

install-test:
	@bash scripts/install.sh $(APT_PACKAGES) $(TEST_APT_PACKAGES)
	@$(MAKE_VENV)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[dev]"

lint:
	$(PY) -m ruff check mscv_viz tests app.py examples

clean:
	rm -rf outputs build *.egg-info .pytest_cache
