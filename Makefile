# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
RUN ?= runs

FUZZ_SECONDS ?= 300

.PHONY: setup demo test test-px4 lint bench fuzz clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

## demo: the paper's scenario in process, the controller comparison, then the whole fleet as
## real processes (one sitl-bridge, eight companions, lockstep) scored against the in-process run,
## reporting to a local Mosquitto when one is installed: watch it with `fleet view` (README).
demo: setup
	$(BIN)/fleet check configs/paper.toml
	$(BIN)/fleet sim configs/paper.toml --out $(RUN)/paper-sim
	$(BIN)/fleet compare configs/paper.toml --out $(RUN)/paper-compare
	$(BIN)/python tools/demo_sitl.py $(BIN)/fleet configs/paper.toml $(RUN)/paper-sitl

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## test: lint, then the unit and integration suites (benchmarks are `make bench`).
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

## test-px4: the tests against a real PX4 SITL (tests/px4, marker px4); needs PX4_SITL_BUILD =
## PX4's build/px4_sitl_default (../shared/tools/build_px4.sh). A missing build fails, never skips.
test-px4: setup
	@test -n "$(PX4_SITL_BUILD)" || { echo "make test-px4: set PX4_SITL_BUILD to PX4's build/px4_sitl_default (see README)" >&2; exit 2; }
	@test -x "$(PX4_SITL_BUILD)/bin/px4" || { echo "make test-px4: no executable $(PX4_SITL_BUILD)/bin/px4" >&2; exit 2; }
	$(BIN)/python -m pytest tests/px4 -m px4 -q -p no:cacheprovider

bench: setup
	$(BIN)/python -m pytest tests/bench -q -s -p no:cacheprovider

## fuzz: every atheris harness of tests/fuzz/ for FUZZ_SECONDS each (docs/fuzzing.md); new corpus
## entries and crash inputs under $(RUN)/fuzz/. `make test` runs a short fixed-seed pass of them.
fuzz: setup
	PYTHONPATH=. $(BIN)/python -m tests.fuzz.campaign --seconds $(FUZZ_SECONDS) --out $(RUN)/fuzz

clean:
	rm -rf $(VENV) $(RUN) .pytest_cache .ruff_cache
