# Every target creates .venv on first use and installs the project with its dev extras, so a fresh
# clone with only python3 works; the ray and ros2 extras too, so that `make test` runs the Ray
# sweep's and the ROS 2 bridge's tests.
# torch is pinned to the CPU build (see pyproject.toml).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint format typecheck up bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ray,ros2]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -n 4 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

typecheck: $(STAMP)
	$(BIN)/mypy

# A short default experiment: the three services as separate processes on loopback.
up: $(STAMP)
	$(BIN)/trackshift up --preset qtable --train-steps 3000 --eval-steps 500 --seed 1 --out runs/make-up

# The benchmark suite's one-minute pass (figures printed, not asserted); `trackshift bench` for
# the full run recorded in docs/PERFORMANCE.md. Stable-Baselines3 is a benchmark-only extra.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/trackshift bench --quick

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache .mypy_cache
