# Every target bootstraps .venv from nothing (idempotent), then acts.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_ARGS ?=

.PHONY: venv kernels test bench demo lint format soak soak-demo clean screenshot

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

# sma-sim fleet's plant loop compiled ahead of time (cached; a no-op once built): the plant
# process then runs without numba/LLVM (sim/fleet_aot.py)
kernels: $(STAMP)
	$(BIN)/sma-sim build-kernels

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: kernels
	$(BIN)/python -m bench.run

demo: kernels
	$(BIN)/sma-supervisor demo $(DEMO_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

soak: $(STAMP)
	$(BIN)/python -m bench.soak

# the demo while one CPU-bound process takes a core: plan completed, events lost, recorder lag
soak-demo: kernels
	$(BIN)/python -m bench.soak_demo

clean:
	rm -rf $(VENV) .bench .pytest_cache
