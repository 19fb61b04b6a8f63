# Two commands on a fresh machine with Python 3.11, pip and make:
#   make run    - set up, then run the main job
#   make test   - set up, then lint and run the whole test suite
# and, for the edit-test loop:
#   make check  - lint and the fast tier (in-process: no wall clock, no process started)
#   make docs   - the manual, docs/ -> build/docs/index.html (warnings are errors)
#
# The environment is locked: requirements.lock pins every package with its hashes
# (universal: markers for other Pythons and platforms), and setup installs exactly
# that with uv. requirements-bootstrap.lock pins uv itself for the first step.
# The example plug-in package (examples/wsn-ugv-plugins-example, docs/plugins.md) is
# installed beside the project: the tests use it as a third-party package.
# `make lock` refreshes both; `make test-latest` runs the suite on the newest releases.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
UV := $(BIN)/uv
LATEST := .venv-latest
PYTEST_ARGS ?=
# The suite in two tiers: the parallel tier (every test but the wall-clock ones: the fast
# in-process tests, which are make check, and the live ones, which start real processes
# but measure no time) on xdist workers, then the wall-clock tier one test at a time with
# nothing else of the suite beside it, so that the suite does not load the host whose
# timing its tests measure.
XDIST := -n 2 --dist loadgroup
WALLCLOCK := -p no:xdist -m wallclock
# make flake-check: rounds of the wall-clock and live tests, stress-ng --cpu workers beside.
K ?= 10
HOG ?= 2
NETNS ?=

.PHONY: lock-upgrade run test check setup lock lint bench table1 live-deps test-latest clean \
    flake-check mutants docs

$(STAMP): pyproject.toml requirements.lock requirements-bootstrap.lock \
    examples/wsn-ugv-plugins-example/pyproject.toml
	@start=$$(date +%s%N); \
	$(PY) -m venv $(VENV) && \
	$(BIN)/pip install -q --disable-pip-version-check --require-hashes \
	    -r requirements-bootstrap.lock && \
	$(UV) pip sync -q --python $(BIN)/python --require-hashes --compile-bytecode \
	    requirements.lock && \
	rm -rf *.egg-info examples/*/*.egg-info && \
	$(UV) pip install -q --python $(BIN)/python --no-deps --no-build-isolation -e . && \
	$(UV) pip install -q --python $(BIN)/python --no-deps --no-build-isolation \
	    -e examples/wsn-ugv-plugins-example && \
	touch $(STAMP) && \
	echo "setup: $(VENV) installed from requirements.lock in $$(( ($$(date +%s%N) - start) / 1000000 )) ms"

setup: $(STAMP)

# lock: the pins of pyproject.toml's requirements, keeping every pin the lock already has
# (a new dependency adds its packages and moves nothing else); lock-upgrade: the newest.
lock: $(STAMP)
	$(UV) pip compile -q --universal --python-version 3.11 --generate-hashes \
	    pyproject.toml --extra dev requirements-tools.in -o requirements.lock
	echo "uv==$$($(UV) --version | cut -d' ' -f2)" | $(UV) pip compile -q --universal \
	    --python-version 3.11 --generate-hashes - -o requirements-bootstrap.lock

lock-upgrade: $(STAMP)
	$(UV) pip compile -q --universal --python-version 3.11 --generate-hashes --upgrade \
	    pyproject.toml --extra dev requirements-tools.in -o requirements.lock
	echo "uv==$$($(UV) --version | cut -d' ' -f2)" | $(UV) pip compile -q --universal \
	    --python-version 3.11 --generate-hashes - -o requirements-bootstrap.lock

run: $(STAMP)
	$(BIN)/wsn-ugv demo --scenario e

lint: $(STAMP)
	$(BIN)/ruff check .

# The manual (docs/index.md, "How this manual is built"): Sphinx with myst-parser and
# numpydoc, offline, every page read afresh (-E: an incremental build would not repeat the
# warnings of a page it skips), and any warning fails it: a broken link, a missing heading,
# a docstring that does not parse.
docs: $(STAMP)
	@start=$$(date +%s%N); \
	$(BIN)/sphinx-build -q -E -W --keep-going -b html docs build/docs && \
	echo "docs: build/docs/index.html in $$(( ($$(date +%s%N) - start) / 1000000 )) ms"

# The live tests' system packages (a Docker engine, compose v1, debootstrap, chromium),
# installed where root and apt-get allow; elsewhere it says what is missing.
live-deps:
	@bash .ci/install-live-deps

# Both tiers run whatever the first gives, and the command fails if either did.
test: $(STAMP) live-deps
	$(BIN)/ruff check .
	@$(MAKE) --no-print-directory docs
	@rc=0; \
	$(BIN)/pytest -q $(XDIST) --durations=15 -m "not wallclock" $(PYTEST_ARGS) || rc=$$?; \
	echo "== the wall-clock tier, one test at a time =="; \
	$(BIN)/pytest -q $(WALLCLOCK) --durations=15 $(PYTEST_ARGS) || rc=$$?; \
	exit $$rc

check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q $(XDIST) --durations=15 -m "not wallclock and not live" $(PYTEST_ARGS)

# The suite on the newest releases the project's ranges admit (not in CI): Table 1 must
# stay within 1e-9 relative of docs/table1.json there too.
test-latest: $(STAMP) live-deps
	rm -rf $(LATEST)
	$(UV) venv -q --python $(PY) $(LATEST)
	$(UV) pip install -q --python $(LATEST)/bin/python --upgrade -e '.[dev]' \
	    -e examples/wsn-ugv-plugins-example
	rm -rf *.egg-info examples/*/*.egg-info
	$(LATEST)/bin/python -m pip --version >/dev/null 2>&1 || \
	    $(UV) pip install -q --python $(LATEST)/bin/python pip
	$(BIN)/ruff check .
	@rc=0; \
	$(LATEST)/bin/pytest -q $(XDIST) --durations=15 -m "not wallclock" $(PYTEST_ARGS) || rc=$$?; \
	$(LATEST)/bin/pytest -q $(WALLCLOCK) --durations=15 $(PYTEST_ARGS) || rc=$$?; \
	exit $$rc

# Proof that the fast tier catches the bugs it exists for: realistic one-line bugs, each
# planted alone in a scratch copy, must each make it fail (runs/mutants/report.json).
MUTANTS_ARGS ?=
mutants: $(STAMP)
	$(BIN)/python benchmarks/mutants.py $(MUTANTS_ARGS)

# Proof that the wall-clock and live tests do not cry wolf: K rounds, stress-ng beside them.
flake-check: $(STAMP) live-deps
	$(BIN)/python benchmarks/flake_check.py --rounds $(K) --hog $(HOG) \
	    $(if $(NETNS),--netns $(NETNS))

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_report.py --out runs/bench
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_netem.py
	$(BIN)/python benchmarks/bench_startup.py
	$(BIN)/python benchmarks/bench_auth.py
	$(BIN)/python benchmarks/bench_viz.py
	$(BIN)/python benchmarks/bench_scale.py

table1: $(STAMP)
	$(BIN)/wsn-ugv table1 --runs 20

clean:
	rm -rf $(VENV) $(LATEST) build *.egg-info
