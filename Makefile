# Two commands: `make test` (the test suite) and `make tables` (the main job).
# Each creates the virtual environment in .venv first if it is missing or out of date.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv test test-all bench tables clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# Unit tests, notebook tests (nbval on the tiny configuration) and papermill smoke runs.
test: $(STAMP)
	bash scripts/ensure-chromium.sh || true
	OMP_NUM_THREADS=1 $(PY) -m pytest -q

# Everything, slow checks included.
test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

bench: $(STAMP)
	$(PY) benchmarks/bench_model.py

clean-venv:
	rm -rf $(VENV)
