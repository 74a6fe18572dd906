# One command each, on a fresh machine:  `make paper`  (main job)  and  `make test`  (tests).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= runs/paper

.PHONY: setup test paper lint bench

$(BIN)/hexftc: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(BIN)/hexftc

setup: $(BIN)/hexftc

test: setup
	$(BIN)/ruff check .
	$(BIN)/pytest -q

paper: setup
	$(BIN)/hexftc launch sitl/scenarios/paper.toml --out $(OUT)

lint: setup
	$(BIN)/ruff check .

bench: setup
	$(BIN)/python tools/bench.py
