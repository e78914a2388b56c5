# Two commands: `make test` (the test suite) and `make tables` (the main job).
# Each creates the virtual environment in .venv first if it is missing or out of date.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv test test-all bench bench-fscore tables dag docs clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# ruff (pyflakes and import order), `snakemake --lint` of the workflow (scripts/lint_workflow.py: only the findings the Snakefile gives a reason for),
# unit tests (incl. papermill runs of the ablation notebooks and the browser test), then every
# notebook top to bottom under nbval on the tiny configuration (LEGO_TINY=1), then a check that no
# meshcat server or notebook kernel was left running.
# PYTEST_MARKS picks the unit tests by marker (default: pyproject's "not slow").
# Both runs spread their test files over the cores (pytest-xdist, -n auto; --dist loadfile keeps a file, its
# module fixtures and a notebook's cells, on one worker, in order).
test: $(STAMP)
	bash scripts/ensure-chromium.sh || true
	$(PY) scripts/leftovers.py snapshot .test-processes
	$(PY) -m ruff check lego tests benchmarks scripts
	$(PY) scripts/lint_workflow.py
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n auto --dist loadfile $(if $(PYTEST_MARKS),-m '$(PYTEST_MARKS)')
	LEGO_TINY=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -n auto --dist loadfile -p no:cacheprovider --nbval-lax notebooks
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

# The main job, a Snakemake workflow (workflow/Snakefile; `python -m lego sweep` is its front): the synthetic
# `small` dataset (made if missing) -> the pretrained stem -> each unique model trained once and evaluated
# (SEEDS seeds per setting) -> every ablation notebook at the `small` preset executed by papermill as a report
# of its model -> the tables and figures under results/, the tutorials executed at their defaults into
# results/tutorials/ (.ipynb and .html), and results/RUN_RECORD.md. A job is done when its output exists:
# `make tables` again resumes an interrupted run and re-runs exactly what a change of code, data or preset
# touches. EXECUTOR=slurm submits every job to SLURM (profile workflow/profiles/slurm); CORES bounds the local one.
SMALL_DATA := data/synthetic-small
SEEDS ?= 1
EXECUTOR ?= local
CORES ?= $(shell nproc)
tables: $(STAMP)
	start=$$(date +%s) && \
	$(PY) -m lego sweep --preset small --data $(SMALL_DATA) --results results --seeds $(SEEDS) \
		--executor $(EXECUTOR) --cores $(CORES) --since $$start --tutorials results/tutorials

# The engine's drawing of `make tables` (its rule graph) into docs/workflow.svg and .png (needs Graphviz's dot).
dag: $(STAMP)
	mkdir -p docs
	$(PY) -m lego sweep --preset small --data $(SMALL_DATA) --tutorials results/tutorials -- --rulegraph --quiet all \
		| sed -n '/^digraph/,$$p' > docs/workflow.dot
	dot -Tsvg docs/workflow.dot -o docs/workflow.svg && dot -Tpng -Gdpi=110 docs/workflow.dot -o docs/workflow.png

# The documentation site into docs/_build/html (open docs/_build/html/index.html): Sphinx with myst-nb, configured
# by docs/conf.py, over the repository's Markdown pages and the executed tutorials under results/tutorials/, shown
# with their stored outputs (no notebook is executed). -W --keep-going: every warning is reported and fails the build.
docs: $(STAMP)
	@$(PY) -c 'import sphinx, myst_nb, pydata_sphinx_theme' 2>/dev/null || { \
		echo "make docs: sphinx, myst-nb and pydata-sphinx-theme are missing from $(VENV) (they are in the dev extra): $(PY) -m pip install -e '.[dev]'" >&2; exit 1; }
	$(PY) -m sphinx -b html -c docs -d docs/_build/doctrees -W --keep-going -q . docs/_build/html

clean-venv:
	rm -rf $(VENV)
