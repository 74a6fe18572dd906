# One command each, on a fresh machine:  `make paper`  (main job)  and  `make test`  (tests).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= runs/paper

.PHONY: setup test test-fast paper lint bench
# Tests: everything not real time in parallel (pytest-xdist, one worker per core), then the
# real-time flights one at a time (their timing checks must not compete with the others). The
# kernels are compiled once first (tools/warm_kernels.py), not by every process that starts cold.
XDIST ?= -n auto --dist loadfile

$(BIN)/hexftc: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(BIN)/hexftc

setup: $(BIN)/hexftc

test: setup
	$(BIN)/ruff check .
	$(BIN)/python tools/warm_kernels.py
	$(BIN)/pytest -q $(XDIST) -m "not realtime"
	$(BIN)/pytest -q -p no:xdist -m realtime

# The inner loop: no processes of their own, nothing slow or real time (< 60 s).
test-fast: setup
	$(BIN)/python tools/warm_kernels.py
	$(BIN)/pytest -q $(XDIST) -m "not realtime and not pair and not slow"

paper: setup
	$(BIN)/hexftc launch sitl/scenarios/paper.toml --out $(OUT)

lint: setup
	$(BIN)/ruff check .

bench: setup
	$(BIN)/python tools/bench.py
