# Two commands do all the set-up on a fresh machine (see README):
#   make run    installs what is missing, then runs the viewer on the bundled KITTI sample
#   make test   installs what is missing (test tools and headless Chromium too), then runs the suite
PYTHON ?= python3
PIP := $(PYTHON) -m pip
APT_PACKAGES := libusb-1.0-0 g++
TEST_APT_PACKAGES := chromium
ARGS ?=

.PHONY: run test install install-test lint bench clean

run: install
	$(PYTHON) app.py $(ARGS)

# The model-level tests run twice: with the native CPU kernels, then without them
# (MSCV_VIZ_NATIVE=0), the plain PyTorch path that GPUs and other CPUs take.
MODEL_TESTS := tests/model tests/ops tests/test_inference.py

test: install-test
	$(PYTHON) -m pytest tests $(ARGS)
	MSCV_VIZ_NATIVE=0 $(PYTHON) -m pytest $(MODEL_TESTS) $(ARGS)

install:
	@bash scripts/install.sh $(APT_PACKAGES)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e .

install-test:
	@bash scripts/install.sh $(APT_PACKAGES) $(TEST_APT_PACKAGES)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[dev]"

lint:
	ruff check mscv_viz tests app.py examples

clean:
	rm -rf outputs build *.egg-info .pytest_cache
