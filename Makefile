# Quick start: `make demo` (set up + fly the main scenario), `make test` (set up + run every test).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench delays clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gcs run configs/paper-example1-16.toml --sim --distributed --out runs/demo-example1

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

delays: $(STAMP)  # Example 1 in lockstep under telemetry delay and jitter (docs/results.md), ~3 min
	$(BIN)/python bench/delay_tolerance.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
