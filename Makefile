PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: all setup test test-fast lint reproduce bench clean

all: test

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q

# the edit loop: every test but the end-to-end runs and the long compilations (`make test`,
# which CI runs, has them all)
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q -n 2 -m "not slow and not heavy"

lint: $(STAMP)
	$(BIN)/ruff check .

# exit status 3: done, but a flown run lost control (the paper's controllers do in seed 0;
# README "Exit status"): the reproduction itself succeeded
reproduce: $(STAMP)
	$(BIN)/tandemarm reproduce || test $$? -eq 3

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_plant.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info src/*.egg-info
