# Quick start: `make tune` (main job) and `make test`; also `make reproduce`. Each creates .venv if missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: tune reproduce test test-slow bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# A run killed part-way (or finished) in runs/tune is resumed from its checkpoint, never overwritten.
tune: $(STAMP)
	if [ -f runs/tune/checkpoint.npz ]; then $(BIN)/elppc tune --resume runs/tune; \
	else $(BIN)/elppc tune --out runs/tune; fi

reproduce: $(STAMP)
	$(BIN)/elppc reproduce --out runs/reproduce

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/throughput.py

clean:
	rm -rf $(VENV) runs
