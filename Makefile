# Quick start: `make tune` (main job) and `make test`; also `make reproduce`. Each creates .venv if missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: tune reproduce figures notebook test test-slow lint bench bench-docs clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]' -c constraints.txt
	touch $(STAMP)

# A run begun in runs/tune (its run.json) is resumed from its checkpoint, killed part-way or finished, never overwritten.
tune: $(STAMP)
	if [ -f runs/tune/run.json ]; then $(BIN)/elppc tune --resume runs/tune; \
	else $(BIN)/elppc tune --out runs/tune; fi

reproduce: $(STAMP)
	$(BIN)/elppc reproduce --out runs/reproduce

# The figures of the README and docs/ (docs/figures/) from today's code; the tuning ones from runs/tune.
figures: $(STAMP)
	$(BIN)/python docs/make_figures.py

# Re-executes the notebook and writes it back with its outputs (committed, so that a code host shows the plots).
notebook: $(STAMP)
	$(BIN)/python notebooks/execute.py

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow --durations=25

# ruff on the whole tree, mypy on the simulator's modules listed in pyproject.toml ([tool.mypy]).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python bench/throughput.py

# Rewrites docs/benchmarks.md from today's measurements (each bench replaces its own section).
bench-docs: $(STAMP)
	$(BIN)/python bench/throughput.py --markdown
	$(BIN)/python bench/gradient.py --batches 12 64 256 --markdown

clean:
	rm -rf $(VENV) runs
