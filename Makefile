# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
RUN ?= runs

FUZZ_SECONDS ?= 300

.PHONY: setup demo test lint bench fuzz clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

## demo: the paper's scenario in process, the controller comparison, then the whole fleet as
## real processes (one sitl-bridge, eight companions, lockstep) scored against the in-process run.
demo: setup
	$(BIN)/fleet check configs/paper.toml
	$(BIN)/fleet sim configs/paper.toml --out $(RUN)/paper-sim
	$(BIN)/fleet compare configs/paper.toml --out $(RUN)/paper-compare
	$(BIN)/fleet sitl configs/paper.toml --out $(RUN)/paper-sitl

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## test: lint, then the unit and integration suites (benchmarks are `make bench`).
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python -m pytest tests/bench -q -s -p no:cacheprovider

## fuzz: every atheris harness of tests/fuzz/ for FUZZ_SECONDS each (docs/fuzzing.md); new corpus
## entries and crash inputs under $(RUN)/fuzz/. `make test` runs a short fixed-seed pass of them.
fuzz: setup
	PYTHONPATH=. $(BIN)/python -m tests.fuzz.campaign --seconds $(FUZZ_SECONDS) --out $(RUN)/fuzz

clean:
	rm -rf $(VENV) $(RUN) .pytest_cache .ruff_cache
