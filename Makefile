# Quick start: `make demo` (set up + fly the main scenario), `make test` (set up + run every test).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo j3cub test lint bench delays spread sweep-rendezvous sweep-j3cub sweep-wind sweep-lost lost-live sweep-encounters clean

$(STAMP): pyproject.toml setup.py gcs/planning/_dubins_c.c constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gcs run configs/paper-example1-16.toml --sim --distributed --out runs/demo-example1

j3cub: $(STAMP)  # six JSBSim J3Cubs through ArduPlane's GUIDED interface, in wind (lockstep, ~2 min)
	$(BIN)/gcs run configs/jsbsim-j3cub-6.toml --sim --lockstep --out runs/j3cub

test: $(STAMP)  # the deterministic tests on every core, then the real-time ones alone (docs/testing.md)
	$(BIN)/python -m pytest -m deterministic -n auto --dist loadgroup
	$(BIN)/python -m pytest -m "not deterministic"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

delays: $(STAMP)  # Example 1 in lockstep under telemetry and command delay, jitter (docs/results.md), ~15 min
	$(BIN)/python bench/delay_tolerance.py

spread: $(STAMP)  # the headline run 5 times per cell: terminal or not, centralised or distributed (~25 min)
	for mode in "--distributed" ""; do for tty in "--tty" ""; do \
		$(BIN)/python bench/live_spread.py --runs 5 $$mode $$tty; done; done

sweep-rendezvous: $(STAMP)  # 6-100 vehicles from chaotic starts in the model, 100 seeds each (20 at 100), ~2 h
	$(BIN)/python bench/rendezvous_sweep.py --jobs 2

sweep-wind: $(STAMP)  # Example 1 in wind from 8 directions and with noise, 3 seeds a cell (docs/results.md), ~20 min
	$(BIN)/python bench/wind_noise_sweep.py --jobs 2

sweep-lost: $(STAMP)  # the 16-vehicle chaotic rendezvous with one vehicle cut off during the assembly, 15 runs (docs/results.md), ~4 min
	$(BIN)/python bench/lost_sweep.py --jobs 2

lost-live: $(STAMP)  # the same live in real time, 5 runs each: an agent process SIGKILLed (distributed), a link cut (centralised) (docs/results.md), ~1.5 h
	$(BIN)/python bench/lost_live.py --runs 5 --mode distributed
	$(BIN)/python bench/lost_live.py --runs 5 --mode centralised

sweep-encounters: $(STAMP)  # 1,000 seeded encounters on fixed wings, each in both modes: delay, noise, a lost vehicle or an intruder (docs/results.md), ~30 h on 2 cores
	$(BIN)/python bench/encounter_sweep.py --seeds 0:1000 --jobs 2 --json runs/encounters.jsonl

sweep-j3cub: $(STAMP)  # the JSBSim J3Cub formation on 13 variants it was not tuned on (docs/results.md), ~3 min
	$(BIN)/python bench/j3cub_sweep.py --jobs 2

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
