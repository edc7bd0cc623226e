# The two commands: `make run` serves the bundled models, `make test` runs the lint checks
# (ruff check, ruff format --check, mypy) and then the whole suite; `make test-fast` skips the
# slow and live-server tests, `make lint` runs only the checks, `make format` fixes what it can.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8080
STORE ?= model_store
LINT_DIRS := service training benchmarks tests

.PHONY: run test test-fast lint format bench bench-gpu bench-geometry profile models soak import-objectron clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@ $(VENV)/.installed-run

run: $(VENV)/.installed-run
	$(BIN)/sextant serve --host $(HOST) --port $(PORT) --store $(STORE)

# the same checks as .pre-commit-config.yaml
lint: $(VENV)/.installed-test
	$(BIN)/ruff check $(LINT_DIRS)
	$(BIN)/ruff format --check $(LINT_DIRS)
	$(BIN)/mypy service

test: lint
	$(BIN)/python -m pytest

test-fast: $(VENV)/.installed-test
	$(BIN)/python -m pytest -m "not slow and not live"

format: $(VENV)/.installed-test
	$(BIN)/ruff check --fix $(LINT_DIRS)
	$(BIN)/ruff format $(LINT_DIRS)

$(VENV)/.installed-bench: pyproject.toml | $(VENV)/.installed-test
	$(BIN)/python -m pip install -q -e '.[test,bench]'
	touch $@

bench-geometry: $(VENV)/.installed-test
	$(BIN)/python benchmarks/bench_geometry.py

# the performance report: raw onnxruntime, in-process pipeline, HTTP service, naive and
# LitServe baselines, scaling; writes docs/performance.md (about 5 minutes)
bench: $(VENV)/.installed-bench
	$(BIN)/python benchmarks/perf_report.py --store $(STORE) $(BENCH_ARGS)

# where a frame's time goes: py-spy profiles at c=1 (in process) and at saturation (HTTP, c=16),
# printed as markdown (3-4 minutes; PROFILE_ARGS="--seconds 30 --out-json profile.json");
# docs/performance-profile.md holds one run and its analysis
profile: $(VENV)/.installed-bench
	$(BIN)/python benchmarks/profile_frame.py --store $(STORE) $(PROFILE_ARGS)

# the GPU section alone (a minute or two; GPU_BENCH_ARGS="--quick"): the store's models and the
# in-process pipeline on onnxruntime's CUDA provider, printed as markdown; one "skipped" line
# and exit 0 without it. Needs onnxruntime's GPU build in place of the CPU one (the `gpu` extra,
# docs/performance.md, "GPU")
bench-gpu: $(VENV)/.installed-test
	$(BIN)/python benchmarks/bench_gpu.py --store $(STORE) $(GPU_BENCH_ARGS)

# regenerate the synthetic data, train, export and evaluate the bundled models (about 2.5 hours
# on 2 CPU cores; resumable: run it again after an interruption); see training/README.md
models: | $(BIN)/python
	PY=$(BIN)/python bash training/make_models.sh

# a bounded soak at about 70% of saturation (default 10 minutes; SOAK_ARGS="--duration 60s")
soak: $(VENV)/.installed-test
	$(BIN)/python benchmarks/soak.py $(SOAK_ARGS)

# fetch MediaPipe Objectron from npm (pinned), convert to ONNX, check against TFLite, and write
# the objectron-* models, object set and pipelines into the store (needs npm; about a minute)
import-objectron: | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[import]'
	$(BIN)/python -m training.import_objectron --store $(STORE)

.PHONY: image image-test chromium

# the container image, with podman or docker (installed with apt when missing and root); where
# python:3.11-slim cannot be pulled, its base is bootstrapped from Debian packages
# (docs/deployment.md, "Building the image")
image:
	bash deploy/image/build.sh

# build the image, run it, wait for /readyz, POST the README's example and check the poses
image-test:
	bash deploy/image/test.sh

# Debian's chromium + chromium-driver for the demo page's browser test (apt, when root)
chromium:
	bash deploy/ci/chromium.sh

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
