# Two commands on a fresh machine with Python 3.11, pip and make:
#   make run    - set up, then run the main job
#   make test   - set up, then lint and run the test suite
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test setup lint bench table1 clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/wsn-ugv demo --scenario e

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_netem.py
	$(BIN)/python benchmarks/bench_startup.py
	$(BIN)/python benchmarks/bench_auth.py
	if [ -f benchmarks/bench_viz.py ]; then $(BIN)/python benchmarks/bench_viz.py; fi

table1: $(STAMP)
	$(BIN)/wsn-ugv table1 --runs 20

clean:
	rm -rf $(VENV) build *.egg-info
