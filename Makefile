# Two commands: `make test` (the test suite) and `make tables` (the main job).
# Each creates the virtual environment in .venv first if it is missing or out of date.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv test test-all bench bench-fscore tables clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# Unit tests (incl. papermill runs of the ablation notebooks and the browser test), then every
# notebook top to bottom under nbval on the tiny configuration (LEGO_TINY=1), then a check that no
# meshcat server or notebook kernel was left running.
# PYTEST_MARKS picks the unit tests by marker (default: pyproject's "not slow").
test: $(STAMP)
	bash scripts/ensure-chromium.sh || true
	$(PY) scripts/leftovers.py snapshot .test-processes
	OMP_NUM_THREADS=1 $(PY) -m pytest -q $(if $(PYTEST_MARKS),-m '$(PYTEST_MARKS)')
	LEGO_TINY=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider --nbval-lax notebooks
	$(PY) scripts/leftovers.py check .test-processes

# Everything `test` runs, plus the tests marked slow.
test-all: $(STAMP)
	$(MAKE) test PYTEST_MARKS='slow or not slow'

# Every benchmark that needs nothing beyond .venv (see benchmarks/README.md); bench-fscore installs
# Open3D into benchmarks/.venv-open3d (about 1.4 GB) for the public F-score protocol.
BENCHMARKS := $(filter-out benchmarks/bench_fscore.py,$(wildcard benchmarks/bench_*.py))
bench: $(STAMP)
	for b in $(BENCHMARKS); do echo "== $$b"; $(PY) $$b || exit 1; done

bench-fscore: $(STAMP)
	$(PY) benchmarks/bench_fscore.py

# The main job: the synthetic `small` dataset (made if missing), every ablation notebook at the `small`
# preset with papermill (each unique model trained once, finished runs skipped; SEEDS seeds per setting),
# the tutorials executed at their defaults into results/tutorials/ (.ipynb and .html; their models come from
# the same cache) by the same workers whenever no run can start (they fill the sweep's end), then the tables
# and figures under results/ and results/RUN_RECORD.md.
# `make tables` again resumes an interrupted sweep.
SMALL_DATA := data/synthetic-small
SEEDS ?= 1
tables: $(STAMP)
	start=$$(date +%s) && \
	$(PY) -m lego data synth --out $(SMALL_DATA) --preset small --seed 0 && \
	$(PY) -m lego sweep --preset small --data $(SMALL_DATA) --results results --workers 2 --seeds $(SEEDS) \
		--since $$start --tutorials results/tutorials

clean-venv:
	rm -rf $(VENV)
