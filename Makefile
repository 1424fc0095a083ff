# Two commands do everything on a fresh machine:
#   make demo   installs into .venv and flies the demo search on the bundled emulator
#   make test   installs into .venv (with test extras) and runs the whole test suite
#               (not the real-SITL tests: make test-sitl SITL_DIR=DIR, docs/operators.md)
#   make test-fast  the unit and sans-IO tests only (no emulator, no processes), for the
#               edit-test loop: under a minute on an idle 2-core machine (tests/conftest.py)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: install install-test demo test test-fast test-sitl sitl-dir lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install --quiet -e .

install-test: $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test]'

demo: install
	$(BIN)/mavsearch demo --out out/demo

test: install-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q -m "not sitl"

# Real ArduPilot/PX4 SITL (docs/operators.md): SITL_DIR holds ardupilot/ and/or px4/ builds.
# One swarm at a time; evidence.json, flight logs and SITL logs stay in out/test-sitl.
test-sitl: sitl-dir install-test
	MAVSEARCH_SITL_DIR=$(SITL_DIR) $(BIN)/python -m pytest -n 0 -m sitl -v --basetemp out/test-sitl tests

sitl-dir:
	@test -n "$(SITL_DIR)" || { echo "make test-sitl: set SITL_DIR=DIR (docs/operators.md)"; exit 2; }
	@test -d "$(SITL_DIR)" || { echo "make test-sitl: SITL_DIR=$(SITL_DIR) is not a directory"; exit 2; }
	@mkdir -p out

test-fast: install-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 -q -m "not io"

bench: install-test
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
