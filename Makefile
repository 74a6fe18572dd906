# One command each, on a fresh machine:  `make paper`  (main job)  and  `make test`  (tests).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= runs/paper

.PHONY: setup test test-fast paper lint bench
# Tests: everything not real time in parallel (pytest-xdist, one worker per core, at nice 5) and,
# beside them, the real-time flights one at a time (their timing checks never compete with each
# other; mostly waiting on the wall clock, they take little CPU and get the larger share of it).
# The kernels are compiled once first (tools/warm_kernels.py), not by every process that starts
# cold.
# One worker more than cores: the parallel tests wait too (their flights' processes, ArduCopter's
# boot, a Dask cluster's start), and the spare worker fills those waits (2 cores: -n 2 408 s,
# -n 3 372 s, -n 4 406 s of `make test`: README).
XDIST ?= -n $(shell $(PY) -c 'import os; print((os.cpu_count() or 1) + 1)') --dist loadfile
# The inner loop only computes (no processes, nothing waits): one worker per core (2 cores:
# 45.2 s, 3 workers 52.4 s).
XDIST_FAST ?= -n auto --dist loadfile
# The real-time pass collects only the files that mention the marker (a realtime test's file
# must: the mark is written in it), not all of them (~1.5 s of CPU).
RT_FILES = $(shell grep -l realtime tests/test_*.py)
# Bytecode caches on (an environment may switch them off): the tests start ~300 Python
# processes, each would compile the project's modules again (~0.2 s), and every pytest process
# would rewrite the asserts of every test module again (~5 s). __pycache__/ is ignored by git.
unexport PYTHONDONTWRITEBYTECODE

$(BIN)/hexftc: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(BIN)/hexftc

setup: $(BIN)/hexftc

test: setup
	$(BIN)/ruff check .
	$(BIN)/python tools/warm_kernels.py
	@rm -f .pytest-realtime.log; \
	$(BIN)/pytest -q -p no:xdist -m realtime --durations=5 $(RT_FILES) > .pytest-realtime.log 2>&1 & rt=$$!; \
	nice -n 5 $(BIN)/pytest -q $(XDIST) -m "not realtime" --durations=10; x=$$?; \
	wait $$rt; r=$$?; echo "-- the real-time flights (one at a time, beside the others):"; \
	cat .pytest-realtime.log; test $$x -eq 0 -a $$r -eq 0

# The inner loop: no processes of their own, nothing slow or real time (< 60 s).
test-fast: setup
	$(BIN)/python tools/warm_kernels.py
	$(BIN)/pytest -q $(XDIST_FAST) -m "not realtime and not pair and not slow"

paper: setup
	$(BIN)/hexftc launch sitl/scenarios/paper.toml --out $(OUT)

lint: setup
	$(BIN)/ruff check .

bench: setup
	$(BIN)/python tools/bench.py
