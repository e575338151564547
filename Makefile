PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: all setup test test-fast lint reproduce bench clean browser

all: test

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

setup: $(STAMP) browser

# the browser test of the HTML report (tests/test_report_browser.py) needs Debian's chromium
# and chromedriver: installed when missing (CI starts without them); where apt-get cannot
# install them the test skips and says why
browser:
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	     chromium chromium-driver >/dev/null) \
	  || echo "make browser: chromium and chromium-driver could not be installed;" \
	          "tests/test_report_browser.py will be skipped"; \
	fi

test: $(STAMP) browser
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
