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

# Unit tests (incl. papermill runs of the ablation notebooks and the browser test), then every
# notebook top to bottom under nbval on the tiny configuration (LEGO_TINY=1), then a check that no
# meshcat server or notebook kernel was left running.
test: $(STAMP)
	bash scripts/ensure-chromium.sh || true
	$(PY) scripts/leftovers.py snapshot .test-processes
	OMP_NUM_THREADS=1 $(PY) -m pytest -q
	LEGO_TINY=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider --nbval-lax notebooks
	$(PY) scripts/leftovers.py check .test-processes

# Everything, slow checks included.
test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

bench: $(STAMP)
	$(PY) benchmarks/bench_model.py

# The main job: the synthetic `small` dataset (made if missing), every ablation notebook at the `small`
# preset with papermill (each unique model trained once, finished runs skipped), then the tables and
# figures under results/ and results/RUN_RECORD.md. `make tables` again resumes an interrupted sweep.
SMALL_DATA := data/synthetic-small
tables: $(STAMP)
	start=$$(date +%s) && \
	$(PY) -m lego data synth --out $(SMALL_DATA) --preset small --seed 0 && \
	$(PY) -m lego sweep --preset small --data $(SMALL_DATA) --results results --workers 2 --since $$start

clean-venv:
	rm -rf $(VENV)
