# Two commands do all the set-up on a fresh machine with only Python and pip:
#   make reproduce   the main job (writes results/)
#   make test        lint + the test suite
# Both create .venv from pyproject.toml (pinned versions) when it is missing or stale.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
RESULTS ?= results

.PHONY: reproduce test check-studies lint format benchmark clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/python -m analysis.reproduce --out $(RESULTS) --diagrams diagrams
	$(BIN)/hsvs diagram diagrams/position_hold.yaml --out $(RESULTS)/diagram.svg

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# One worker per core (2 in CI); a module's tests stay on one worker, so its
# module-scoped simulations run once. The browser test runs alone afterwards: headless
# Chromium stalled (over 3 min) beside a busy worker, and takes 40 s on its own.
# One BLAS thread per worker: two workers on two cores each spawning BLAS threads of
# their own oversubscribe the cores (the loop model's matrix products).
test: lint
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/python -m pytest -n auto --dist loadscope -m "not browser and not study" --durations=15
	$(BIN)/python -m pytest -m browser

# The studies' own checks: the measured loop response of the whole nonlinear diagram
# against the model on every axis of position_hold, position_hold_vision, tracking_fast
# and position_hold_truth, and the critical link delay on three loops (~20 min on 2 cores).
check-studies: $(STAMP)
	$(BIN)/python -m pytest -m study -v

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

benchmark: $(STAMP)
	$(BIN)/python benchmarks/realtime_truth.py
	$(BIN)/python benchmarks/estimator.py
	$(BIN)/python benchmarks/floor.py
	$(BIN)/python benchmarks/realtime_loop.py
	$(BIN)/python benchmarks/fast_paths.py
	$(BIN)/python benchmarks/footage.py
	$(BIN)/python benchmarks/replay.py

clean:
	rm -rf $(VENV) $(RESULTS) .pytest_cache .ruff_cache
