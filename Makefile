# srbf — the README's commands.  Each target sets the machine up first (venv, pip
# packages, Debian's libllvm19 for drjit's CPU backend and chromium for the viewer
# tests) and then runs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.srbf-installed
PYTEST_ARGS ?=
# pytest workers for make test (pytest-xdist): the CI machine's two cores
TEST_WORKERS ?= 2

.PHONY: setup debian demo demo-verify lint test test-slow test-all test-gpu bench clean

# Debian packages: libllvm19 (drjit's CPU backend) and chromium (the viewer's browser tests)
setup: debian $(STAMP)

debian:
	@$(PYTHON) tools/ensure_debian.py

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all,dev]'
	$(PY) tools/warm_compiled.py
	@touch $@

demo: setup
	$(PY) -m pipeline.demo

# rerun the commands demo/report.json lists (into demo/rerun) and compare every figure
demo-verify: setup
	$(PY) -m pipeline.demo --verify

lint: setup
	$(VENV)/bin/ruff check srbf pipeline tests tools

# the default suite (what every change waits for; CI runs it): <= 6 minutes on 2 cores after setup
test: lint
	$(PY) -m pytest -q -m "not slow and not gpu" -n $(TEST_WORKERS) $(PYTEST_ARGS)

# the long tests: Dask clusters, 512-spp Mitsuba ground truth, every baseline codec
test-slow: setup
	$(PY) -m pytest -q -m "slow and not gpu" $(PYTEST_ARGS)

# everything but the CUDA tests (CI runs both halves)
test-all: test test-slow

# the CUDA tests (they skip where no GPU is present)
test-gpu: setup
	$(PY) -m pytest -q -m "gpu" $(PYTEST_ARGS)

bench: setup
	$(VENV)/bin/srbf bench fit
	$(VENV)/bin/srbf bench relight

clean:
	rm -rf $(VENV) demo build *.egg-info .pytest_cache
